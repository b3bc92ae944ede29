"""Scene construction: presets as numbers, kinematics, collisions, hand coupling, IK, plans."""

import dataclasses
import math

import mujoco
import numpy as np
import pytest
from mujoco import mjx

from envs import actions, ik, robot
from envs.scene import (
    PRESETS,
    VARIANTS,
    around_object,
    build_scene,
    scene_config,
    scene_xml,
    tcp_pose,
)


@pytest.fixture(scope="module")
def default_scene():
    return build_scene(scene_config("default", image_size=32))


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


def _owner(name: str) -> str:
    for who in ("self_", "other_"):
        if name.startswith(who):
            return who
    return name


@pytest.mark.parametrize("variant", VARIANTS)
def test_every_variant_builds_and_mjx_accepts_it(variant):
    model, info = build_scene(scene_config(variant, image_size=32))
    assert model.camera("robot_view").id >= 0 and info.camera == "robot_view"
    assert model.vis.global_.offwidth == 32 and model.vis.global_.offheight == 32
    mjx.put_model(model)  # raises NotImplementedError for unsupported geom pairs or options
    # Robots collide with the table, the object and each other, never with themselves.
    pairs = _colliding_pairs(model)
    owners = {frozenset(_owner(g) for g in p) for p in pairs}
    expected = {frozenset(("object_geom", "table_plane"))}
    expected |= {frozenset(("self_", x)) for x in ("object_geom", "table_plane")}
    if info.has_other:
        expected |= {frozenset(("other_", x)) for x in ("object_geom", "table_plane", "self_")}
    assert owners == expected
    assert all(len({_owner(g) for g in p}) == 2 for p in pairs)  # no pair inside one robot
    for g in range(model.ngeom):  # collision geoms are capsules, the object and the table
        if model.geom_contype[g]:
            assert int(model.geom_type[g]) in (
                mujoco.mjtGeom.mjGEOM_CAPSULE,
                mujoco.mjtGeom.mjGEOM_CYLINDER,
                mujoco.mjtGeom.mjGEOM_PLANE,
            ), model.geom(g).name
    n_arm_links = sum(model.body(b).name.startswith("self_link") for b in range(model.nbody))
    assert n_arm_links == 6
    assert len(info.agents["self"].geom_ids) >= 6 + 2 + 3  # links, palm, pads
    if info.has_other:
        kind = PRESETS[variant]["other_kind"]
        assert info.agents["other"].kind == ("arm" if kind == "arm" else "hand")
        names = [model.body(b).name for b in range(model.nbody)]
        assert any(n.startswith("other_link") for n in names) == (kind == "arm")
        assert ("other_base" in names) == (kind != "hand")


def test_presets_are_numbers_and_new_scenes_are_overrides():
    left = scene_config("other_left")
    assert left.other_kind == "arm" and left.variant == "other_left"
    assert left.other_base == pytest.approx(around_object(left.self_base, -math.pi / 2))
    assert dataclasses.replace(left, variant="default") == scene_config(
        "default", **PRESETS["other_left"]
    )
    x0, x1, y0, y1 = left.table_extent  # the table holds the other base
    assert x0 < left.other_base[0] < x1 and y0 < left.other_base[1] < y1
    # a scene nobody named: another agent at a new angle, a red object, no code
    custom = scene_config(
        "other_across",
        other_base=around_object(left.self_base, 2.3),
        object_rgba=(0.9, 0.1, 0.1, 1),
    )
    model, info = build_scene(custom)
    assert np.allclose(model.geom_rgba[info.object_geom_id], (0.9, 0.1, 0.1, 1))
    assert info.agents["other"].base_yaw == pytest.approx(custom.other_base[2])
    big = scene_config("big_object")
    _, i_big = build_scene(big)
    _, i_def = build_scene(scene_config("default"))
    assert i_big.object_radius == pytest.approx(1.5 * i_def.object_radius)
    assert i_big.object_start[2] == pytest.approx(i_big.table_z + i_big.object_half_height)


