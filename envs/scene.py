"""Builds the MuJoCo scene of every variant from one template (assets/world.xml).

World frame: origin at the table centre, z up; the table top is at `table_z`; the object starts at
the centre. Our robot ('self') stands on the table edge at (-robot_distance, 0) facing +x, the
camera 'robot_view' looks over its base at the table. Variants:

- 'default': our robot alone.
- 'other_across' / 'other_left' / 'other_right': a second UR10 + gripper ('other') at
  (+d, 0), (0, +d) or (0, -d), facing the table centre ("left" is our robot's left, +y).
- 'hand_only': the other agent's gripper alone (no base or arm), on x/y/z slides and a yaw hinge,
  starting where the across robot's hand would be.
- 'hand_base': as 'hand_only' plus the across robot's base (no arm links).
- 'blue_object' / 'big_object': our robot alone with a blue object / an object 1.5x larger.

The object is a free body: it moves only through contact with the fingers and the table.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import pathlib
import string

import mujoco
import numpy as np

from envs import ik, robot

VARIANTS = (
    "default",
    "other_across",
    "other_left",
    "other_right",
    "hand_only",
    "hand_base",
    "blue_object",
    "big_object",
)
BIG_OBJECT_SCALE = 1.5
YELLOW = (0.95, 0.85, 0.05, 1.0)
BLUE = (0.1, 0.3, 0.9, 1.0)
ASSETS = pathlib.Path(__file__).resolve().parents[1] / "assets"
# Base yaw (facing the table centre) and position direction of the other agent per side.
_OTHER_SIDES = {
    "across": (math.pi, (1.0, 0.0)),
    "left": (-math.pi / 2, (0.0, 1.0)),
    "right": (math.pi / 2, (0.0, -1.0)),
}


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """Scene parameters. Lengths in metres, times in seconds.

    The recording rate is 1 / (timestep * substeps) (20 Hz by default); episode length is set by
    the action plans (envs/actions.py).
    """

    variant: str = "default"
    image_size: int = 128
    object_size_scale: float = 1.0  # multiplies the object's radius and height ('big' adds 1.5x)
    object_radius: float = 0.04
    object_half_height: float = 0.04
    object_density: float = 300.0  # kg/m^3: 0.12 kg for the default object
    table_z: float = 0.8
    table_half: float = 0.7
    robot_distance: float = 0.6  # robot bases from the table centre
    home_tcp: tuple[float, float, float] = (0.3, 0.0, 0.3)  # in the base frame (x fwd, z up)
    camera_pos: tuple[float, float, float] = (-0.75, 0.0, 1.9)  # relative to table top centre
    camera_target: tuple[float, float, float] = (0.12, 0.0, 0.0)
    camera_fovy: float = 48.0
    timestep: float = 0.005
    substeps: int = 10
    iterations: int = 20
    ls_iterations: int = 20
    impratio: float = 1.0
    offsamples: int = 2


@dataclasses.dataclass(frozen=True)
class AgentInfo:
    """Indices of one agent (robot arm or floating hand) in the compiled model.

    kind: 'arm' (6 hinges + hand) or 'hand' (x, y, z slides, yaw hinge + hand).
    joint_qpos_adr: qpos addresses of the actuated joints in actuator order (arm joints or
      float joints, then the driver finger). ctrl_ids: the matching actuators.
    dof_adr: dof addresses of the same joints. home_ctrl: joint values of the start pose.
    """

    name: str
    prefix: str
    kind: str
    base_pos: np.ndarray  # [3]
    base_yaw: float
    joint_qpos_adr: np.ndarray  # [n] int
    dof_adr: np.ndarray  # [n] int
    ctrl_ids: np.ndarray  # [n] int
    finger_qpos_adr: np.ndarray  # [3] int
    finger_geom_ids: np.ndarray  # [3] int
    tcp_site_id: int
    tcp_body_id: int
    home_ctrl: np.ndarray  # [n]
    home_tcp: np.ndarray  # [3] world
    home_yaw: float  # world yaw of the hand's forward axis at home


@dataclasses.dataclass(frozen=True)
class SceneInfo:
    """What rollouts, planners and renderers need to know about a built scene."""

    config: SceneConfig
    camera: str
    object_body: str
    object_body_id: int
    object_geom_id: int
    object_qpos_adr: int  # 7 qpos values: position [3] then quaternion [4] (w, x, y, z)
    object_radius: float
    object_half_height: float
    object_start: np.ndarray  # [3]
    table_z: float
    timestep: float
    substeps: int
    record_dt: float
    agents: dict[str, AgentInfo]
    qpos0: np.ndarray  # [nq] start state (all agents at home, hand open, object at rest)
    ctrl0: np.ndarray  # [nu] references holding qpos0
    finger_geom_ids: np.ndarray  # all fingers of all agents

    @property
    def has_other(self) -> bool:
        return "other" in self.agents


def validate_config(config: SceneConfig) -> None:
    """Raises ValueError naming the first bad field."""
    if config.variant not in VARIANTS:
        raise ValueError(f"unknown scene variant {config.variant!r}; expected one of {VARIANTS}")
    if config.image_size <= 0:
        raise ValueError(f"image_size must be positive, got {config.image_size}")
    if not 0.4 <= config.object_size_scale <= 2.0:
        raise ValueError(f"object_size_scale must be in [0.4, 2], got {config.object_size_scale}")
    if config.timestep <= 0 or config.substeps < 1:
        raise ValueError("timestep must be > 0 and substeps >= 1")


def object_scale(config: SceneConfig) -> float:
    return config.object_size_scale * (BIG_OBJECT_SCALE if config.variant == "big_object" else 1)


def other_agent_layout(config: SceneConfig) -> tuple[str, str] | None:
    """(kind, side) of the other agent, None when the variant has none."""
    v = config.variant
    if v.startswith("other_"):
        return "arm", v.removeprefix("other_")
    if v in ("hand_only", "hand_base"):
        return "hand", "across"
    return None


def lookat_xyaxes(pos: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Camera x and y axes [6] (MJCF xyaxes) for a camera at `pos` looking at `target`."""
    forward = np.asarray(target, float) - np.asarray(pos, float)
    forward /= np.linalg.norm(forward)
    x_axis = np.cross(forward, [0.0, 0.0, 1.0])
    x_axis /= np.linalg.norm(x_axis)
    y_axis = np.cross(x_axis, forward)
    return np.concatenate([x_axis, y_axis])


