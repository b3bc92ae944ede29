"""Train/val/test splits: reproducible from a seed, optionally stratified by a label."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

DEFAULT_FRACTIONS: dict[str, float] = {"train": 0.8, "test": 0.2}


def _check_fractions(fractions: Mapping[str, float]) -> None:
    if not fractions:
        raise ValueError("fractions must name at least one split")
    for name, f in fractions.items():
        if not isinstance(name, str) or not name:
            raise ValueError(f"split names must be non-empty strings, got {name!r}")
        if not 0.0 <= float(f) <= 1.0:
            raise ValueError(f"fraction of split '{name}' must be in [0, 1], got {f}")
    total = sum(float(f) for f in fractions.values())
    if abs(total - 1.0) > 1e-6:
        raise ValueError(f"split fractions must sum to 1, got {total} from {dict(fractions)}")


def _allocate(m: int, fractions: Mapping[str, float]) -> list[int]:
    """Split m items into counts proportional to fractions (largest remainder, ties by order)."""
    exact = np.array([float(f) * m for f in fractions.values()])
    counts = np.floor(exact).astype(int)
    order = np.argsort(-(exact - counts), kind="stable")
    counts[order[: m - counts.sum()]] += 1
    return counts.tolist()


def make_splits(
    n: int,
    fractions: Mapping[str, float] = DEFAULT_FRACTIONS,
    seed: int = 0,
    stratify_by: Sequence[str] | None = None,
) -> dict[str, list[int]]:
    """Deterministic random splits of episode indices 0..n-1.

    fractions: split name -> fraction (sum 1). stratify_by: one label per episode (e.g. the
    actions); each label's episodes are divided in the given fractions separately, so every
    split keeps the label mix. Same (n, fractions, seed, labels) -> same splits.
    Returns split name -> sorted list of indices; the splits partition 0..n-1.
    """
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    _check_fractions(fractions)
    labels = [""] * n if stratify_by is None else [str(s) for s in stratify_by]
    if len(labels) != n:
        raise ValueError(f"stratify_by has {len(labels)} labels for {n} episodes")
    rng = np.random.default_rng(seed)
    out: dict[str, list[int]] = {name: [] for name in fractions}
    for label in sorted(set(labels)):
        members = np.array([i for i, lab in enumerate(labels) if lab == label])
        members = members[rng.permutation(len(members))]
        start = 0
        for name, count in zip(fractions, _allocate(len(members), fractions), strict=True):
            out[name].extend(int(i) for i in members[start : start + count])
            start += count
    return {name: sorted(idx) for name, idx in out.items()}


def validate_splits(
    splits: Mapping[str, Sequence[int]], n: int, where: str
) -> dict[str, list[int]]:
    """Check split name -> indices: ints in [0, n), no repeats, no index in two splits.

    Returns the splits with sorted plain-int lists. Raises ValueError naming `where`.
    """
    if not isinstance(splits, Mapping):
        raise ValueError(f"{where}: splits must map a split name to a list of indices")
    seen: dict[int, str] = {}
    out: dict[str, list[int]] = {}
    for name, idx in splits.items():
        if not isinstance(name, str) or not name:
            raise ValueError(f"{where}: split names must be non-empty strings, got {name!r}")
        values = list(idx)
        if not all(isinstance(i, int | np.integer) and not isinstance(i, bool) for i in values):
            raise ValueError(f"{where}: split '{name}' must hold integer indices")
        for i in values:
            if not 0 <= int(i) < n:
                raise ValueError(f"{where}: split '{name}' has index {i} outside [0, {n})")
            if int(i) in seen:
                other = seen[int(i)]
                problem = "repeats" if other == name else f"shares with split '{other}'"
                raise ValueError(f"{where}: split '{name}' {problem} index {i}")
            seen[int(i)] = name
        out[name] = sorted(int(i) for i in values)
    return out
