"""Scene construction: variants, kinematics, collision filtering, hand coupling, IK."""

import math

import mujoco
import numpy as np
import pytest
from mujoco import mjx

from envs import actions, ik, robot
from envs.scene import VARIANTS, SceneConfig, build_scene, scene_xml


@pytest.fixture(scope="module")
def default_scene():
    return build_scene(SceneConfig())


def _dh(q, d, a, alpha):
    """Homogeneous transform of one DH row (Rz(q) Tz(d) Tx(a) Rx(alpha))."""
    cq, sq, ca, sa = math.cos(q), math.sin(q), math.cos(alpha), math.sin(alpha)
    return np.array(
        [
            [cq, -sq * ca, sq * sa, a * cq],
            [sq, cq * ca, -cq * sa, a * sq],
            [0, sa, ca, d],
            [0, 0, 0, 1],
        ]
    )


def _colliding_pairs(model):
    """Geom pairs the contype/conaffinity filter lets collide (excluding same-body pairs)."""
    pairs = set()
    for i in range(model.ngeom):
        for j in range(i + 1, model.ngeom):
            if model.geom_bodyid[i] == model.geom_bodyid[j]:
                continue
            ok = (model.geom_contype[i] & model.geom_conaffinity[j]) or (
                model.geom_contype[j] & model.geom_conaffinity[i]
            )
            if ok:
                pairs.add(frozenset((model.geom(i).name, model.geom(j).name)))
    return pairs


@pytest.mark.parametrize("variant", VARIANTS)
def test_every_variant_builds_and_mjx_accepts_it(variant):
    model, info = build_scene(SceneConfig(variant=variant, image_size=32))
    assert model.camera("robot_view").id >= 0 and info.camera == "robot_view"
    assert model.body(info.object_body).id == info.object_body_id
    assert model.vis.global_.offwidth == 32 and model.vis.global_.offheight == 32
    mjx.put_model(model)  # raises NotImplementedError for unsupported geom pairs or options
    # Only object-table and object-finger contacts exist.
    fingers = {model.geom(int(g)).name for g in info.finger_geom_ids}
    expected = {frozenset(("object_geom", "table_plane"))} | {
        frozenset(("object_geom", f)) for f in fingers
    }
    assert _colliding_pairs(model) == expected
    has_other = variant in ("other_across", "other_left", "other_right", "hand_only", "hand_base")
    assert info.has_other == has_other
    if has_other:
        kind = "hand" if variant.startswith("hand") else "arm"
        assert info.agents["other"].kind == kind
        if kind == "hand":  # no arm links at all
            assert not any(model.body(b).name.startswith("other_link") for b in range(model.nbody))
        assert ("other_base" in [model.body(b).name for b in range(model.nbody)]) == (
            variant != "hand_only"
        )


def test_object_looks_like_a_yellow_cylinder_and_variants_change_it():
    m_def, i_def = build_scene(SceneConfig())
    g = i_def.object_geom_id
    assert m_def.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER
    assert np.allclose(m_def.geom_rgba[g][:3], [0.95, 0.85, 0.05])
    m_blue, i_blue = build_scene(SceneConfig(variant="blue_object"))
    assert m_blue.geom_rgba[i_blue.object_geom_id][2] > 0.8
    m_big, i_big = build_scene(SceneConfig(variant="big_object"))
    assert np.allclose(m_big.geom_size[i_big.object_geom_id][:2], 1.5 * m_def.geom_size[g][:2])
    assert i_big.object_radius == pytest.approx(1.5 * i_def.object_radius)
    # The object rests on the table top, free, with no constraint tying it to anything.
    assert i_def.object_start[2] == pytest.approx(i_def.table_z + i_def.object_half_height)
    jnt = m_def.body_jntadr[i_def.object_body_id]
    assert m_def.jnt_type[jnt] == mujoco.mjtJoint.mjJNT_FREE
    assert m_def.eq_obj1id.size == m_def.neq and m_def.neq == 2  # the hand's finger couplings
    assert all(m_def.eq_type[k] == mujoco.mjtEq.mjEQ_JOINT for k in range(m_def.neq))


def test_bad_config_raises_value_error():
    with pytest.raises(ValueError, match="unknown scene variant"):
        build_scene(SceneConfig(variant="moon"))
    with pytest.raises(ValueError, match="object_size_scale"):
        scene_xml(SceneConfig(object_size_scale=10.0))
    with pytest.raises(ValueError, match="image_size"):
        build_scene(SceneConfig(image_size=0))


def test_arm_follows_the_ur10_dh_table(default_scene):
    model, info = default_scene
    me = info.agents["self"]
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    base = np.eye(4)
    base[:3, 3] = me.base_pos
    hand = model.body("self_hand").id
    for _ in range(5):
        q = rng.uniform(-math.pi, math.pi, 6)
        data.qpos[me.joint_qpos_adr[:6]] = q
        mujoco.mj_kinematics(model, data)
        t = base.copy()
        for i in range(6):
            t = t @ _dh(q[i], robot.UR10_D[i], robot.UR10_A[i], robot.UR10_ALPHA[i])
        np.testing.assert_allclose(data.xpos[hand], t[:3, 3], atol=1e-9)
        np.testing.assert_allclose(data.xmat[hand].reshape(3, 3), t[:3, :3], atol=1e-9)


