"""Small random episodes and datasets, for tests and examples of other components."""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

from dmbn_jax.data.reader import Dataset, load_dataset
from dmbn_jax.data.schema import Episode
from dmbn_jax.data.writer import DatasetWriter


def synthetic_episode(
    rng: np.random.Generator,
    length: int,
    image_hw: tuple[int, int] = (32, 32),
    action: str = "push",
    theta: float | None = None,
    info: dict | None = None,
) -> Episode:
    """Random episode: image uint8 [T, H, W, 3], joint/ee_pose float32 [T, 7], object_pos [T, 3]."""
    h, w = image_hw
    return Episode(
        arrays={
            "image": rng.integers(0, 256, (length, h, w, 3), dtype=np.uint8),
            "joint": rng.normal(size=(length, 7)).astype(np.float32),
            "ee_pose": rng.normal(size=(length, 7)).astype(np.float32),
            "object_pos": rng.normal(size=(length, 3)).astype(np.float32),
        },
        action=action,
        theta=theta,
        info={} if info is None else info,
    )


def write_synthetic_dataset(
    path: str | os.PathLike,
    lengths: Sequence[int],
    seed: int = 0,
    image_hw: tuple[int, int] = (32, 32),
    actions: Sequence[str] = ("push", "grasp"),
) -> Dataset:
    """Dataset of len(lengths) random episodes, actions cycling through `actions`."""
    rng = np.random.default_rng(seed)
    with DatasetWriter(path, source="synthetic", seed=seed, scene={"kind": "random"}) as writer:
        for i, length in enumerate(lengths):
            action = actions[i % len(actions)]
            theta = float(rng.uniform(-np.pi, np.pi))
            writer.add(synthetic_episode(rng, length, image_hw, action, theta, {"i": i}))
    return load_dataset(path)
