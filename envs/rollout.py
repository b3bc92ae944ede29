"""Episode planning and rollouts: batched MJX (jit + vmap + scan) and a C MuJoCo reference.

Timing: physics runs at `info.timestep` (5 ms by default); a frame is recorded every
`info.substeps` steps, i.e. at 1 / info.record_dt = 20 Hz by default. An episode records
T = n_frames(plan) frames (frame k at time k * record_dt, frame 0 = start state, the last at
the plan's end); T varies with the plan (envs/actions.py).

Planning (numpy): the acting agent's Cartesian plan is sampled at every frame time, turned into
joint references by damped least squares IK (warm started along the path; the floating hand
needs none), and linearly interpolated to every physics step. Idle agents hold their start (or
idle) references. Rollouts track these references with the position servos; the object is a
free body moved only through contacts, starting where the episode puts it (`object_xy`).

Both rollouts return numpy arrays, B episodes x T frames, T = the batch's longest episode;
episode b is valid for its first length[b] frames (past them it holds its last state):
  qpos [B,T,nq], joint [B,T,7] (our arm's 6 angles + hand opening), object_pos [B,T,3],
  object_quat [B,T,4] (w,x,y,z), ee_pose [B,T,7] (our TCP position + quaternion),
  joint_ref [B,T,7] (our references at the frame times), contact [B,T] (a hand -- palm or
  finger -- touched the object in the steps leading to that frame), touch_step [B] (first such
  frame, -1 if none), length [B], time [T], action [B] (str), theta [B] (agent-frame angle);
  with another agent also other_joint [B,T,n] (n = 7 for an arm; 5 = x,y,z,yaw, opening for a
  floating hand) and other_ee_pose [B,T,7].
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib.metadata
import itertools
import math
import os
import pathlib
import uuid
import warnings
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax import export

from envs import actions, ik, import_mjx, robot
from envs.actions import CartesianPlan
from envs.scene import AgentInfo, SceneInfo

mjx = import_mjx()

IK_TOLERANCE = 1e-3  # worst acceptable IK residual along a plan (m, rotation-weighted)
OBJECT_CLEARANCE = 0.015  # the carried object keeps this far from the arm's own links (m)
# Variants of a plan tried in turn (actions.plan_action keywords) until the arm reaches it and
# keeps its own links clear of the object it carries: a shorter approach where the arm cannot
# reach that far; a grasp that lifts towards the base / a push higher up where the forearm
# would touch the object (pointing back at its base, the arm reaches over the object).
PRE_GAPS = (None, 0.06, 0.02)
PALM_HALF_SPAN = robot.PALM_PAD_HALF + robot.PALM_PAD_RADIUS  # the palm face's half height


def plan_variants(action: str, info: SceneInfo) -> list[dict]:
    """actions.plan_action keywords to try, in order (see PRE_GAPS)."""
    if action == "grasp":
        return [{"lift_retreat": v} for v in (0.0, 0.04, 0.08)]
    top = max(info.object_half_height - PALM_HALF_SPAN, 0.0)  # the face still meets the object
    return [{"work_lift": f * top} for f in (0.0, 0.5, 1.0)]


@dataclasses.dataclass(frozen=True)
class EpisodeSpec:
    """One planned episode: ctrl [S, nu] references per physics step, S = (T - 1) * substeps;
    qpos0 [nq] its start state (the object at its start position)."""

    action: str
    theta: float
    agent: str
    plan: CartesianPlan
    qpos0: np.ndarray  # [nq]
    ctrl: np.ndarray  # [S, nu]
    n_frames: int
    ik_error: float  # worst IK residual along the path


def n_frames(info: SceneInfo, plan: CartesianPlan) -> int:
    """Frames of an episode following `plan` (T): its duration in frames, plus frame 0."""
    return int(math.ceil(plan.duration / info.record_dt - 1e-9)) + 1


def _agent_refs(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    agent: AgentInfo,
    plan: CartesianPlan,
    times: np.ndarray,
) -> tuple[np.ndarray, float]:
    """Joint references [N, n] of the acting agent at `times`, and the worst IK residual."""
    tcp, yaw, opening = actions.sample_plan(plan, times)
    if agent.kind == "hand":
        refs = np.concatenate(
            [tcp - agent.home_tcp, (yaw - agent.home_yaw)[:, None], opening[:, None]], axis=1
        )
        return refs, 0.0
    refs = np.zeros((len(times), len(agent.ctrl_ids)))
    q = agent.home_ctrl[:6].copy()
    worst = 0.0
    for i in range(len(times)):
        q, err = ik.solve_ik(
            model,
            data,
            agent.tcp_site_id,
            agent.joint_qpos_adr[:6],
            agent.dof_adr[:6],
            tcp[i],
            ik.horizontal_rotation(yaw[i]),
            q,
            max_iters=30,
            tol=1e-7,
        )
        worst = max(worst, err)
        refs[i, :6] = q
    refs[:, 6] = opening
    return refs, worst


def _object_clearance(
    model: mujoco.MjModel,
    info: SceneInfo,
    agent: AgentInfo,
    plan: CartesianPlan,
    refs: np.ndarray,
    times: np.ndarray,
    start: np.ndarray,
) -> float:
    """Smallest distance (m), less OBJECT_CLEARANCE, between the object and the agent's own links
    (hand excluded) along the plan: at its start position until the planned contact, then where
    the plan carries it (at the TCP for grasps; in front of the palm for pushes and pulls); inf
    for a floating hand. start [3]: the object's start position."""
    if agent.kind == "hand":
        return float("inf")
    data = mujoco.MjData(model)
    hand = set(info.hand_geom_ids.tolist())
    links = [int(g) for g in agent.geom_ids if g not in hand]
    adr = info.object_qpos_adr
    ahead = info.object_radius - (robot.TCP_OFFSET - robot.PUSH_OFFSET)  # centre past the TCP
    best = float("inf")
    for q, t in zip(refs, times, strict=True):
        data.qpos[agent.joint_qpos_adr[:6]] = q[:6]
        mujoco.mj_kinematics(model, data)
        tool = data.site_xmat[agent.tcp_site_id].reshape(3, 3)[:, 2]
        carried = (
            data.site_xpos[agent.tcp_site_id] + (0 if plan.action == "grasp" else ahead) * tool
        )
        data.qpos[adr : adr + 3] = start if t < plan.contact_time else carried
        data.qpos[adr + 3 : adr + 7] = (1.0, 0.0, 0.0, 0.0)
        mujoco.mj_kinematics(model, data)
        for g in links:
            d = mujoco.mj_geomDistance(model, data, info.object_geom_id, g, 0.2, None)
            best = min(best, d)
    return best - OBJECT_CLEARANCE


