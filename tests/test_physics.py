"""Physics of the scripted actions: success rates, contact-only object motion, no interpenetration
of two robots, MJX vs C MuJoCo.

Success rates and the variants run on C MuJoCo (fast on CPU), with the collector's per-episode
directions and timings and its success criterion; a push and a grasp run on MJX too (one
compilation for the module, the slow part of this file) and must succeed and agree with C:
  - our joints agree within MJX_JOINT_TOL_PRE (rad) until the first hand-object contact,
    and within MJX_JOINT_TOL (rad; m for the hand opening) over the whole episode;
  - the object's final position agrees within MJX_OBJECT_TOL (m);
  - the first contact happens within MJX_TOUCH_TOL frames.
"""

import copy
import math

import numpy as np
import pytest

from envs import collect
from envs.rollout import agent_clearance, plan_episodes, rollout_c, rollout_mjx
from envs.scene import build_scene, scene_config

N_EPISODES = 12  # per action, C MuJoCo
MJX_JOINT_TOL_PRE = 1e-3
MJX_JOINT_TOL = 2e-2  # rad for the arm, m for the hand opening
MJX_OBJECT_TOL = 0.02
MJX_TOUCH_TOL = 2
STILL_TOL = 2e-3  # the object moves less than this before the hand touches it (m)
TWO_ROBOTS = ("other_across", "other_left", "other_right")


def _success(traj, i, action) -> bool:
    n = traj["length"][i]
    return collect.episode_success(action, collect.effect_stats(traj["object_pos"][i, :n]), 0.1)


@pytest.fixture(scope="module")
def scene():
    return build_scene(scene_config("default", image_size=32))


@pytest.fixture(scope="module")
def batches(scene):
    """N_EPISODES of each action, planned as the collector plans them (seed 7)."""
    model, info = scene
    out = {}
    for action in ("push", "grasp", "pull"):
        plan = collect.episode_plan(7, N_EPISODES, (action,))
        specs = plan_episodes(
            model, info, plan.actions, plan.thetas, "self", plan.object_xy, plan.timings
        )
        out[action] = (plan, specs, rollout_c(model, info, specs))
    return out


@pytest.fixture(scope="module")
def mjx_batch(scene, batches):
    model, info = scene
    specs = [batches["push"][1][0], batches["grasp"][1][0]]
    return rollout_mjx(model, info, specs)


def test_recording_rate_shapes_and_units(scene, batches):
    model, info = scene
    plan, specs, traj = batches["push"]
    assert info.record_dt == pytest.approx(0.05)
    b, t = len(specs), traj["qpos"].shape[1]
    assert t == max(s.n_frames for s in specs)
    np.testing.assert_array_equal(traj["length"], [s.n_frames for s in specs])
    shapes = {
        "qpos": (b, t, model.nq),
        "joint": (b, t, 7),
        "object_pos": (b, t, 3),
        "object_quat": (b, t, 4),
        "ee_pose": (b, t, 7),
        "joint_ref": (b, t, 7),
        "contact": (b, t),
        "touch_step": (b,),
        "time": (t,),
        "theta": (b,),
    }
    for name, shape in shapes.items():
        assert traj[name].shape == shape, name
    np.testing.assert_allclose(traj["theta"], plan.thetas)
    np.testing.assert_allclose(np.diff(traj["time"]), info.record_dt, rtol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(traj["ee_pose"][..., 3:], axis=-1), 1, atol=1e-5)
    # lengths vary as the published ones do (34-114 frames), contact too
    assert np.ptp(traj["length"]) >= 15 and traj["length"].min() >= 34
    assert traj["length"].max() <= 125
    for i, spec in enumerate(specs):  # the servos track: the hand ends within 2 cm of its plan
        n = spec.n_frames
        assert not traj["contact"][i, n:].any()
        tcp = spec.plan.tcp[-1]
        assert np.linalg.norm(traj["ee_pose"][i, n - 1, :3] - tcp) < 0.02


