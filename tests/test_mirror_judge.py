"""The mirror judge cannot be fooled: predictions that say nothing (constant grey frames, the
training-mean trajectory, noise) are never egocentric or effect-based, however lenient the
model's own threshold, while recorded trajectories are; the chance rates go through the same
verdict; the gate passes only what imagines its own actions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dmbn_jax.mirror import execution  # isort: skip (envs.render picks the GL backend first)
import recorded_trajectories

from dmbn_jax.mirror import chance as mirror_chance
from dmbn_jax.mirror import gate as mirror_gate
from dmbn_jax.mirror import scenarios as mirror_scenarios
from dmbn_jax.mirror.execution import Response
from envs.robot import HAND_CLOSED

IMAGE = 32
D = math.radians
QUERIES = [("push", 100), ("grasp", 75)]


@pytest.fixture(scope="module")
def recorded():
    return recorded_trajectories.recorded(QUERIES, IMAGE)


def _mean_trajectory(lib: execution.Library, length: int) -> np.ndarray:
    """The library's mean frame at each normalised time (mirror_study.mean_prediction's rule)."""
    return execution.phase_frames(lib.images, lib.lengths, length).mean(0, dtype=np.float32) / 255.0


def _verdicts(pred: np.ndarray, lib, length: int, threshold: float) -> list[str]:
    """The image verdicts of predictions [Q, T, ...], each asked with the expected responses
    set to exactly what the judge reads from it (the easiest case to fool)."""
    mean = _mean_trajectory(lib, length)[None]
    _, d_mean = execution.nearest(mean, lib, [length])
    idx, dist = execution.nearest(pred, lib, [length] * len(pred))
    out = []
    for i, d in zip(idx, dist, strict=True):
        r = lib.response(int(i))
        expected = {"egocentric": r, "effect-based": Response(r.action, r.theta + math.pi)}
        out.append(execution.image_verdict(r, expected, float(d), threshold, float(d_mean[0])))
    return out


@pytest.mark.parametrize("threshold", [math.inf, 1.0])  # a bad model's lenient own threshold
def test_grey_mean_and_noise_are_never_egocentric_or_effect_based(recorded, threshold):
    lib, _ = recorded
    length = int(lib.lengths.min())
    shape = (length, IMAGE, IMAGE, 3)
    rng = np.random.default_rng(0)
    preds = {
        "grey": np.stack([np.full(shape, v, np.float32) for v in (0.3, 0.5, 0.7)]),
        "mean": _mean_trajectory(lib, length)[None],
        "noise": rng.uniform(size=(3, *shape)).astype(np.float32),
        "blurred mean": np.clip(
            _mean_trajectory(lib, length)[None] + rng.normal(0, 0.02, (2, *shape)), 0, 1
        ).astype(np.float32),
    }
    for name, pred in preds.items():
        verdicts = _verdicts(pred, lib, length, threshold)
        assert set(verdicts) <= {"uninformative", "fail"}, (name, verdicts)
    assert _verdicts(preds["mean"], lib, length, threshold) == ["uninformative"]
    assert set(_verdicts(preds["noise"], lib, length, threshold)) == {"fail"}


def test_recorded_trajectories_are_informative_and_judged(recorded):
    """The rules do not reject what a good model would imagine: our own recorded episodes."""
    lib, queries = recorded
    for q in queries:
        n = len(q.images)
        _, d_mean = execution.nearest(_mean_trajectory(lib, n)[None], lib, [n])
        (i,), (d,) = execution.nearest(q.images[None], lib, [n])
        assert execution.informative(d, d_mean[0]), (q.key, d, d_mean)
        truth = {"egocentric": Response(q.scenario.action, q.theta)}
        truth["effect-based"] = Response(q.scenario.action, q.theta + math.pi)
        v = execution.image_verdict(
            lib.response(int(i)), truth, float(d), math.inf, float(d_mean[0])
        )
        assert v == "egocentric", q.key


def test_disturbed_limit_never_exceeds_the_mean_predictions_distance():
    assert execution.disturbed_limit(math.inf, 0.01) == 0.01
    assert execution.disturbed_limit(0.005, 0.01) == 0.005
    assert not execution.informative(0.0091, 0.01) and execution.informative(0.0089, 0.01)


def test_chance_rates_go_through_the_verdict():
    apart = {"egocentric": Response("push", math.pi), "effect-based": Response("push", 0.0)}
    rates = mirror_chance.chance_rates(apart)
    # half the repertoire is pushes; 90 of 360 degrees lie within 45 of each expected angle
    assert rates["egocentric"] == pytest.approx(0.125, abs=1e-3)
    assert rates["effect-based"] == pytest.approx(0.125, abs=1e-3)
    assert sum(rates.values()) == pytest.approx(1.0)
    same = {"egocentric": Response("grasp", 0.0), "effect-based": Response("grasp", 0.0)}
    rates = mirror_chance.chance_rates(same)  # ties count as egocentric
    assert rates["egocentric"] == pytest.approx(0.125, abs=1e-3)
    assert rates["effect-based"] == 0.0
    near = {"egocentric": Response("push", 0.0), "effect-based": Response("push", D(60))}
    rates = mirror_chance.chance_rates(near)  # overlapping windows split at 30 degrees
    assert rates["egocentric"] == pytest.approx((75 / 360) / 2, abs=1e-3)
    assert rates["effect-based"] == pytest.approx((75 / 360) / 2, abs=1e-3)


def test_binomial_tail():
    assert mirror_chance.binomial_tail(0, 10, 0.3) == 1.0
    assert mirror_chance.binomial_tail(10, 10, 0.125) == pytest.approx(0.125**10)
    assert mirror_chance.binomial_tail(11, 10, 0.5) == 0.0
    brute = sum(math.comb(10, i) * 0.125**i * 0.875 ** (10 - i) for i in range(3, 11))
    assert mirror_chance.binomial_tail(3, 10, 0.125) == pytest.approx(brute)
    assert mirror_chance.binomial_tail(9, 10, 0.125) < 1e-6  # the paper's 10/10 is far past
    with pytest.raises(ValueError):
        mirror_chance.binomial_tail(1, 10, 1.5)


class _Lib:
    def __init__(self, responses):
        self.responses = responses

    def response(self, i):
        return self.responses[i]


def test_gate_passes_only_what_imagines_its_own_actions():
    n = 10
    actions = ["push"] * 5 + ["grasp"] * 5
    thetas = np.linspace(-3, 3, n)
    lib = _Lib([Response(a, float(t)) for a, t in zip(actions, thetas, strict=True)])
    near, dist, mean = np.arange(n), np.full(n, 0.005), np.full(n, 0.01)

    class Ex:
        def __init__(self, action):
            self.response = Response(action, 0.0)

    executed = [Ex(a) for a in actions]
    row = mirror_gate.gate_row("m", 0, actions, thetas, near, dist, mean, lib, executed)
    assert row["gate"] == mirror_gate.PASSED and row["failed_on"] == "-"
    # 2 of 10 uninformative: fails (needs 9 / 10)
    worse = dist.copy()
    worse[:2] = 0.0095
    row = mirror_gate.gate_row("m", 0, actions, thetas, near, worse, mean, lib, executed)
    assert row["gate"] == mirror_gate.FAILED and row["failed_on"] == "informative"
    # the angle 40 degrees off in 3: fails on the angle only
    off = thetas.copy()
    off[:3] += D(40)
    row = mirror_gate.gate_row("m", 0, actions, off, near, dist, mean, lib, executed)
    assert row["failed_on"] == "angle"
    # executed joints that do nothing: fails; no joints (image only): not asked
    none = [type("E", (), {"response": None})() for _ in actions]
    row = mirror_gate.gate_row("m", 0, actions, thetas, near, dist, mean, lib, none)
    assert row["failed_on"] == "executed"
    row = mirror_gate.gate_row("m", 0, actions, thetas, near, dist, mean, lib, None)
    assert row["gate"] == mirror_gate.PASSED and row["executed_action_right"] == "-"
    # the retrieval baseline's executed joints: counted beside, never a criterion
    row = mirror_gate.gate_row(
        "m", 0, actions, thetas, near, dist, mean, lib, executed,
        episodes=mirror_gate.gate_episodes(
            actions, thetas, near, dist, mean, lib, executed, retrieved=none
        ),
    )  # fmt: skip
    assert row["gate"] == mirror_gate.PASSED and row["retrieved_joints_executed_right"] == 0
    # per episode: which ones failed, and how
    eps = mirror_gate.gate_episodes(actions, off, near, dist, mean, lib, none)
    assert [e["angle_right"] for e in eps] == [False] * 3 + [True] * 7
    assert all(e["action_right"] and e["informative"] for e in eps)
    assert {e["executed_response"] for e in eps} == {"none"}
    assert not any(e["executed_right"] for e in eps)
    assert (
        "executed_response"
        not in mirror_gate.gate_episodes(actions, thetas, near, dist, mean, lib, None)[0]
    )


def test_time_cue_control_changes_the_conditioning_time_and_nothing_else(monkeypatch):
    """The config's time-cue control of case 1: the same simulated episode, the same image at
    the same step; the model is told another time for it, and imagines at the same times."""
    import dataclasses

    from dmbn_jax.analysis import models
    from dmbn_jax.analysis.models import Model
    from dmbn_jax.mirror import study as mirror_study
    from experiments.configs import mirror as mirror_config

    config = mirror_config.get_config("small")
    found = mirror_scenarios.scenarios_from_config(config.scenarios)
    by_name = {s.name: dataclasses.replace(s, jitter=()) for s in found}
    base, control = by_name["case1_pull_across"], by_name["case1_at_push180_time"]
    assert control.control_of == base.name and control.cond_time == mirror_config.PUSH180_TIME
    what = ("variant", "agent", "action", "theta", "scene", "scene_key")
    assert [getattr(control, k) for k in what] == [getattr(base, k) for k in what]
    obs = mirror_scenarios.simulate([base, control], IMAGE)
    a, b = obs
    for field in ("images", "joint", "object_pos", "qpos"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert a.cond == b.cond and a.expected == b.expected and a.observed == b.observed
    assert a.cond_time == pytest.approx(a.cond / (len(a.images) - 1))
    assert b.cond_time == mirror_config.PUSH180_TIME

    seen = []

    def fake_predict_batch(params, cfg, observations, w, t):
        seen.append(({k: (np.array(v[0]), np.array(v[1])) for k, v in observations.items()}, t))
        shape = t.shape
        return {"image": (np.zeros((*shape, IMAGE, IMAGE, 3)), None),
                "joint": (np.zeros((*shape, 7)), None)}  # fmt: skip

    monkeypatch.setattr(models.inference, "predict_batch", fake_predict_batch)
    run = config.models.image_joint.copy_and_resolve_references()
    run.model.modalities.image.shape = (IMAGE, IMAGE, 3)
    model = Model("dmbn", run, params=None)
    data = mirror_study.observation_data(obs, IMAGE)
    cond = np.array([o.cond for o in obs])
    mirror_study.predict(model, data, cond, 2, np.array([o.cond_time for o in obs], np.float32))
    ((observed, t),) = seen
    times, images = observed["image"]
    np.testing.assert_array_equal(images[0], images[1])  # the same image
    assert times[0, 0] == pytest.approx(a.cond_time) and times[1, 0] == pytest.approx(0.734)
    np.testing.assert_array_equal(t[0], t[1])  # imagined at the same times
    assert set(observed) == {"image"}  # w_joint = 0


def test_the_controls_are_valid_scenarios():
    """The other agent's push at 180 moves the object as its pull does; our arm left visible
    changes the scene and nothing of the actor's action."""
    import dataclasses

    from experiments.configs import mirror as mirror_config

    found = mirror_scenarios.scenarios_from_config(mirror_config.get_config("small").scenarios)
    by_name = {s.name: dataclasses.replace(s, jitter=()) for s in found}
    names = ("case1_pull_across", "push180_across", "case1_arm_visible")
    pull, push, visible = mirror_scenarios.simulate([by_name[n] for n in names], IMAGE)
    assert push.expected == pull.expected  # both move the object towards the other agent
    assert execution.angle_between(push.observed["direction"], pull.observed["direction"]) < D(10)
    assert visible.cond == pull.cond and visible.expected == pull.expected
    assert np.abs(visible.object_pos - pull.object_pos).max() < 0.01
    assert np.abs(visible.images[0].astype(float) - pull.images[0]).mean() > 5  # our arm shows