def start_state(info: SceneInfo, object_xy=(0.0, 0.0)) -> np.ndarray:
    """qpos0 [nq] with the object resting at `object_xy` (world, m) instead of the origin."""
    qpos = info.qpos0.copy()
    qpos[info.object_qpos_adr : info.object_qpos_adr + 2] += np.asarray(object_xy, float)
    return qpos


def plan_episodes(
    model: mujoco.MjModel,
    info: SceneInfo,
    actions_: Sequence[str],
    thetas: np.ndarray,
    agent: str = "self",
    object_xy: np.ndarray | None = None,
    timings: Sequence[actions.Timing] | None = None,
) -> list[EpisodeSpec]:
    """Plans one episode per (action, theta) for `agent` ('self' or 'other').

    thetas [B] are agent-frame angles (see envs/actions.py); object_xy [B, 2] the object's start
    offsets from the table spot (default 0), the plans aiming at it; timings [B] the episodes'
    speeds (default actions.Timing()). Raises ValueError for unknown actions or agents,
    mismatched lengths, or a target the arm cannot reach.
    """
    thetas = np.atleast_1d(np.asarray(thetas, dtype=np.float64))
    b = len(thetas)
    if len(actions_) != b:
        raise ValueError(f"got {len(actions_)} actions but {b} thetas")
    object_xy = np.zeros((b, 2)) if object_xy is None else np.asarray(object_xy, float)
    timings = [actions.Timing()] * b if timings is None else list(timings)
    if object_xy.shape != (b, 2) or len(timings) != b:
        raise ValueError(f"object_xy must be [{b}, 2] and timings [{b}]")
    for action, theta in zip(actions_, thetas, strict=True):
        actions.validate_action(action, float(theta), agent, info)
    data = mujoco.MjData(model)
    acting = info.agents[agent]
    specs = []
    for action, theta, xy, timing in zip(actions_, thetas, object_xy, timings, strict=True):
        qpos0 = start_state(info, xy)
        data.qpos[:] = qpos0
        obj = qpos0[info.object_qpos_adr : info.object_qpos_adr + 3]
        best = None
        for gap, extra in itertools.product(PRE_GAPS, plan_variants(action, info)):
            plan = actions.plan_action(
                action, float(theta), info, agent, obj, timing, pre_gap=gap, **extra
            )
            frame_t = np.arange(n_frames(info, plan)) * info.record_dt
            refs, err = _agent_refs(model, data, acting, plan, frame_t)
            if err > IK_TOLERANCE:
                continue
            clear = _object_clearance(model, info, acting, plan, refs, frame_t, obj)
            if best is None or clear > best[0]:
                best = (clear, plan, refs, err)
            if clear > 0:
                break
        if best is not None:
            _, plan, refs, err = best
        frames = n_frames(info, plan)
        frame_t = np.arange(frames) * info.record_dt
        step_t = np.arange(1, (frames - 1) * info.substeps + 1) * info.timestep  # step ends
        if err > IK_TOLERANCE:
            raise ValueError(f"{action} at theta={theta:.3f} is out of reach (IK error {err:.3g})")
        ctrl = np.tile(info.ctrl0, (len(step_t), 1))
        for j, cid in enumerate(acting.ctrl_ids):
            ctrl[:, cid] = np.interp(step_t, frame_t, refs[:, j])
        specs.append(EpisodeSpec(action, float(theta), agent, plan, qpos0, ctrl, frames, err))
    return specs


