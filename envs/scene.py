"""Builds the MuJoCo scene of every variant from one template (assets/world.xml).

A scene is a `SceneConfig`: numbers only. World frame: origin on the table top at the object's
start spot, x along our robot's forward direction, z up; the table top is at `table_z`. Our
robot ('self') stands at `self_base`, the camera 'robot_view' is fixed in our robot's base frame
(`camera_*`), both as calibrated to the published frames (assets/calibration.json, written by
``python -m experiments.calibrate_camera``; `calibrated_defaults` reads it).

The other agent ('other') is `other_kind`: 'none', 'arm' (a second UR5 + hand), 'hand' (its
hand alone, on x/y/z slides and a yaw hinge, starting where its arm's start pose puts it) or
'hand_base' (that hand plus the arm's base, no arm links); it stands at `other_base` =
(x, y, yaw). While it acts, our robot waits in `idle_pose`, clear of the object.

Named variants are presets of these numbers (`PRESETS`, `scene_config(variant, **overrides)`):

- 'default': our robot alone.
- 'other_across' / 'other_left' / 'other_right': the other arm where ours is, turned about the
  object's spot by 180 / -90 / +90 degrees ("left" is our robot's left, +y), so it sees the
  object as we do; the table grows to hold its base.
- 'hand_only' / 'hand_base': the across robot's hand alone / hand + base.
- 'blue_object' / 'big_object': our robot alone with a blue object / an object 1.5x larger.

A new scene is a config override, e.g. ``scene_config('other_across', other_base=(0.3, 0.4,
-2.2), object_rgba=(1, 0, 0, 1))``. The object is a free body: it moves only through contact.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import pathlib
import string
from collections.abc import Mapping
from typing import Any

import mujoco
import numpy as np

from envs import robot

ASSETS = pathlib.Path(__file__).resolve().parents[1] / "assets"
CALIBRATION_FILE = ASSETS / "calibration.json"
OTHER_KINDS = ("none", "arm", "hand", "hand_base")
YELLOW = (0.95, 0.85, 0.05, 1.0)
BLUE = (0.1, 0.3, 0.9, 1.0)
BIG_OBJECT_SCALE = 1.5
TABLE_MARGIN = 0.2  # table beyond another agent's base (m) in the presets that have one


def load_calibration(path: str | pathlib.Path = CALIBRATION_FILE) -> dict[str, Any]:
    """The calibration record (see experiments/calibrate_camera.py), read once per path."""
    return _load_calibration(str(path))


@functools.lru_cache(maxsize=4)
def _load_calibration(path: str) -> dict[str, Any]:
    try:
        return json.loads(pathlib.Path(path).read_text())
    except (OSError, ValueError) as err:
        raise RuntimeError(
            f"{path}: cannot read the scene calibration ({err}); restore it from git or rerun "
            "python -m experiments.calibrate_camera --src=<data2020>"
        ) from err


def calibrated_defaults(path: str | pathlib.Path = CALIBRATION_FILE) -> dict[str, Any]:
    """SceneConfig field values measured on the published frames (the calibration's 'scene')."""
    return {
        k: tuple(v) if isinstance(v, list) else v
        for k, v in load_calibration(path)["scene"].items()
    }


_CAL = calibrated_defaults()


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """Scene parameters. Lengths in metres, angles in radians (fovy in degrees), times in s.

    Positions (x, y) and yaws are in the world frame (see the module doc). The recording rate
    is 1 / (timestep * substeps) (20 Hz by default); episode lengths come from the plans.
    """

    image_size: int = 128
    # The object: an upright cylinder resting at the world origin.
    object_radius: float = _CAL["object_radius"]
    object_half_height: float = _CAL["object_half_height"]
    object_size_scale: float = 1.0  # multiplies radius and half height
    object_rgba: tuple[float, float, float, float] = _CAL["object_rgba"]
    object_density: float = 150.0  # kg/m^3
    # The table: top at table_z, extent (x_min, x_max, y_min, y_max).
    table_z: float = 0.8
    table_extent: tuple[float, float, float, float] = _CAL["table_extent"]
    table_rgba: tuple[float, float, float, float] = _CAL["table_rgba"]
    # Our robot: base (x, y, yaw), its DH base frame `base_height` above the table top, the start
    # pose (6 arm joints + hand opening) of every episode, the pose it waits in while the other
    # agent acts.
    self_base: tuple[float, float, float] = _CAL["self_base"]
    base_height: float = _CAL["base_height"]
    start_pose: tuple[float, ...] = _CAL["start_pose"]
    idle_pose: tuple[float, ...] = _CAL["idle_pose"]
    # The camera in our robot's base frame (x forward, z up): position, MJCF xyaxes, fovy.
    camera_pos: tuple[float, float, float] = _CAL["camera_pos"]
    camera_xyaxes: tuple[float, ...] = _CAL["camera_xyaxes"]
    camera_fovy: float = _CAL["camera_fovy"]
    # The other agent.
    other_kind: str = "none"
    other_base: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # Lighting (published frames: soft, frontal).
    ambient: float = _CAL["ambient"]
    headlight: float = _CAL["headlight"]
    key_light: float = _CAL["key_light"]
    # Physics.
    timestep: float = 0.005
    substeps: int = 10
    iterations: int = 20
    ls_iterations: int = 20
    impratio: float = 1.0
    offsamples: int = 0
    variant: str = "custom"  # the preset these numbers came from (a label; changes nothing)

    @property
    def has_other(self) -> bool:
        return self.other_kind != "none"


def around_object(base: tuple[float, float, float], angle: float) -> tuple[float, float, float]:
    """A base pose (x, y, yaw) turned by `angle` about the object's spot (the world origin)."""
    x, y, yaw = base
    c, s = math.cos(angle), math.sin(angle)
    return (c * x - s * y, s * x + c * y, float((yaw + angle + math.pi) % (2 * math.pi) - math.pi))


def _table_holding(extent, base, margin: float = TABLE_MARGIN) -> tuple[float, ...]:
    """The table extent grown to hold a base at (x, y) with `margin` around it."""
    x0, x1, y0, y1 = extent
    x, y = base[:2]
    return (min(x0, x - margin), max(x1, x + margin), min(y0, y - margin), max(y1, y + margin))


def _other_preset(kind: str, angle: float) -> dict[str, Any]:
    base = around_object(_CAL["self_base"], angle)
    return {
        "other_kind": kind,
        "other_base": base,
        "table_extent": _table_holding(_CAL["table_extent"], base),
    }


PRESETS: dict[str, dict[str, Any]] = {
    "default": {},
    "other_across": _other_preset("arm", math.pi),
    "other_left": _other_preset("arm", -math.pi / 2),
    "other_right": _other_preset("arm", math.pi / 2),
    "hand_only": _other_preset("hand", math.pi),
    "hand_base": _other_preset("hand_base", math.pi),
    "blue_object": {"object_rgba": BLUE},
    "big_object": {"object_size_scale": BIG_OBJECT_SCALE},
}
VARIANTS = tuple(PRESETS)
_FIELDS = {f.name for f in dataclasses.fields(SceneConfig)}


def scene_config(variant: str = "default", **overrides) -> SceneConfig:
    """The preset `variant` with `overrides` (SceneConfig field names) on top.

    Raises ValueError for an unknown variant or field, or bad values (validate_config).
    """
    if variant not in PRESETS:
        raise ValueError(f"unknown scene variant {variant!r}; expected one of {VARIANTS}")
    unknown = sorted(set(overrides) - _FIELDS)
    if unknown:
        raise ValueError(f"unknown scene fields {unknown}; SceneConfig has {sorted(_FIELDS)}")
    values = {**PRESETS[variant], **overrides, "variant": variant}
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}
    config = SceneConfig(**values)
    validate_config(config)
    return config


