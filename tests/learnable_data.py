"""Small learnable datasets for the tests (written with DatasetWriter; the random ones of the
data-format tests are dmbn_jax.data.synthetic's).

Each episode has a per-episode angle theta; the 7 joints are smooth functions of (t, theta),
the image shows a bright square whose position follows the first two joints on a dark
background, and 'object_pos' starts moving at 60% of the episode (so the conditioning rule
has a contact to find). Learnable, cheap, deterministic for a seed.
"""

from __future__ import annotations

import os

import numpy as np

from dmbn_jax.data import DatasetWriter, Episode


def learnable_episode(length: int, image_size: int, theta: float, action: str = "push") -> Episode:
    """One episode: image uint8 [T, S, S, 3], joint float32 [T, 7], object_pos float32 [T, 3]."""
    t = np.linspace(0.0, 1.0, length, dtype=np.float32)
    phase = np.arange(7, dtype=np.float32)[None, :]
    joint = 0.5 * np.sin(np.pi * t[:, None] * (1.0 + 0.2 * phase) + theta + phase)
    joint[:, 6] = -0.05 * (1.0 + np.cos(np.pi * t + theta))  # hand opening, ~ -0.1..0
    s = image_size
    images = np.full((length, s, s, 3), 20, np.uint8)
    half = max(s // 8, 1)
    cx = ((0.5 + 0.35 * joint[:, 0]) * s).astype(int)
    cy = ((0.5 + 0.35 * joint[:, 1]) * s).astype(int)
    color = np.array([230, 200 if action == "push" else 60, 40], np.uint8)
    for i in range(length):
        images[i, max(cy[i] - half, 0) : cy[i] + half, max(cx[i] - half, 0) : cx[i] + half] = color
    contact = int(0.6 * (length - 1))
    obj = np.zeros((length, 3), np.float32)
    obj[:, 2] = 0.915
    obj[contact:, 0] = 0.3 * (t[contact:] - t[contact])
    return Episode(
        arrays={"image": images, "joint": joint.astype(np.float32), "object_pos": obj},
        action=action,
        theta=float(theta),
    )


def write_learnable_dataset(
    path: str | os.PathLike,
    num_episodes: int = 4,
    image_size: int = 32,
    lengths: tuple[int, int] = (12, 20),
    seed: int = 0,
    splits: dict[str, list[int]] | None = None,
) -> str:
    """Write ``num_episodes`` episodes with lengths drawn in [lengths[0], lengths[1]].

    splits default: val = the last max(1, N // 4) episodes, train = the others.
    """
    rng = np.random.default_rng(seed)
    with DatasetWriter(path, source="learnable (tests/learnable_data.py)", seed=seed) as w:
        for i in range(num_episodes):
            length = int(rng.integers(lengths[0], lengths[1] + 1))
            theta = float(rng.uniform(0.0, np.pi))
            w.add(learnable_episode(length, image_size, theta, "push" if i % 2 == 0 else "grasp"))
        n_val = max(1, num_episodes // 4) if num_episodes > 1 else 0
        default = {
            "train": list(range(num_episodes - n_val)),
            "val": list(range(num_episodes - n_val, num_episodes)),
        }
        w.set_splits(splits=splits or default)
    return str(path)