def test_bad_config_raises_value_error():
    with pytest.raises(ValueError, match="unknown scene variant"):
        scene_config("moon")
    with pytest.raises(ValueError, match="unknown scene fields"):
        scene_config("default", wings=2)
    with pytest.raises(ValueError, match="object_size_scale"):
        scene_xml(scene_config("default", object_size_scale=10.0))
    with pytest.raises(ValueError, match="other_kind"):
        scene_config("default", other_kind="ghost")
    with pytest.raises(ValueError, match="object_rgba must be 4"):
        scene_config("default", object_rgba=(1, 0, 0))
    with pytest.raises(ValueError, match="on the object"):
        scene_config("other_across", other_base=(0.05, 0.0, 0.0))


def test_arm_follows_the_dh_table_in_the_published_joint_convention(default_scene):
    model, info = default_scene
    me = info.agents["self"]
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    c, s = math.cos(me.base_yaw), math.sin(me.base_yaw)
    base = np.eye(4)
    base[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    base[:3, 3] = me.base_pos
    hand = model.body("self_hand").id
    for _ in range(5):
        q = rng.uniform(-math.pi, math.pi, 6)
        data.qpos[me.joint_qpos_adr[:6]] = q
        mujoco.mj_kinematics(model, data)
        t = base @ robot.flange_transform(q)[0]
        np.testing.assert_allclose(data.xpos[hand], t[:3, 3], atol=1e-6)  # MJCF: 6 digits
        np.testing.assert_allclose(data.xmat[hand].reshape(3, 3), t[:3, :3], atol=1e-6)


def test_start_pose_holds_the_hand_level_above_the_object(default_scene):
    model, info = default_scene
    data = mujoco.MjData(model)
    data.qpos[:] = info.qpos0
    mujoco.mj_kinematics(model, data)
    me = info.agents["self"]
    np.testing.assert_allclose(me.home_ctrl, info.config.start_pose)
    tcp = data.site_xpos[me.tcp_site_id]
    np.testing.assert_allclose(tcp, me.home_tcp, atol=1e-6)
    np.testing.assert_allclose(
        tcp_pose(info.config, info.config.self_base, me.home_ctrl)[0], tcp, atol=1e-6
    )
    rot = data.site_xmat[me.tcp_site_id].reshape(3, 3)
    assert abs(rot[2, 2]) < 0.02 and rot[2, 1] > 0.99  # tool axis level, hand up = world up
    assert abs(math.remainder(me.home_yaw - me.base_yaw, 2 * math.pi)) < 0.1  # points ahead
    assert tcp[2] - info.object_start[2] > 0.25 and np.linalg.norm(tcp[:2]) < 0.1


def test_one_actuator_closes_all_three_fingers(default_scene):
    model, info = default_scene
    me = info.agents["self"]
    data = mujoco.MjData(model)
    data.qpos[:] = info.qpos0
    data.ctrl[:] = info.ctrl0
    data.ctrl[me.ctrl_ids[-1]] = robot.HAND_CLOSED
    assert model.actuator_trnid[me.ctrl_ids[-1], 0] == model.joint("self_hand_opening").id
    for _ in range(200):
        mujoco.mj_step(model, data)
    opening = data.qpos[me.joint_qpos_adr[6]]
    assert opening < 0.8 * robot.HAND_CLOSED  # closed most of the way in 1 s
    fingers = data.qpos[me.finger_qpos_adr]  # the hinges follow the driver slide
    np.testing.assert_allclose(fingers, robot.FINGER_GAIN * opening, atol=2e-2)
    hand_actuators = [a for a in range(model.nu) if "hand" in model.actuator(a).name]
    assert len(hand_actuators) == 1  # one actuated opening value per gripper


def test_ik_reaches_poses_and_mjx_ik_agrees(default_scene):
    model, info = default_scene
    me = info.agents["self"]
    data = mujoco.MjData(model)
    data.qpos[:] = info.qpos0
    target = np.array([-0.1, 0.05, info.table_z + 0.08])
    rot = ik.horizontal_rotation(0.7)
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
    np.testing.assert_allclose(data.site_xmat[me.tcp_site_id].reshape(3, 3), rot, atol=1e-4)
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
        iters=40,
    )
    np.testing.assert_allclose(np.asarray(q_mjx)[me.joint_qpos_adr[:6]], q, atol=3e-3)