def _rgba(rgba) -> str:
    return " ".join(f"{v:.4g}" for v in rgba)


def _base_pos(config: SceneConfig, direction) -> np.ndarray:
    d = config.robot_distance
    return np.array([d * direction[0], d * direction[1], config.table_z])


def _home_tcp_world(base_pos: np.ndarray, base_yaw: float, home_tcp) -> np.ndarray:
    c, s = math.cos(base_yaw), math.sin(base_yaw)
    x, y, z = home_tcp
    return base_pos + np.array([c * x - s * y, s * x + c * y, z])


def scene_xml(config: SceneConfig) -> str:
    """MJCF text of the variant (without the home keyframe)."""
    validate_config(config)
    scale = object_scale(config)
    radius, half_h = config.object_radius * scale, config.object_half_height * scale
    robots = robot.arm_xml("self_", _base_pos(config, (-1.0, 0.0)), 0.0)
    actuators = robot.arm_actuator_xml("self_")
    equalities = robot.hand_equality_xml("self_")
    layout = other_agent_layout(config)
    if layout is not None:
        kind, side = layout
        yaw, direction = _OTHER_SIDES[side]
        base = _base_pos(config, direction)
        if kind == "arm":
            robots += robot.arm_xml("other_", base, yaw)
            actuators += robot.arm_actuator_xml("other_")
        else:
            tcp = _home_tcp_world(base, yaw, config.home_tcp)
            robots += robot.floating_hand_xml("other_", tcp, yaw)
            if config.variant == "hand_base":
                robots += robot.base_only_xml("other_", base, yaw)
            actuators += robot.floating_actuator_xml("other_")
        equalities += robot.hand_equality_xml("other_")
    table_top = np.array([0.0, 0.0, config.table_z])
    cam_pos = table_top + np.asarray(config.camera_pos)
    cam_target = table_top + np.asarray(config.camera_target)
    fmt = lambda v: " ".join(f"{x:.6g}" for x in np.atleast_1d(v))
    template = string.Template((ASSETS / "world.xml").read_text())
    return template.substitute(
        timestep=fmt(config.timestep),
        iterations=config.iterations,
        ls_iterations=config.ls_iterations,
        impratio=fmt(config.impratio),
        image_size=config.image_size,
        offsamples=config.offsamples,
        camera_pos=fmt(cam_pos),
        camera_xyaxes=fmt(lookat_xyaxes(cam_pos, cam_target)),
        camera_fovy=fmt(config.camera_fovy),
        table_z=fmt(config.table_z),
        table_top_center=fmt(config.table_z - 0.02),
        table_half=fmt([config.table_half, config.table_half]),
        table_legs="",
        object_pos=fmt([0.0, 0.0, config.table_z + half_h]),
        object_size=fmt([radius, half_h]),
        object_density=fmt(config.object_density),
        object_rgba=_rgba(BLUE if config.variant == "blue_object" else YELLOW),
        robots=robots,
        equalities=equalities,
        actuators=actuators,
    )