def _check_specs(info: SceneInfo, specs: Sequence[EpisodeSpec]) -> int:
    """The batch's frame count (its longest episode's)."""
    if not specs:
        raise ValueError("no episodes to roll out")
    return max(s.n_frames for s in specs)


def _padded_ctrl(info: SceneInfo, specs: Sequence[EpisodeSpec], frames: int) -> np.ndarray:
    """ctrl [B, (frames - 1) * substeps, nu]: shorter episodes hold their last references."""
    steps = (frames - 1) * info.substeps
    out = np.empty((len(specs), steps, specs[0].ctrl.shape[1]))
    for i, s in enumerate(specs):
        out[i, : len(s.ctrl)] = s.ctrl
        out[i, len(s.ctrl) :] = s.ctrl[-1] if len(s.ctrl) else info.ctrl0
    return out


# ---------------------------------------------------------------------------------------------
# MJX


def _touching(d: mjx.Data, object_geom: int, finger_geoms: tuple[int, ...]) -> jax.Array:
    """Whether any of the hand geoms `finger_geoms` penetrates the object geom in `d`."""
    contact = d._impl.contact
    g1, g2 = contact.geom[:, 0], contact.geom[:, 1]
    fingers = jnp.asarray(finger_geoms)
    is_finger = lambda g: jnp.any(g[:, None] == fingers[None, :], axis=1)
    pair = (is_finger(g1) & (g2 == object_geom)) | (is_finger(g2) & (g1 == object_geom))
    return jnp.any(pair & (contact.dist < 0))


@functools.partial(jax.jit, static_argnames=("object_geom", "finger_geoms", "chunk"))
def _mjx_batch(
    mx: mjx.Model,
    d0: mjx.Data,
    qpos0: jax.Array,
    ctrl: jax.Array,
    object_geom: int,
    finger_geoms: tuple[int, ...],
    chunk: int,
):
    """qpos0 [B, nq], ctrl [B, T-1, substeps, nu] -> qpos [B, T, nq], contact [B, T].

    Episodes run `chunk` at a time (lax.map over chunks); chunk = B is one batch. The scans
    run over time with a vmapped step inside, not a vmap of the scans: vmapping a scan makes
    JAX re-batch its body (here nested twice); this order cut tracing from 5.7 s to 3.4 s on
    a CPU.
    """

    def step(d, c):
        d = mjx.step(mx, d.replace(ctrl=c))
        return d, _touching(d, object_geom, finger_geoms)

    def start(q0, c0):
        return d0.replace(qpos=q0, ctrl=c0)

    if chunk == 1:  # plain sequential map of unbatched episodes: no batching overhead
        return jax.lax.map(lambda x: _episodes(step, start, *x), (qpos0, ctrl))

    def batch(q0, c):  # [C, nq], [C, T-1, substeps, nu] -> time-major inside, batch-major out
        out = _episodes(jax.vmap(step), jax.vmap(start), q0, jnp.moveaxis(c, 0, 2))
        return jax.tree.map(lambda x: jnp.moveaxis(x, 0, 1), out)

    return _chunked(batch, qpos0, ctrl, chunk)