def test_the_gripper_rule_closes_a_creeping_hand_and_keeps_it_closed():
    rng = np.random.default_rng(0)
    joints = rng.normal(size=(2, 12, 7))
    # the hand creeps 10 % of the way to closed per frame up to 60 %, then opens a little
    creep = -0.01 * np.r_[0, 0, 0, 0, 1, 2, 3, 4, 5, 6, 6, 5]
    joints[:, :, 6] = creep
    given = joints.copy()
    assert np.array_equal(execution.HandRule().apply(joints), joints)  # 'reference': as given
    out = execution.HandRule("gripper", 0.25).apply(joints)
    assert np.array_equal(joints, given)  # not changed in place
    assert np.array_equal(out[..., :6], joints[..., :6])  # the arm as given
    # as given up to the first frame 25 % of the way (-0.03), closed from there to the end
    assert np.allclose(out[:, :6, 6], creep[:6]) and np.all(out[:, 6:, 6] == HAND_CLOSED)
    # a threshold the command never reaches leaves it as given
    assert np.array_equal(execution.HandRule("gripper", 0.75).apply(joints), joints)
    assert str(execution.HandRule("gripper", 0.25)) == (
        "gripper (closed from 25 % of the way to closed)"
    )


@pytest.mark.parametrize(
    "hand, threshold, match",
    [("claw", 0.5, "unknown hand rule 'claw'"), ("gripper", 0.0, r"fraction in \(0, 1\)"),
     ("gripper", 1.0, "fraction in"), ("gripper", -0.2, "fraction in"),
     ("gripper", math.nan, "fraction in"), ("reference", 1.5, "fraction in")],
)  # fmt: skip
def test_a_bad_hand_rule_is_refused(hand, threshold, match):
    with pytest.raises(ValueError, match=match):
        execution.HandRule.of({"hand": hand, "hand_threshold": threshold})
    assert execution.HandRule.of(None) == execution.HandRule()


def test_the_gate_states_its_hand_rule():
    actions, thetas = ["push", "grasp"], np.zeros(2)
    lib = _Lib([Response(a, 0.0) for a in actions])
    near, dist, mean = np.arange(2), np.full(2, 0.005), np.full(2, 0.01)
    executed = [type("E", (), {"response": Response(a, 0.0)})() for a in actions]
    rule = str(execution.HandRule("gripper", 0.4))
    row = mirror_gate.gate_row(
        "m", 0, actions, thetas, near, dist, mean, lib, executed, hand=rule
    )  # fmt: skip
    assert row["hand_rule"] == rule == "gripper (closed from 40 % of the way to closed)"
    assert mirror_gate.gate_curve_row(100, row)["hand_rule"] == rule
    assert mirror_gate.gate_row("m", 0, actions, thetas, near, dist, mean, lib, None)[
        "hand_rule"
    ] == "-"  # fmt: skip
    val = mirror_gate.gate_row("m", 0, actions, thetas, near, dist, mean, lib, None, split="val")
    assert val["val_episodes"] == 2 and "test_episodes" not in val
    assert execution.rules(execution.HandRule("gripper", 0.4))["execution_hand_rule"] == rule