def config_from_mapping(variant: str, overrides: Mapping[str, Any], **fixed) -> SceneConfig:
    """`scene_config` from a mapping of overrides (e.g. an ml_collections ConfigDict); None
    values keep the preset's. `fixed` (e.g. image_size) go on top."""
    values = {k: v for k, v in dict(overrides or {}).items() if v is not None}
    return scene_config(variant, **values, **fixed)


def override_types() -> dict[str, type]:
    """{field: type} of the SceneConfig fields a config may override (not image_size/variant)."""
    kinds = {"tuple": tuple, "float": float, "int": int, "str": str}
    out = {}
    for f in dataclasses.fields(SceneConfig):
        if f.name in ("image_size", "variant"):
            continue
        out[f.name] = kinds[str(f.type).split("[")[0]]
    return out


def _check_len(config: SceneConfig, name: str, n: int) -> None:
    value = getattr(config, name)
    if len(value) != n or not np.all(np.isfinite(np.asarray(value, float))):
        raise ValueError(f"{name} must be {n} finite numbers, got {value!r}")


def validate_config(config: SceneConfig) -> None:
    """Raises ValueError naming the first bad field."""
    if config.image_size <= 0:
        raise ValueError(f"image_size must be positive, got {config.image_size}")
    if not 0.4 <= config.object_size_scale <= 2.0:
        raise ValueError(f"object_size_scale must be in [0.4, 2], got {config.object_size_scale}")
    if config.object_radius <= 0 or config.object_half_height <= 0:
        raise ValueError("object_radius and object_half_height must be > 0")
    for name, n in (
        ("object_rgba", 4),
        ("table_rgba", 4),
        ("table_extent", 4),
        ("self_base", 3),
        ("other_base", 3),
        ("start_pose", 7),
        ("idle_pose", 7),
        ("camera_pos", 3),
        ("camera_xyaxes", 6),
    ):
        _check_len(config, name, n)
    if not all(0 <= v <= 1 for v in (*config.object_rgba, *config.table_rgba)):
        raise ValueError("object_rgba and table_rgba values must be in [0, 1]")
    x0, x1, y0, y1 = config.table_extent
    if not (x0 < 0 < x1 and y0 < 0 < y1):
        raise ValueError(f"table_extent {config.table_extent} must contain the object's spot")
    if config.other_kind not in OTHER_KINDS:
        raise ValueError(f"other_kind must be one of {OTHER_KINDS}, got {config.other_kind!r}")
    if config.has_other and math.hypot(*config.other_base[:2]) < 0.2:
        raise ValueError(f"other_base {config.other_base} is on the object; place it >= 0.2 m away")
    if not 5 < config.camera_fovy < 170:
        raise ValueError(f"camera_fovy must be in (5, 170) degrees, got {config.camera_fovy}")
    if config.timestep <= 0 or config.substeps < 1:
        raise ValueError("timestep must be > 0 and substeps >= 1")