@pytest.mark.parametrize("action", ["push", "grasp", "pull"])
def test_success_rate_at_least_95_percent(batches, action):
    plan, _, traj = batches[action]
    ok = [_success(traj, i, action) for i in range(N_EPISODES)]
    assert np.mean(ok) >= 0.95, list(zip(plan.thetas.round(2), ok, strict=True))


def _check_still_before_touch(traj):
    for i in range(len(traj["touch_step"])):
        k = traj["touch_step"][i]
        assert k > 0, f"episode {i}: the hand never touched the object"
        assert not traj["contact"][i, :k].any()
        moved = np.abs(traj["object_pos"][i, :k] - traj["object_pos"][i, 0]).max()
        assert moved < STILL_TOL, f"episode {i}: object moved {moved:.4f} m before contact"


@pytest.mark.parametrize("action", ["push", "grasp"])
def test_object_moves_only_after_the_hand_touches_it(batches, action):
    _check_still_before_touch(batches[action][2])


def test_grasps_hold_the_object_closed_in_the_hand(batches):
    _, specs, traj = batches["grasp"]
    for i, s in enumerate(specs):
        assert traj["contact"][i, s.n_frames - 1]
        assert traj["joint"][i, s.n_frames - 1, 6] < -0.05


def test_plans_aim_at_an_object_off_its_spot(scene):
    """Objects 4 cm from the spot: plans that aim at them still push and lift them."""
    model, info = scene
    plan = collect.episode_plan(3, 6, ("push", "grasp"), object_spread=0.04)
    assert np.all(np.linalg.norm(plan.object_xy, axis=1) <= 0.04)
    assert np.linalg.norm(plan.object_xy, axis=1).max() > 0.02
    specs = plan_episodes(
        model, info, plan.actions, plan.thetas, "self", plan.object_xy, plan.timings
    )
    traj = rollout_c(model, info, specs)
    np.testing.assert_allclose(traj["object_pos"][:, 0, :2], plan.object_xy, atol=1e-6)
    assert all(_success(traj, i, a) for i, a in enumerate(plan.actions))


def test_mjx_rollout_succeeds_and_matches_c_mujoco(batches, mjx_batch):
    traj_m = mjx_batch
    _check_still_before_touch(traj_m)
    for j, action in enumerate(("push", "grasp")):
        traj_c = batches[action][2]
        n = traj_c["length"][0]
        assert traj_m["length"][j] == n
        assert _success(traj_m, j, action)
        touch = min(traj_m["touch_step"][j], traj_c["touch_step"][0])
        pre = np.abs(traj_m["joint"][j, :touch] - traj_c["joint"][0, :touch]).max()
        assert pre < MJX_JOINT_TOL_PRE
        assert np.abs(traj_m["joint"][j, :n] - traj_c["joint"][0, :n]).max() < MJX_JOINT_TOL
        final = np.linalg.norm(traj_m["object_pos"][j, n - 1] - traj_c["object_pos"][0, n - 1])
        assert final < MJX_OBJECT_TOL
        assert abs(int(traj_m["touch_step"][j]) - int(traj_c["touch_step"][0])) <= MJX_TOUCH_TOL


@pytest.mark.parametrize("variant", [*TWO_ROBOTS, "hand_only", "hand_base"])
def test_other_agent_acts_while_we_wait_clear(variant):
    model, info = build_scene(scene_config(variant, image_size=32))
    other = info.agents["other"]
    acts, thetas = ["push", "grasp", "pull"], [0.6, -2.0, math.pi + 0.3]
    traj = rollout_c(model, info, plan_episodes(model, info, acts, thetas, agent="other"))
    assert all(_success(traj, i, a) for i, a in enumerate(acts))
    n = traj["length"][0]
    d = traj["object_pos"][0, n - 1, :2] - traj["object_pos"][0, 0, :2]
    direction = other.base_yaw + thetas[0]  # pushed along the other agent's theta
    assert abs(math.remainder(math.atan2(d[1], d[0]) - direction, 2 * math.pi)) < 0.2
    n = traj["length"][2]  # pulled towards the other agent's base
    before = np.linalg.norm(traj["object_pos"][2, 0, :2] - other.base_pos[:2])
    after = np.linalg.norm(traj["object_pos"][2, n - 1, :2] - other.base_pos[:2])
    assert before - after > 0.2
    _check_still_before_touch(traj)
    # Our robot holds its idle pose, clear of the object.
    idle = np.asarray(info.config.idle_pose)[:6]
    assert np.abs(traj["joint"][..., :6] - idle).max() < 1e-3
    assert traj["other_joint"].shape[:2] == traj["joint"].shape[:2]