def _episodes(step, start, qpos0: jax.Array, ctrl: jax.Array):
    """One episode, qpos0 [nq], ctrl [T-1, substeps, nu] -> qpos [T, nq], contact [T]; or C
    at once with vmapped `step`/`start` and the batch after the time axes: qpos0 [C, nq],
    ctrl [T-1, substeps, C, nu] -> qpos [T, C, nq], contact [T, C]."""

    def substep(carry, c):
        d, touched = carry
        d, touch = step(d, c)
        return (d, touched | touch), None

    def frame(d, block):
        (d, touched), _ = jax.lax.scan(substep, (d, jnp.zeros(block.shape[1:-1], bool)), block)
        return d, (d.qpos, touched)

    _, (qpos, touched) = jax.lax.scan(frame, start(qpos0, ctrl[0, 0]), ctrl)
    first = jnp.zeros((1, *touched.shape[1:]), bool)
    return jnp.concatenate([qpos0[None], qpos]), jnp.concatenate([first, touched])


def _chunked(fn, qpos0: jax.Array, ctrl: jax.Array, chunk: int):
    """Applies batched `fn` to consecutive chunks of `chunk` episodes (B divisible by chunk)."""
    b = qpos0.shape[0]
    split = lambda x: x.reshape(b // chunk, chunk, *x.shape[1:])
    out = jax.lax.map(lambda x: fn(*x), (split(qpos0), split(ctrl)))
    return jax.tree_util.tree_map(lambda x: x.reshape(b, *x.shape[2:]), out)


def default_chunk(batch: int, device: jax.Device | None = None) -> int:
    """Episodes vmapped together: all of them on an accelerator, one at a time on CPU.

    XLA's CPU backend runs vmapped MJX steps several times slower per episode than
    unbatched ones (measured: ~0.6 ms/step alone vs ~2.6 ms/step/episode vmapped), so CPU
    rollouts map over episodes sequentially; GPUs vmap the whole batch.
    """
    platform = (device or jax.devices()[0]).platform
    return batch if platform in ("gpu", "cuda", "rocm", "tpu") else 1


def rollout_mjx(
    model: mujoco.MjModel,
    info: SceneInfo,
    specs: Sequence[EpisodeSpec],
    device: jax.Device | None = None,
    chunk: int | None = None,
) -> dict[str, np.ndarray]:
    """Rolls out all episodes with MJX on `device` (default device); see module doc.

    One jit of a lax.map over chunks of `chunk` episodes, each a lax.scan over frames of a
    lax.scan over physics steps of the vmapped MJX step. chunk defaults to `default_chunk` and
    is rounded down to a divisor of B. Compiles once per (model structure, B, T, chunk); later
    calls reuse it. With JAX's persistent compilation cache on, the traced program is also
    saved there (`_cached_rollout`), so a new process skips tracing and compiling.
    """
    frames = _check_specs(info, specs)
    b = len(specs)
    chunk = default_chunk(b, device) if chunk is None else chunk
    if not 1 <= chunk <= b:
        raise ValueError(f"chunk must be in [1, {b}], got {chunk}")
    while b % chunk:
        chunk -= 1
    mx = mjx.put_model(model, device=device)
    d0 = mjx.make_data(mx)
    qpos0 = np.stack([s.qpos0 for s in specs]).astype(np.float32)
    ctrl = _padded_ctrl(info, specs, frames).reshape(b, frames - 1, info.substeps, -1)
    qpos0, ctrl = jax.device_put((qpos0, ctrl.astype(np.float32)), device)
    static = (int(info.object_geom_id), tuple(int(g) for g in info.hand_geom_ids), chunk)
    out = _cached_rollout(model, mx, d0, qpos0, ctrl, static)
    if out is None:
        out = _mjx_batch(mx, d0, qpos0, ctrl, *static)
    qpos, contact = out
    return _outputs(model, info, specs, np.asarray(qpos, np.float64), np.asarray(contact))


EXPORT_SUBDIR = "dmbn_jax_mjx_rollout"
_EXPORT_FAILED: set[str] = set()  # exports that failed in this process (not retried)


def _export_path(model: mujoco.MjModel, leaves: list, static: tuple) -> pathlib.Path | None:
    """Where the exported rollout for this model, shapes, code, versions and device lives (None
    when JAX's persistent compilation cache is off: the export sits beside its entries)."""
    cache_dir = jax.config.jax_compilation_cache_dir
    if not cache_dir or not jax.config.jax_enable_compilation_cache:
        return None
    mjb = np.empty(mujoco.mj_sizeModel(model), np.uint8)
    mujoco.mj_saveModel(model, None, mjb)  # the whole model: every static field MJX bakes in
    shapes = [(tuple(x.shape), str(x.dtype)) for x in leaves]
    versions = (jax.__version__, mujoco.__version__, importlib.metadata.version("mujoco-mjx"))
    key = repr((versions, jax.devices()[0].device_kind, shapes, static))
    # This file's bytes: an edit of the rollout code must not reuse an old program.
    code = pathlib.Path(__file__).read_bytes()
    digest = hashlib.sha256(mjb.tobytes() + code + key.encode()).hexdigest()
    return pathlib.Path(cache_dir) / EXPORT_SUBDIR / f"{digest}.jax_exported"


@functools.lru_cache(maxsize=8)
def _load_exported(path: str):
    """The jitted call of a serialized export (one per file and process: later batches reuse
    its compiled executable)."""
    return jax.jit(export.deserialize(bytearray(pathlib.Path(path).read_bytes())).call)


def _cached_rollout(model, mx, d0, qpos0, ctrl, static):
    """`_mjx_batch` through a serialized jax.export of it, or None to run it the plain way.

    Tracing MJX's step (vmapped, inside two scans) takes several seconds of Python in every
    new process, and the persistent compilation cache only skips the XLA compile after it.
    The exported StableHLO skips the tracing too: the first run writes it (atomically), later
    runs deserialize it and compile it from the persistent cache. Any failure falls back.
    """
    leaves, treedef = jax.tree.flatten((mx, d0))
    path = _export_path(model, leaves, static)
    if path is None or str(path) in _EXPORT_FAILED:
        return None
    try:
        if not path.exists():

            def flat(leaves, qpos0, ctrl):
                return _mjx_batch(*jax.tree.unflatten(treedef, leaves), qpos0, ctrl, *static)

            exported = export.export(jax.jit(flat))(leaves, qpos0, ctrl)
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
            tmp.write_bytes(exported.serialize())
            os.replace(tmp, path)
        return _load_exported(str(path))(leaves, qpos0, ctrl)
    except Exception as err:  # a JAX without support for some op: the plain path still works
        _EXPORT_FAILED.add(str(path))  # warn and retrace once per process, not every batch
        warnings.warn(f"exported MJX rollout unusable ({err!r}); tracing it instead", stacklevel=2)
        return None


# ---------------------------------------------------------------------------------------------
# C MuJoCo


def _touching_c(d: mujoco.MjData, object_geom: int, finger_geoms: np.ndarray) -> bool:
    if d.ncon == 0:
        return False
    geom = d.contact.geom
    dist = d.contact.dist
    obj = (geom == object_geom).any(axis=1)
    finger = np.isin(geom, finger_geoms).any(axis=1)
    return bool(np.any(obj & finger & (dist < 0)))


def rollout_c(
    model: mujoco.MjModel, info: SceneInfo, specs: Sequence[EpisodeSpec]
) -> dict[str, np.ndarray]:
    """The same episodes stepped one at a time with mujoco.mj_step (float64); see module doc.

    Each episode runs for its own frames only; its rows past them repeat its last state.
    """
    frames = _check_specs(info, specs)
    data = mujoco.MjData(model)
    qpos = np.zeros((len(specs), frames, model.nq))
    contact = np.zeros((len(specs), frames), bool)
    for e, spec in enumerate(specs):
        mujoco.mj_resetData(model, data)
        data.qpos[:] = spec.qpos0
        data.ctrl[:] = spec.ctrl[0] if len(spec.ctrl) else info.ctrl0
        qpos[e, 0] = data.qpos
        for k in range(1, spec.n_frames):
            touched = False
            for c in spec.ctrl[(k - 1) * info.substeps : k * info.substeps]:
                data.ctrl[:] = c
                mujoco.mj_step(model, data)
                touched = touched or _touching_c(data, info.object_geom_id, info.hand_geom_ids)
            qpos[e, k] = data.qpos
            contact[e, k] = touched
        qpos[e, spec.n_frames :] = qpos[e, spec.n_frames - 1]
    return _outputs(model, info, specs, qpos, contact)


# ---------------------------------------------------------------------------------------------
# Recorded quantities (shared by both rollouts)


def _tcp_poses(model: mujoco.MjModel, qpos: np.ndarray, site_id: int) -> np.ndarray:
    """TCP pose [B, T, 7] (position, quaternion w-first, sign-continuous in time) from qpos."""
    data = mujoco.MjData(model)
    out = np.zeros((*qpos.shape[:2], 7))
    quat = np.zeros(4)
    for idx in np.ndindex(*qpos.shape[:2]):
        data.qpos[:] = qpos[idx]
        mujoco.mj_kinematics(model, data)
        mujoco.mju_mat2Quat(quat, data.site_xmat[site_id])
        out[idx][:3] = data.site_xpos[site_id]
        out[idx][3:] = quat
    # q and -q are the same rotation: keep each episode on one hemisphere, so it is continuous.
    flip = np.cumprod(np.sign(np.sum(out[:, 1:, 3:] * out[:, :-1, 3:], axis=-1) + 1e-12), axis=1)
    out[:, 1:, 3:] *= flip[..., None]
    return out


def _outputs(
    model: mujoco.MjModel,
    info: SceneInfo,
    specs: Sequence[EpisodeSpec],
    qpos: np.ndarray,
    contact: np.ndarray,
) -> dict[str, np.ndarray]:
    frames = qpos.shape[1]
    me = info.agents["self"]
    adr = info.object_qpos_adr
    length = np.array([s.n_frames for s in specs])
    contact = contact & (np.arange(frames)[None] < length[:, None])
    touched = contact.any(axis=1)
    frame_steps = np.arange(frames) * info.substeps - 1  # ctrl index applied at the end of frame
    ctrl = _padded_ctrl(info, specs, frames)
    ref = ctrl[:, np.maximum(frame_steps, 0)][:, :, me.ctrl_ids]
    ref[:, 0] = np.stack([s.qpos0[me.joint_qpos_adr] for s in specs])
    out = {
        "qpos": qpos.astype(np.float32),
        "joint": qpos[:, :, me.joint_qpos_adr].astype(np.float32),
        "object_pos": qpos[:, :, adr : adr + 3].astype(np.float32),
        "object_quat": qpos[:, :, adr + 3 : adr + 7].astype(np.float32),
        "ee_pose": _tcp_poses(model, qpos, me.tcp_site_id).astype(np.float32),
        "joint_ref": ref.astype(np.float32),
        "contact": contact,
        "touch_step": np.where(touched, contact.argmax(axis=1), -1).astype(np.int32),
        "length": length.astype(np.int32),
        "time": (np.arange(frames) * info.record_dt).astype(np.float32),
        "action": np.array([s.action for s in specs]),
        "theta": np.array([s.theta for s in specs]),
    }
    if info.has_other:
        other = info.agents["other"]
        out["other_joint"] = qpos[:, :, other.joint_qpos_adr].astype(np.float32)
        out["other_ee_pose"] = _tcp_poses(model, qpos, other.tcp_site_id).astype(np.float32)
    return out


def agent_clearance(
    model: mujoco.MjModel, info: SceneInfo, qpos: np.ndarray, distmax: float = 0.2
) -> float:
    """Smallest signed distance (m) between our robot's and the other agent's collision geoms
    over recorded states qpos [T, nq] (negative: they interpenetrate); `distmax` if farther.

    mujoco.mj_geomDistance on every pair whose bounding spheres come within distmax.
    """
    if not info.has_other:
        raise ValueError("the scene has no other agent")
    data = mujoco.MjData(model)
    ours, theirs = info.agents["self"].geom_ids, info.agents["other"].geom_ids
    rb = model.geom_rbound
    best = distmax
    for q in np.atleast_2d(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        centre = data.geom_xpos
        gap = np.linalg.norm(centre[ours][:, None] - centre[theirs][None], axis=-1)
        gap -= rb[ours][:, None] + rb[theirs][None]
        for i, j in zip(*np.nonzero(gap < best), strict=True):
            d = mujoco.mj_geomDistance(model, data, int(ours[i]), int(theirs[j]), distmax, None)
            best = min(best, d)
    return float(best)
