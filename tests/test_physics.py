"""Physics of the scripted actions: success rates, contact-only object motion, MJX vs C MuJoCo.

Success rates and the variants run on C MuJoCo (fast on CPU); a push and a grasp of the same
episodes run on MJX too (one compilation for the module, the slow part of this file) and must
succeed and agree with C MuJoCo:
  - our joints agree within MJX_JOINT_TOL_PRE (rad) until the first hand-object contact,
    and within MJX_JOINT_TOL (rad; m for the hand opening) over the whole episode;
  - the object's final position agrees within MJX_OBJECT_TOL (m);
  - the first contact happens within MJX_TOUCH_TOL frames.
"""

import math

import numpy as np
import pytest

from envs import actions
from envs.rollout import n_frames, plan_episodes, rollout_c, rollout_mjx
from envs.scene import SceneConfig, build_scene

N_EPISODES = 16  # per action, C MuJoCo
MJX_JOINT_TOL_PRE = 1e-3
MJX_JOINT_TOL = 1e-2  # rad for the arm, m for the hand opening
MJX_OBJECT_TOL = 0.02
MJX_TOUCH_TOL = 2
STILL_TOL = 2e-3  # the object moves less than this before the hand touches it (m)


def _push_ok(traj, i, direction):
    d = traj["object_pos"][i, -1, :2] - traj["object_pos"][i, 0, :2]
    u = np.array([math.cos(direction), math.sin(direction)])
    err = abs(actions.wrap_angle(math.atan2(d[1], d[0]) - direction))
    return d @ u >= 0.25 and err < math.radians(10)


def _lift_ok(traj, i):
    return traj["object_pos"][i, -1, 2] - traj["object_pos"][i, 0, 2] >= 0.25


@pytest.fixture(scope="module")
def scene():
    return build_scene(SceneConfig(image_size=32))


@pytest.fixture(scope="module")
def batch(scene):
    model, info = scene
    thetas = np.concatenate(
        [actions.sample_thetas(0, N_EPISODES), actions.sample_thetas(1, N_EPISODES)]
    )
    acts = ["push"] * N_EPISODES + ["grasp"] * N_EPISODES
    specs = plan_episodes(model, info, acts, thetas)
    return acts, thetas, specs, rollout_c(model, info, specs)


@pytest.fixture(scope="module")
def mjx_batch(scene, batch):
    model, info = scene
    _, _, specs, _ = batch
    idx = [0, N_EPISODES]  # one push, one grasp
    return idx, rollout_mjx(model, info, [specs[i] for i in idx])


def test_recording_rate_shapes_and_units(scene, batch):
    model, info = scene
    acts, thetas, specs, traj = batch
    t = n_frames(info)
    assert 50 <= t <= 120 and info.record_dt == pytest.approx(0.05)
    b = len(specs)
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
    assert list(traj["action"]) == acts
    np.testing.assert_allclose(traj["theta"], thetas)
    np.testing.assert_allclose(np.diff(traj["time"]), info.record_dt, rtol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(traj["ee_pose"][..., 3:], axis=-1), 1, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(traj["object_quat"], axis=-1), 1, atol=1e-5)
    # The servos track their references: the hand ends within 2 cm of the planned TCP.
    for i, spec in enumerate(specs):
        tcp, _, _ = actions.sample_plan(spec.plan, traj["time"][-1:])
        assert np.linalg.norm(traj["ee_pose"][i, -1, :3] - tcp[0]) < 0.02


def test_pushes_move_the_object_30cm_along_theta(batch):
    acts, thetas, _, traj = batch
    ok = [_push_ok(traj, i, thetas[i]) for i, a in enumerate(acts) if a == "push"]
    assert np.mean(ok) >= 0.95, ok


def test_grasps_lift_the_object(batch):
    acts, _, _, traj = batch
    ok = [_lift_ok(traj, i) for i, a in enumerate(acts) if a == "grasp"]
    assert np.mean(ok) >= 0.95, ok
    # Lifted by contact alone: the fingers are closed on it at the end.
    grasps = [i for i, a in enumerate(acts) if a == "grasp"]
    assert np.all(traj["contact"][grasps, -1])
    assert np.all(traj["joint"][grasps, -1, 6] < -0.03)


