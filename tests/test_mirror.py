"""The mirror judge (dmbn_jax/mirror/execution.py) on recorded trajectories of known action and
angle, the egocentric / effect-based mapping against each variant's simulated geometry, the
disturbed check on noise images, and the scenario conditioning step."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dmbn_jax.mirror import execution as mirror  # isort: skip (envs.render picks the GL backend first)
import recorded_trajectories
from recorded_trajectories import held

from dmbn_jax.mirror import scenarios as mirror_scenarios
from dmbn_jax.mirror.execution import Response
from envs.rollout import plan_episodes, rollout_c
from envs.scene import build_scene

IMAGE = 64
D = math.radians


def test_verdict_names_the_matching_expected_response():
    expected = {"egocentric": Response("push", math.pi), "effect-based": Response("push", 0.0)}
    assert mirror.verdict(Response("push", D(170)), expected) == "egocentric"
    assert mirror.verdict(Response("push", D(-150)), expected) == "egocentric"  # wraps
    assert mirror.verdict(Response("push", D(30)), expected) == "effect-based"
    assert mirror.verdict(Response("push", D(90)), expected) == "other"  # 90 from both
    assert mirror.verdict(Response("grasp", math.pi), expected) == "other"  # wrong action
    assert mirror.verdict(None, expected) == "other"
    assert mirror.verdict(Response("push", math.pi), expected, disturbed=True) == "fail"


def test_classify_effect_thresholds():
    lifted = {"lift_height": 0.2, "push_distance": 0.0, "direction": 0.0}
    pushed = {"lift_height": 0.0, "push_distance": 0.12, "direction": 1.0}
    nudged = {"lift_height": 0.1, "push_distance": 0.05, "direction": 1.0}
    assert mirror.classify_effect(lifted, 0.5) == Response("grasp", 0.5)
    assert mirror.classify_effect(pushed, math.nan) == Response("push", 1.0)
    assert mirror.classify_effect(nudged, 0.5) is None


# Other agent's base yaw in each variant and the effect-based answer to its pull at pi (drag
# towards itself), in our frame: across -> away from us (0), left -> to our left (+90 deg).
GEOMETRY = [
    ("other_across", math.pi, 0.0),
    ("other_left", -math.pi / 2, math.pi / 2),
    ("other_right", math.pi / 2, -math.pi / 2),
    ("hand_only", math.pi, 0.0),
    ("hand_base", math.pi, 0.0),
]


@pytest.mark.parametrize("variant,yaw,effect", GEOMETRY)
def test_mapping_follows_each_variants_geometry(variant, yaw, effect):
    """The mapping from the built scene's base yaws, and the simulated pull: the object really
    travels along the effect-based angle in our frame and along theta in the actor's."""
    model, info = build_scene(mirror.scene_config(variant, IMAGE))
    actor, me = info.agents["other"], info.agents["self"]
    assert mirror.angle_between(actor.base_yaw, yaw) < 1e-9 and me.base_yaw == 0.0
    for theta in (math.pi, math.pi + D(30)):
        exp = mirror.expected_responses("pull", theta, actor.base_yaw, me.base_yaw)
        assert exp["egocentric"] == Response("push", float(mirror.wrap(theta)))
        assert exp["effect-based"].action == "push"
        spec = plan_episodes(model, info, ["pull"], [theta], "other")
        obj = rollout_c(model, info, spec)["object_pos"][0]
        moved = obj[-1, :2] - obj[0, :2]
        assert np.linalg.norm(moved) > 0.2
        world = math.atan2(moved[1], moved[0])
        assert mirror.angle_between(world - me.base_yaw, exp["effect-based"].theta) < D(10)
        assert mirror.angle_between(world - actor.base_yaw, theta) < D(10)
    assert (
        mirror.angle_between(
            mirror.expected_responses("pull", math.pi, actor.base_yaw, 0.0)["effect-based"].theta,
            effect,
        )
        < 1e-9
    )


def test_grasp_and_push_mappings():
    across = mirror.expected_responses("push", 0.0, math.pi, 0.0)  # pushes it towards us
    assert across["egocentric"] == Response("push", 0.0)
    assert mirror.angle_between(across["effect-based"].theta, math.pi) < 1e-9
    left = mirror.expected_responses("grasp", 0.0, -math.pi / 2, 0.0)
    assert left["egocentric"] == Response("grasp", 0.0)
    assert left["effect-based"] == Response("grasp", -math.pi / 2)


# ------------------------------------------------------------- recorded trajectories

# Queries lie within 45 degrees of a library angle on the same side of 180 degrees: across it
# the arm swings the other way round (envs/actions.py), so 170 and 190 look nothing alike.
QUERIES = [("push", 100), ("grasp", 150), ("push", 345), ("grasp", 75), ("push", 240)]