def test_plans_start_at_home_aim_at_the_object_and_end_where_the_action_says(default_scene):
    _, info = default_scene
    me = info.agents["self"]
    theta = 0.9
    u = np.array([math.cos(theta), math.sin(theta), 0.0])
    obj = info.object_start + [0.03, -0.02, 0.0]  # off its spot: the plan aims at it
    for action in actions.ACTIONS:
        th = math.pi + 0.2 if action == "pull" else theta
        plan = actions.plan_action(action, th, info, object_pos=obj)
        np.testing.assert_allclose(plan.tcp[0], me.home_tcp)
        tcp, yaw, opening = actions.sample_plan(plan, np.array([0.0, plan.duration]))
        assert math.remainder(yaw[1] - th, 2 * math.pi) == pytest.approx(0, abs=1e-9)
        if action == "grasp":
            assert opening[1] == robot.HAND_CLOSED
            np.testing.assert_allclose(tcp[1, :2], obj[:2], atol=1e-9)
            assert tcp[1, 2] - obj[2] == pytest.approx(actions.LIFT_HEIGHT, abs=0.01)
        elif action == "push":
            assert (tcp[1] - obj) @ u > actions.PUSH_DISTANCE - 0.05
            assert opening.max() == 0.0  # the hand stays open
        else:  # drawn PUSH_DISTANCE along theta, towards the agent
            v = np.array([math.cos(th), math.sin(th), 0.0])
            assert (tcp[1] - obj) @ v == pytest.approx(actions.PUSH_DISTANCE, abs=0.05)
            assert v[:2] @ (me.base_pos[:2] - obj[:2]) > 0
        assert 0 < plan.contact_time < plan.duration
    with pytest.raises(ValueError, match="unknown action"):
        actions.plan_action("throw", 0.0, info)
    with pytest.raises(ValueError, match="no 'other' agent"):
        actions.plan_action("push", 0.0, info, agent="other")
    with pytest.raises(ValueError, match="pull"):
        actions.plan_action("pull", 0.0, info)


def test_plan_lengths_follow_the_turn_and_the_speeds(default_scene):
    _, info = default_scene
    ahead = actions.plan_action("push", 0.0, info)
    behind = actions.plan_action("push", math.pi - 0.1, info)
    assert behind.contact_time > ahead.contact_time + 1.0  # a longer swing round the object
    slow = actions.Timing(swing_rate=0.8, push_speed=0.15)
    assert (
        actions.plan_action("push", 2.0, info, timing=slow).duration
        > actions.plan_action("push", 2.0, info).duration
    )
    rng = np.random.default_rng(0)
    t = actions.sample_timing(rng)
    base = actions.Timing()
    for f in dataclasses.fields(actions.Timing):
        ratio = getattr(t, f.name) / getattr(base, f.name)
        assert abs(ratio - 1) <= actions.TIMING_SPREAD + 1e-12


def test_sample_thetas_ranges_and_seeds():
    import jax

    a = actions.sample_thetas(3, 50)
    np.testing.assert_array_equal(a, actions.sample_thetas(np.random.default_rng(3), 50))
    assert a.shape == (50,) and a.min() >= 0 and a.max() < 2 * math.pi
    pulls = actions.sample_thetas(jax.random.key(0), 20, action="pull")
    assert np.all(np.abs(actions.wrap_angle(pulls - math.pi)) <= actions.PULL_MAX_ANGLE)
    with pytest.raises(ValueError):
        actions.sample_thetas(0, 3, action="wave")