def _check_still_before_touch(traj):
    for i in range(len(traj["touch_step"])):
        k = traj["touch_step"][i]
        assert k > 0, f"episode {i}: the hand never touched the object"
        assert not traj["contact"][i, :k].any()
        moved = np.abs(traj["object_pos"][i, :k] - traj["object_pos"][i, 0]).max()
        assert moved < STILL_TOL, f"episode {i}: object moved {moved:.4f} m before contact"


def test_object_moves_only_after_the_hand_touches_it(batch):
    _check_still_before_touch(batch[3])


def test_mjx_rollout_succeeds_and_matches_c_mujoco(batch, mjx_batch):
    acts, thetas, _, traj_c = batch
    idx, traj_m = mjx_batch
    _check_still_before_touch(traj_m)
    for j, i in enumerate(idx):
        if acts[i] == "push":
            assert _push_ok(traj_m, j, thetas[i])
        else:
            assert _lift_ok(traj_m, j)
        touch = min(traj_m["touch_step"][j], traj_c["touch_step"][i])
        pre = np.abs(traj_m["joint"][j, :touch] - traj_c["joint"][i, :touch]).max()
        assert pre < MJX_JOINT_TOL_PRE
        assert np.abs(traj_m["joint"][j] - traj_c["joint"][i]).max() < MJX_JOINT_TOL
        final = np.linalg.norm(traj_m["object_pos"][j, -1] - traj_c["object_pos"][i, -1])
        assert final < MJX_OBJECT_TOL
        assert abs(int(traj_m["touch_step"][j]) - int(traj_c["touch_step"][i])) <= MJX_TOUCH_TOL


@pytest.mark.parametrize(
    "variant", ["other_across", "other_left", "other_right", "hand_only", "hand_base"]
)
def test_other_agent_pushes_grasps_and_pulls_while_we_stay_still(variant):
    model, info = build_scene(SceneConfig(variant=variant, image_size=32))
    other = info.agents["other"]
    acts, thetas = ["push", "grasp", "pull"], [0.6, -2.0, math.pi + 0.3]
    traj = rollout_c(model, info, plan_episodes(model, info, acts, thetas, agent="other"))
    assert _push_ok(traj, 0, other.base_yaw + thetas[0])
    assert _lift_ok(traj, 1)
    assert _push_ok(traj, 2, other.base_yaw + thetas[2])
    # Pulled towards the other agent's base.
    before = np.linalg.norm(traj["object_pos"][2, 0, :2] - other.base_pos[:2])
    after = np.linalg.norm(traj["object_pos"][2, -1, :2] - other.base_pos[:2])
    assert before - after > 0.25
    _check_still_before_touch(traj)
    # Our robot holds its start pose in view.
    assert np.abs(traj["joint"] - info.qpos0[info.agents["self"].joint_qpos_adr]).max() < 1e-3
    assert traj["other_joint"].shape[:2] == traj["joint"].shape[:2]


@pytest.mark.parametrize("variant", ["blue_object", "big_object"])
def test_object_variants_push_and_grasp(variant):
    model, info = build_scene(SceneConfig(variant=variant, image_size=32))
    thetas = [2.2, 4.4]
    traj = rollout_c(model, info, plan_episodes(model, info, ["push", "grasp"], thetas))
    assert _push_ok(traj, 0, thetas[0]) and _lift_ok(traj, 1)
    _check_still_before_touch(traj)


def test_bad_requests_raise_value_error(scene, batch):
    model, info = scene
    with pytest.raises(ValueError, match="unknown action"):
        plan_episodes(model, info, ["shove"], [0.0])
    with pytest.raises(ValueError, match="no 'other' agent"):
        plan_episodes(model, info, ["push"], [0.0], agent="other")
    with pytest.raises(ValueError, match="unknown agent"):
        plan_episodes(model, info, ["push"], [0.0], agent="nobody")
    with pytest.raises(ValueError, match="actions but"):
        plan_episodes(model, info, ["push", "grasp"], [0.0])
    with pytest.raises(ValueError, match="no episodes"):
        rollout_c(model, info, [])
    with pytest.raises(ValueError, match="chunk"):
        rollout_mjx(model, info, batch[2][:2], chunk=5)
