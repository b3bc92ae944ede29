"""Our robot's own recorded pushes and grasps for the mirror judge's tests: a library of
training-like trajectories of known action and angle, and queries to judge against it."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from dmbn_jax.mirror import execution  # isort: skip (envs.render picks the GL backend first)
from dmbn_jax.mirror import scenarios as mirror_scenarios

LIBRARY = [("push", a) for a in (0, 90, 180, 270)] + [("grasp", a) for a in (0, 90, 180, 270)]


def held(arrays, length: int | None = None) -> np.ndarray:
    """Episodes of different lengths stacked [B, T, ...], each holding its last frame (as a
    rollout does past an episode's end)."""
    length = length or max(len(a) for a in arrays)
    return np.stack([np.concatenate([a, np.repeat(a[-1:], length - len(a), 0)]) for a in arrays])


def simulate(items: Sequence[tuple[str, float]], image_size: int):
    """Observations of our robot doing (action, angle in degrees) each, in the default scene."""
    scen = [
        mirror_scenarios.Scenario(f"{a}{t}", "default", "self", a, math.radians(t))
        for a, t in items
    ]
    return mirror_scenarios.simulate(scen, image_size)


def recorded(queries: Sequence[tuple[str, float]], image_size: int):
    """(a Library of LIBRARY's recorded episodes, the observations of ``queries``)."""
    lib_obs, obs = simulate(LIBRARY, image_size), simulate(queries, image_size)
    lib = execution.Library(
        images=held([o.images for o in lib_obs]),
        lengths=np.array([len(o.images) for o in lib_obs]),
        actions=tuple(a for a, _ in LIBRARY),
        thetas=np.array([math.radians(t) for _, t in LIBRARY]),
        indices=np.arange(len(LIBRARY)),
    )
    return lib, obs
