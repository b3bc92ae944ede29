"""Executing a given joint trajectory with physics: references in, the object's effect out.

A joint trajectory [T, n] (one row per recorded frame, e.g. one a model imagined) becomes the
acting agent's position-servo references, linearly interpolated to every physics step exactly as
planned episodes are (envs/rollout.py); the other agents hold their home references. The
episode then runs with full contact physics (C MuJoCo or MJX): nothing is placed or welded, the
object moves only if the fingers really push or lift it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

# isort: off
from envs.collect import effect_stats  # first: envs.render picks the GL backend for mujoco

# isort: on
import mujoco
import numpy as np

from envs.rollout import EpisodeSpec, rollout_c, rollout_mjx
from envs.scene import SceneInfo

EXECUTED = "executed"  # the action label of an executed trajectory (no plan behind it)


def reference_episodes(info: SceneInfo, refs: np.ndarray, agent: str = "self") -> list[EpisodeSpec]:
    """One episode per joint trajectory: refs [B, T, n] (n = the agent's actuators: 6 arm joints
    + hand opening for an arm) -> EpisodeSpecs with ctrl [(T-1) * substeps, nu].

    Raises ValueError for a missing agent, a wrong shape or non-finite references.
    """
    if agent not in info.agents:
        raise ValueError(f"scene variant {info.config.variant!r} has no {agent!r} agent")
    acting = info.agents[agent]
    refs = np.asarray(refs, np.float64)
    n = len(acting.ctrl_ids)
    if refs.ndim != 3 or refs.shape[2] != n or refs.shape[1] < 2:
        raise ValueError(f"joint references must be [B, T >= 2, {n}], got {refs.shape}")
    if not np.all(np.isfinite(refs)):
        raise ValueError("joint references contain non-finite values")
    frames = refs.shape[1]
    frame_t = np.arange(frames) * info.record_dt
    step_t = np.arange(1, (frames - 1) * info.substeps + 1) * info.timestep
    specs = []
    for r in refs:
        ctrl = np.tile(info.ctrl0, (len(step_t), 1))
        for j, cid in enumerate(acting.ctrl_ids):
            ctrl[:, cid] = np.interp(step_t, frame_t, r[:, j])
        specs.append(
            EpisodeSpec(EXECUTED, math.nan, agent, None, info.qpos0.copy(), ctrl, frames, 0.0)
        )
    return specs


def execute(
    model: mujoco.MjModel,
    info: SceneInfo,
    refs: np.ndarray,
    agent: str = "self",
    physics: str = "c",
) -> dict[str, np.ndarray]:
    """Roll out joint trajectories refs [B, T, n] with physics ('c' or 'mjx'); returns the
    rollout's arrays (envs/rollout.py: qpos, joint, object_pos, contact, ...)."""
    if physics not in ("c", "mjx"):
        raise ValueError(f"physics must be 'c' or 'mjx', got {physics!r}")
    specs = reference_episodes(info, refs, agent)
    return (rollout_c if physics == "c" else rollout_mjx)(model, info, specs)


def object_effect(object_pos: np.ndarray, yaw: float = 0.0) -> Mapping[str, float]:
    """What happened to the object: object_pos [T, 3] (m) -> push_distance (horizontal travel
    start to end, m), lift_height (final rise, m), max_lift_height (m) and direction (rad, of the
    horizontal travel in the frame of an agent whose base has world yaw `yaw`, wrapped to
    [-pi, pi))."""
    stats = dict(effect_stats(object_pos))
    d = np.asarray(object_pos[-1, :2], np.float64) - np.asarray(object_pos[0, :2], np.float64)
    world = math.atan2(d[1], d[0])
    stats["direction"] = float((world - yaw + math.pi) % (2 * math.pi) - math.pi)
    return stats