@functools.lru_cache(maxsize=4)
def arm_home_angles(home_tcp: tuple[float, float, float]) -> tuple[float, ...]:
    """UR10 joint angles [6] putting the TCP at `home_tcp` (base frame), pointing down, yaw 0.

    Solved once on a bare arm from a seed in the elbow-up, wrist-down branch.
    """
    xml = (
        '<mujoco><compiler angle="radian"/><default><default class="visual"><geom contype="0"'
        ' conaffinity="0" density="0"/></default><default class="finger"><geom contype="0"'
        ' conaffinity="0"/></default></default><worldbody>'
        + robot.arm_xml("", (0.0, 0.0, 0.0), 0.0)
        + "</worldbody></mujoco>"
    )
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    names = robot.ARM_JOINTS
    qadr = [model.jnt_qposadr[model.joint(n).id] for n in names]
    dadr = [model.jnt_dofadr[model.joint(n).id] for n in names]
    seed = np.array([0.4, -1.5, -1.8, 1.7, -math.pi / 2, 2.0])
    q, err = ik.solve_ik(
        model,
        data,
        model.site("tcp").id,
        qadr,
        dadr,
        np.array(home_tcp),
        ik.down_rotation(0.0),
        seed,
        max_iters=200,
        tol=1e-9,
    )
    if err > 1e-6:
        raise ValueError(f"home pose {home_tcp} is out of the arm's reach (IK error {err:.3g})")
    return tuple(float(v) for v in (q + math.pi) % (2 * math.pi) - math.pi)


def _agent_info(model: mujoco.MjModel, config: SceneConfig, name: str, kind: str, side: str):
    prefix = f"{name}_"
    yaw, direction = (0.0, (-1.0, 0.0)) if name == "self" else _OTHER_SIDES[side]
    base = _base_pos(config, direction)
    joints = robot.ARM_JOINTS if kind == "arm" else robot.FLOAT_JOINTS
    joints = (*joints, robot.FINGER_JOINTS[0])
    jid = [model.joint(prefix + j).id for j in joints]
    fingers = [model.joint(prefix + j).id for j in robot.FINGER_JOINTS]
    if kind == "arm":
        home = (*arm_home_angles(tuple(config.home_tcp)), 0.0)
    else:
        home = (0.0,) * len(joints)
    return AgentInfo(
        name=name,
        prefix=prefix,
        kind=kind,
        base_pos=base,
        base_yaw=yaw,
        joint_qpos_adr=model.jnt_qposadr[jid].copy(),
        dof_adr=model.jnt_dofadr[jid].copy(),
        ctrl_ids=np.array(
            [model.actuator(prefix + j).id for j in joints[:-1]]
            + [model.actuator(prefix + "hand").id]
        ),
        finger_qpos_adr=model.jnt_qposadr[fingers].copy(),
        finger_geom_ids=np.array([model.geom(prefix + g).id for g in robot.FINGER_GEOMS]),
        tcp_site_id=model.site(prefix + "tcp").id,
        tcp_body_id=int(model.site_bodyid[model.site(prefix + "tcp").id]),
        home_ctrl=np.array(home),
        home_tcp=_home_tcp_world(base, yaw, config.home_tcp),
        home_yaw=yaw,
    )


def build_scene(config: SceneConfig | None = None) -> tuple[mujoco.MjModel, SceneInfo]:
    """Compiles the variant's model. Returns (model, info); model.key('home') is the start state.

    Raises ValueError for an unknown variant or bad config values.
    """
    config = config or SceneConfig()
    model = mujoco.MjModel.from_xml_string(scene_xml(config))
    agents = {"self": _agent_info(model, config, "self", "arm", "")}
    layout = other_agent_layout(config)
    if layout is not None:
        agents["other"] = _agent_info(model, config, "other", *layout)
    qpos0 = model.qpos0.copy()
    ctrl0 = np.zeros(model.nu)
    for agent in agents.values():
        qpos0[agent.joint_qpos_adr] = agent.home_ctrl
        ctrl0[agent.ctrl_ids] = agent.home_ctrl
    scale = object_scale(config)
    obj_body = model.body("object").id
    info = SceneInfo(
        config=config,
        camera="robot_view",
        object_body="object",
        object_body_id=obj_body,
        object_geom_id=model.geom("object_geom").id,
        object_qpos_adr=int(model.jnt_qposadr[model.body_jntadr[obj_body]]),
        object_radius=config.object_radius * scale,
        object_half_height=config.object_half_height * scale,
        object_start=model.body_pos[obj_body].copy(),
        table_z=config.table_z,
        timestep=config.timestep,
        substeps=config.substeps,
        record_dt=config.timestep * config.substeps,
        agents=agents,
        qpos0=qpos0,
        ctrl0=ctrl0,
        finger_geom_ids=np.concatenate([a.finger_geom_ids for a in agents.values()]),
    )
    return model, info