@dataclasses.dataclass(frozen=True)
class AgentInfo:
    """Indices of one agent (robot arm or floating hand) in the compiled model.

    kind: 'arm' (6 hinges + hand) or 'hand' (x, y, z slides, yaw hinge + hand).
    joint_qpos_adr: qpos addresses of the actuated joints in actuator order (arm joints or
      float joints, then the driver finger). ctrl_ids: the matching actuators.
    dof_adr: dof addresses of the same joints. home_ctrl: joint values of its start pose;
    home_tcp / home_yaw: the TCP's world position and the hand's world yaw there.
    """

    name: str
    prefix: str
    kind: str
    base_pos: np.ndarray  # [3] DH base frame origin (arms) or the arm's base (hands)
    base_yaw: float
    joint_qpos_adr: np.ndarray  # [n] int
    dof_adr: np.ndarray  # [n] int
    ctrl_ids: np.ndarray  # [n] int
    finger_qpos_adr: np.ndarray  # [3] int: the finger hinges (robot.FINGER_GAIN * opening)
    finger_geom_ids: np.ndarray  # [3] int
    geom_ids: np.ndarray  # all of its collision geoms
    tcp_site_id: int
    tcp_body_id: int
    home_ctrl: np.ndarray  # [n]
    home_tcp: np.ndarray  # [3] world
    home_yaw: float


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
    qpos0: np.ndarray  # [nq] start state (agents in their start / idle poses, object at rest)
    ctrl0: np.ndarray  # [nu] references holding qpos0
    finger_geom_ids: np.ndarray  # all fingers of all agents
    hand_geom_ids: np.ndarray  # fingers and palms of all agents: what "touching" means

    @property
    def has_other(self) -> bool:
        return "other" in self.agents


def object_scale(config: SceneConfig) -> float:
    return config.object_size_scale