@pytest.fixture(scope="module")
def recorded():
    """Our robot's own recorded pushes and grasps: a library at 4 angles each, and queries
    at other angles."""
    return recorded_trajectories.recorded(QUERIES, IMAGE)


def test_image_judge_classifies_recorded_trajectories(recorded):
    lib, queries = recorded
    lengths = [len(q.images) for q in queries]
    idx, dist = mirror.nearest(held([q.images for q in queries]), lib, lengths)
    for q, i in zip(queries, idx, strict=True):
        r = lib.response(int(i))
        assert r.action == q.scenario.action, (q.key, str(r))
        assert mirror.angle_between(r.theta, q.theta) <= mirror.ANGLE_TOLERANCE, (q.key, str(r))
        truth = {"egocentric": Response(q.scenario.action, q.theta)} | {
            "effect-based": Response(q.scenario.action, q.theta)
        }
        assert mirror.verdict(r, truth) == "egocentric"
    assert np.all(dist > 0)


def test_joint_judge_executes_recorded_trajectories(recorded):
    _, queries = recorded
    runs = mirror.Executor(IMAGE).run(held([q.joint for q in queries]))
    for q, ex in zip(queries, runs, strict=True):
        assert ex.response is not None, q.key
        assert ex.response.action == q.scenario.action, (q.key, ex.effect)
        assert mirror.angle_between(ex.response.theta, q.theta) < D(15), (q.key, ex.response)
        observed = dict(q.observed)
        assert mirror.imitation_success(ex, q.scenario.action, observed), (q.key, ex.effect)


def test_disturbed_fires_on_noise_images(recorded):
    lib, queries = recorded
    images = held([q.images for q in queries])
    _, clean = mirror.nearest(images, lib)
    threshold = mirror.disturbed_threshold(clean)
    noise = np.random.default_rng(0).uniform(size=images.shape).astype(np.float32)
    _, noisy = mirror.nearest(noise, lib)
    assert np.all(noisy > threshold)
    expected = queries[0].expected
    assert mirror.verdict(Response("push", 0.0), expected, bool(noisy[0] > threshold)) == "fail"
    assert np.sum(clean > threshold) <= 1  # the 99th percentile of 5


def test_trajectory_distance_is_the_mean_per_frame_mse_in_normalised_time(recorded):
    lib, queries = recorded
    q = queries[0]
    pred = held([q.images], lib.images.shape[1] + 5).astype(np.float32) / 255.0
    d = mirror.trajectory_distances(pred, lib, np.array([len(q.images)]), chunk=3)
    phases = np.linspace(0, 1, mirror.PHASES)
    at = lambda x, n: x[np.rint(phases * (n - 1)).astype(int)].astype(np.float32)
    brute = [
        np.mean(np.square(at(pred[0], len(q.images)) - at(img, n) / 255.0))
        for img, n in zip(lib.images, lib.lengths, strict=True)
    ]
    np.testing.assert_allclose(d[0], brute, rtol=1e-4, atol=1e-7)


def test_conditioning_step_is_just_before_the_actor_acts():
    """The other's pull: the step before its hand starts to close (our hand never moves)."""
    s = mirror_scenarios.Scenario("pull", "other_across", "other", "pull", math.pi)
    (obs,) = mirror_scenarios.simulate([s], IMAGE)
    hand = obs.qpos[:, build_scene(mirror.scene_config("other_across", IMAGE))[1]
                    .agents["other"].joint_qpos_adr[-1]]  # fmt: skip
    closing = int(np.argmax(np.abs(hand - hand[0]) > mirror_scenarios.HAND_THRESHOLD))
    assert obs.cond == closing - 1
    assert np.allclose(obs.joint, obs.joint[0], atol=1e-3)  # the observer stays at home
    assert np.allclose(obs.object_pos[: obs.cond + 1], obs.object_pos[0], atol=1e-3)


def test_a_scenario_is_preset_numbers_and_a_new_scene_is_a_config_value():
    entries = {
        "moved": {"variant": "other_left", "action": "pull", "theta_deg": 180,
                  "scene": {"other_base": [0.1, 0.6, -1.4], "object_rgba": None}},
    }  # fmt: skip
    (s,) = mirror_scenarios.scenarios_from_config(entries)
    config = s.scene_at(IMAGE)
    assert config.other_base == (0.1, 0.6, -1.4) and config.other_kind == "arm"
    assert config.object_rgba == mirror.scene_config("other_left", IMAGE).object_rgba
    with pytest.raises(ValueError, match="unknown scene fields"):
        mirror_scenarios.Scenario("bad", "default", "self", "push", 0.0, scene=(("size", 2),))
    with pytest.raises(ValueError, match="no other agent"):
        mirror_scenarios.Scenario("alone", "blue_object", "other", "push", 0.0)