def test_home_pose_points_down_above_the_table(default_scene):
    model, info = default_scene
    data = mujoco.MjData(model)
    data.qpos[:] = info.qpos0
    mujoco.mj_kinematics(model, data)
    for agent in info.agents.values():
        np.testing.assert_allclose(data.site_xpos[agent.tcp_site_id], agent.home_tcp, atol=1e-6)
        np.testing.assert_allclose(
            data.site_xmat[agent.tcp_site_id].reshape(3, 3),
            ik.down_rotation(agent.home_yaw),
            atol=1e-6,
        )


def test_one_actuator_closes_all_three_fingers(default_scene):
    model, info = default_scene
    me = info.agents["self"]
    data = mujoco.MjData(model)
    data.qpos[:] = info.qpos0
    data.ctrl[:] = info.ctrl0
    data.ctrl[me.ctrl_ids[-1]] = robot.HAND_CLOSED
    assert model.actuator_trnid[me.ctrl_ids[-1], 0] == model.joint("self_finger_1").id
    for _ in range(200):
        mujoco.mj_step(model, data)
    fingers = data.qpos[me.finger_qpos_adr]
    assert fingers[0] < 0.8 * robot.HAND_CLOSED  # closed most of the way in 1 s
    np.testing.assert_allclose(fingers, fingers[0], atol=2e-3)
    hand_actuators = [a for a in range(model.nu) if "hand" in model.actuator(a).name]
    assert len(hand_actuators) == 1  # one actuated opening value per gripper


def test_ik_reaches_poses_and_mjx_ik_agrees(default_scene):
    model, info = default_scene
    me = info.agents["self"]
    data = mujoco.MjData(model)
    data.qpos[:] = info.qpos0
    target = me.home_tcp + np.array([0.15, -0.2, -0.25])
    rot = ik.down_rotation(0.7)
    q, err = ik.solve_ik(
        model,
        data,
        me.tcp_site_id,
        me.joint_qpos_adr[:6],
        me.dof_adr[:6],
        target,
        rot,
        me.home_ctrl[:6],
    )
    assert err < 1e-5
    data.qpos[me.joint_qpos_adr[:6]] = q
    mujoco.mj_kinematics(model, data)
    np.testing.assert_allclose(data.site_xpos[me.tcp_site_id], target, atol=1e-5)
    mx = mjx.put_model(model)
    q_mjx = ik.solve_ik_mjx(
        mx,
        np.asarray(info.qpos0, np.float32),
        me.tcp_site_id,
        me.tcp_body_id,
        me.joint_qpos_adr[:6],
        me.dof_adr[:6],
        target.astype(np.float32),
        rot.astype(np.float32),
        iters=30,
    )
    np.testing.assert_allclose(np.asarray(q_mjx)[me.joint_qpos_adr[:6]], q, atol=2e-3)


def test_plans_start_at_home_and_end_where_the_action_says(default_scene):
    _, info = default_scene
    theta = 0.9
    u = np.array([math.cos(theta), math.sin(theta), 0.0])
    for action in actions.ACTIONS:
        th = math.pi + 0.2 if action == "pull" else theta
        plan = actions.plan_action(action, th, info)
        assert plan.duration == pytest.approx(actions.EPISODE_DURATION)
        np.testing.assert_allclose(plan.tcp[0], info.agents["self"].home_tcp)
        tcp, yaw, opening = actions.sample_plan(plan, np.array([0.0, plan.duration]))
        if action == "grasp":
            assert opening[1] == robot.HAND_CLOSED
            assert tcp[1, 2] == pytest.approx(
                info.table_z + actions.TIP_CLEARANCE + actions.LIFT_HEIGHT
            )
        elif action == "push":
            assert (tcp[1] - info.object_start) @ u > actions.PUSH_DISTANCE
            assert opening.max() == 0.0  # the hand stays open
    with pytest.raises(ValueError, match="unknown action"):
        actions.plan_action("throw", 0.0, info)
    with pytest.raises(ValueError, match="no 'other' agent"):
        actions.plan_action("push", 0.0, info, agent="other")
    with pytest.raises(ValueError, match="pull"):
        actions.plan_action("pull", 0.0, info)


def test_hand_yaw_uses_the_three_fold_symmetry():
    for direction in np.linspace(-3, 3, 13):
        yaw = actions.hand_yaw(direction, 0.0)
        assert abs(yaw) <= math.pi / 3 + 1e-9
        k = (yaw - direction) / (2 * math.pi / 3)
        assert abs(k - round(k)) < 1e-9


def test_sample_thetas_ranges_and_seeds():
    import jax

    a = actions.sample_thetas(3, 50)
    np.testing.assert_array_equal(a, actions.sample_thetas(np.random.default_rng(3), 50))
    assert a.shape == (50,) and a.min() >= 0 and a.max() < 2 * math.pi
    pulls = actions.sample_thetas(jax.random.key(0), 20, action="pull")
    assert np.all(np.abs(actions.wrap_angle(pulls - math.pi)) <= actions.PULL_MAX_ANGLE)
    with pytest.raises(ValueError):
        actions.sample_thetas(0, 3, action="wave")