def lookat_xyaxes(pos: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Camera x and y axes [6] (MJCF xyaxes) for a camera at `pos` looking at `target`."""
    forward = np.asarray(target, float) - np.asarray(pos, float)
    forward /= np.linalg.norm(forward)
    x_axis = np.cross(forward, [0.0, 0.0, 1.0])
    x_axis /= np.linalg.norm(x_axis)
    y_axis = np.cross(x_axis, forward)
    return np.concatenate([x_axis, y_axis])


def _fmt(v) -> str:
    return " ".join(f"{x:.6g}" for x in np.atleast_1d(np.asarray(v, float)))


def _rot_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def base_position(config: SceneConfig, base: tuple[float, float, float]) -> np.ndarray:
    """World position [3] of the DH base frame of an arm at base (x, y, yaw)."""
    return np.array([base[0], base[1], config.table_z + config.base_height])


def tcp_pose(config: SceneConfig, base, joints) -> tuple[np.ndarray, float]:
    """World TCP position [3] and hand yaw of an arm at base (x, y, yaw) in joints [>= 6]."""
    t = robot.flange_transform(np.asarray(joints, float)[:6])[0]
    local = t[:3, 3] + robot.TCP_OFFSET * t[:3, 2]
    rot = _rot_z(base[2])
    tool = rot @ t[:3, 2]
    return rot @ local + base_position(config, base), float(math.atan2(tool[1], tool[0]))


def _robot_xml(config: SceneConfig, shape: robot.ArmShape) -> tuple[str, str, str]:
    """(worldbody, actuator, equality) fragments of both agents."""
    bodies = robot.arm_xml(
        "self_", base_position(config, config.self_base), config.self_base[2], "self", shape
    )
    acts = robot.arm_actuator_xml("self_")
    eqs = robot.hand_equality_xml("self_")
    kind, base = config.other_kind, config.other_base
    if kind == "arm":
        bodies += robot.arm_xml("other_", base_position(config, base), base[2], "other", shape)
        acts += robot.arm_actuator_xml("other_")
    elif kind in ("hand", "hand_base"):
        tcp, yaw = tcp_pose(config, base, config.start_pose)
        bodies += robot.floating_hand_xml("other_", tcp, yaw, "other")
        if kind == "hand_base":
            bodies += robot.base_only_xml("other_", base_position(config, base), base[2], shape)
        acts += robot.floating_actuator_xml("other_")
    if config.has_other:
        eqs += robot.hand_equality_xml("other_")
    return bodies, acts, eqs


def _camera_world(config: SceneConfig) -> tuple[np.ndarray, np.ndarray]:
    """World position [3] and xyaxes [6] of the camera fixed in our base frame."""
    rot = _rot_z(config.self_base[2])
    pos = rot @ np.asarray(config.camera_pos) + base_position(config, config.self_base)
    axes = np.asarray(config.camera_xyaxes, float).reshape(2, 3) @ rot.T
    return pos, axes.ravel()


def scene_xml(config: SceneConfig, arm_shape: robot.ArmShape = robot.ARM_SHAPE) -> str:
    """MJCF text of the scene; arm_shape: the arms' link sizes (robot.ArmShape)."""
    validate_config(config)
    scale = object_scale(config)
    radius, half_h = config.object_radius * scale, config.object_half_height * scale
    bodies, acts, eqs = _robot_xml(config, arm_shape)
    x0, x1, y0, y1 = config.table_extent
    cam_pos, cam_axes = _camera_world(config)
    table_ct, table_ca = robot.collision_bits("table")
    obj_ct, obj_ca = robot.collision_bits("object")
    grey = lambda v: _fmt([v, v, v])
    template = string.Template((ASSETS / "world.xml").read_text())
    return template.substitute(
        timestep=_fmt(config.timestep),
        iterations=config.iterations,
        ls_iterations=config.ls_iterations,
        impratio=_fmt(config.impratio),
        image_size=config.image_size,
        offsamples=config.offsamples,
        ambient=grey(config.ambient),
        headlight=grey(config.headlight),
        key_diffuse=grey(config.key_light),
        key_dir="0.3 0.2 -1",
        camera_pos=_fmt(cam_pos),
        camera_xyaxes=_fmt(cam_axes),
        camera_fovy=_fmt(config.camera_fovy),
        table_center=_fmt([(x0 + x1) / 2, (y0 + y1) / 2, config.table_z - 0.02]),
        table_half=_fmt([(x1 - x0) / 2, (y1 - y0) / 2, 0.02]),
        table_rgba=_fmt(config.table_rgba),
        table_plane_pos=_fmt([(x0 + x1) / 2, (y0 + y1) / 2, config.table_z]),
        table_plane_size=_fmt([(x1 - x0) / 2, (y1 - y0) / 2, 0.01]),
        table_contype=table_ct,
        table_conaffinity=table_ca,
        object_pos=_fmt([0.0, 0.0, config.table_z + half_h]),
        object_size=_fmt([radius, half_h]),
        object_density=_fmt(config.object_density),
        object_rgba=_fmt(config.object_rgba),
        object_contype=obj_ct,
        object_conaffinity=obj_ca,
        robots=bodies,
        equalities=eqs,
        actuators=acts,
    )


def _agent_info(model: mujoco.MjModel, config: SceneConfig, name: str, idle: bool) -> AgentInfo:
    prefix = f"{name}_"
    kind = "arm" if name == "self" or config.other_kind == "arm" else "hand"
    base = config.self_base if name == "self" else config.other_base
    joints = robot.ARM_JOINTS if kind == "arm" else robot.FLOAT_JOINTS
    joints = (*joints, robot.HAND_JOINT)
    jid = [model.joint(prefix + j).id for j in joints]
    fingers = [model.joint(prefix + j).id for j in robot.FINGER_JOINTS]
    pose = np.asarray(config.idle_pose if idle else config.start_pose, float)
    home = pose if kind == "arm" else np.r_[np.zeros(4), pose[6]]
    tcp, yaw = tcp_pose(config, base, pose)
    bodies = [model.body(b).id for b in range(model.nbody) if model.body(b).name.startswith(prefix)]
    geoms = np.flatnonzero(np.isin(model.geom_bodyid, bodies) & (model.geom_contype > 0))
    site = model.site(prefix + "tcp").id
    return AgentInfo(
        name=name,
        prefix=prefix,
        kind=kind,
        base_pos=base_position(config, base),
        base_yaw=float(base[2]),
        joint_qpos_adr=model.jnt_qposadr[jid].copy(),
        dof_adr=model.jnt_dofadr[jid].copy(),
        ctrl_ids=np.array(
            [model.actuator(prefix + j).id for j in joints[:-1]]
            + [model.actuator(prefix + "hand").id]
        ),
        finger_qpos_adr=model.jnt_qposadr[fingers].copy(),
        finger_geom_ids=np.array([model.geom(prefix + g).id for g in robot.FINGER_GEOMS]),
        geom_ids=geoms,
        tcp_site_id=site,
        tcp_body_id=int(model.site_bodyid[site]),
        home_ctrl=home,
        home_tcp=tcp,
        home_yaw=yaw,
    )


def build_scene(
    config: SceneConfig | None = None, arm_shape: robot.ArmShape = robot.ARM_SHAPE
) -> tuple[mujoco.MjModel, SceneInfo]:
    """Compiles the scene (the arms' link sizes: arm_shape). Returns (model, info); info.qpos0
    is the start state.

    Our robot starts in its start pose, or waits in its idle pose when another agent is there
    (the other agent then starts in the start pose). Raises ValueError for bad config values.
    """
    config = config or SceneConfig()
    model = mujoco.MjModel.from_xml_string(scene_xml(config, arm_shape))
    agents = {"self": _agent_info(model, config, "self", idle=config.has_other)}
    if config.has_other:
        agents["other"] = _agent_info(model, config, "other", idle=False)
    qpos0 = model.qpos0.copy()
    ctrl0 = np.zeros(model.nu)
    for agent in agents.values():
        qpos0[agent.joint_qpos_adr] = agent.home_ctrl
        qpos0[agent.finger_qpos_adr] = robot.FINGER_GAIN * agent.home_ctrl[-1]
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
        hand_geom_ids=np.array(
            [
                model.geom(a.prefix + g).id
                for a in agents.values()
                for g in (*robot.FINGER_GEOMS, *robot.PALM_GEOMS)
            ]
        ),
    )
    return model, info