@pytest.mark.parametrize("variant", TWO_ROBOTS)
def test_two_robots_never_interpenetrate(variant):
    """mj_geomDistance between every pair of our and the other robot's geoms stays >= 0 over
    pushes, grasps and pulls of the other agent in six directions."""
    model, info = build_scene(scene_config(variant, image_size=32))
    thetas = np.linspace(0, 2 * math.pi, 6, endpoint=False)
    acts = ["push"] * 6 + ["grasp"] * 6 + ["pull"] * 2
    th = np.r_[thetas, thetas + 0.5, math.pi - 0.6, math.pi + 0.6]
    traj = rollout_c(model, info, plan_episodes(model, info, acts, th, agent="other"))
    for i in range(len(acts)):
        qpos = traj["qpos"][i, : traj["length"][i] : 2]
        assert agent_clearance(model, info, qpos) >= 0.0, (acts[i], th[i])
    # the check can fail: with the other base moved onto ours the arms overlap and it reads < 0
    moved = copy.copy(model)
    moved.body_pos[model.body("other_base").id] = model.body_pos[model.body("self_base").id]
    assert agent_clearance(moved, info, info.qpos0[None]) < 0


@pytest.mark.parametrize(
    ("variant", "thetas"), [("blue_object", [2.2, 4.4]), ("big_object", [0.6, 4.4])]
)
def test_object_variants_push_and_grasp(variant, thetas):
    """The 1.5x object (20 cm tall) in directions ahead of the arm: pointing back to its base
    (theta about 2-3 rad) the arm reaches over it and its forearm can graze it (a known limit)."""
    model, info = build_scene(scene_config(variant, image_size=32))
    traj = rollout_c(model, info, plan_episodes(model, info, ["push", "grasp"], thetas))
    assert _success(traj, 0, "push") and _success(traj, 1, "grasp")
    _check_still_before_touch(traj)


def test_bad_requests_raise_value_error(scene, batches):
    model, info = scene
    with pytest.raises(ValueError, match="unknown action"):
        plan_episodes(model, info, ["shove"], [0.0])
    with pytest.raises(ValueError, match="no 'other' agent"):
        plan_episodes(model, info, ["push"], [0.0], agent="other")
    with pytest.raises(ValueError, match="unknown agent"):
        plan_episodes(model, info, ["push"], [0.0], agent="nobody")
    with pytest.raises(ValueError, match="actions but"):
        plan_episodes(model, info, ["push", "grasp"], [0.0])
    with pytest.raises(ValueError, match="object_xy"):
        plan_episodes(model, info, ["push"], [0.0], object_xy=np.zeros((2, 2)))
    with pytest.raises(ValueError, match="no episodes"):
        rollout_c(model, info, [])
    with pytest.raises(ValueError, match="chunk"):
        rollout_mjx(model, info, batches["push"][1][:2], chunk=5)
    with pytest.raises(ValueError, match="no other agent"):
        agent_clearance(model, info, info.qpos0[None])
    two_model, two_info = build_scene(scene_config("other_across", image_size=32))
    with pytest.raises(ValueError, match="only agent 'other' acts"):
        plan_episodes(two_model, two_info, ["push"], [0.0], agent="self")
