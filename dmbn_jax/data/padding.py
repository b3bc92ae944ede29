"""Padding variable-length episodes into one batch with masks and normalised time."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from dmbn_jax.data.schema import Episode


@dataclasses.dataclass(frozen=True)
class PaddedData:
    """N episodes padded to the longest one (Tmax).

    arrays: name -> [N, Tmax, ...] zero padded, dtype kept (images stay uint8).
    mask: bool [N, Tmax], True on real steps. t: float32 [N, Tmax], linspace(0, 1, T_i) on real
    steps, 0 in padding. lengths: int32 [N]. actions: N labels. thetas: float32 [N], NaN if
    unknown. indices: int64 [N], the episodes' indices in their dataset.
    """

    arrays: dict[str, np.ndarray]
    mask: np.ndarray
    t: np.ndarray
    lengths: np.ndarray
    actions: list[str]
    thetas: np.ndarray
    indices: np.ndarray

    @property
    def num_episodes(self) -> int:
        return int(self.lengths.shape[0])


def normalised_time(length: int) -> np.ndarray:
    """float32 [length]: linspace(0, 1, length), the authors' per-trajectory time ([0] if T=1)."""
    return np.linspace(0.0, 1.0, int(length), dtype=np.float32)


def pad_episodes(
    episodes: Sequence[Episode],
    names: Sequence[str] | None = None,
    indices: Sequence[int] | None = None,
) -> PaddedData:
    """Stack episodes into PaddedData; names picks modalities (default: all of the first's)."""
    if not episodes:
        raise ValueError("pad_episodes needs at least one episode")
    names = list(episodes[0].arrays) if names is None else list(names)
    for j, ep in enumerate(episodes):
        missing = [n for n in names if n not in ep.arrays]
        if missing:
            raise KeyError(f"episode {j} has no modality {missing}; it has {sorted(ep.arrays)}")
    lengths = np.array([ep.length for ep in episodes], dtype=np.int32)
    n, tmax = len(episodes), int(lengths.max())
    arrays = {}
    for name in names:
        first = episodes[0].arrays[name]
        out = np.zeros((n, tmax, *first.shape[1:]), dtype=first.dtype)
        for j, ep in enumerate(episodes):
            out[j, : lengths[j]] = ep.arrays[name]
        arrays[name] = out
    mask = np.arange(tmax)[None, :] < lengths[:, None]
    t = np.zeros((n, tmax), dtype=np.float32)
    for j, length in enumerate(lengths):
        t[j, :length] = normalised_time(length)
    thetas = np.array([np.nan if ep.theta is None else ep.theta for ep in episodes], np.float32)
    idx = np.arange(n) if indices is None else np.asarray(indices)
    if idx.shape != (n,):
        raise ValueError(f"indices has shape {idx.shape}, expected ({n},)")
    return PaddedData(
        arrays=arrays,
        mask=mask,
        t=t,
        lengths=lengths,
        actions=[ep.action for ep in episodes],
        thetas=thetas,
        indices=idx.astype(np.int64),
    )
