"""Error metrics of predicted trajectories and the latent blending ratio (plain numpy).

Units, as in the training evaluation (``dmbn_jax.training.evaluate``):
- images: predictions float in [0, 1]; truth uint8 (divided by 255) or float in [0, 1].
  ``image_mse`` is the mean squared error per pixel value (each of H x W x C) in [0, 1] units;
  ``image_mae_255`` the mean absolute error per pixel value on the 0-255 scale (the unit the
  MVAE paper reported).
- vectors (joints): raw dataset units (radians for the arm joints); ``vector_mse`` / ``vector_mae``
  per value.

Per-step errors are arrays [N, T] (episodes x steps, padding included); ``episode_means`` averages
each episode over its valid steps, and a dataset's error is the mean of its episodes' errors.
"""

from __future__ import annotations

import numpy as np

# ----------------------------------------------------------------------------- per-step errors


def _unit_image(x: np.ndarray) -> np.ndarray:
    """uint8 -> float64 / 255; float stays (assumed in [0, 1])."""
    x = np.asarray(x)
    if x.dtype == np.uint8:
        return x.astype(np.float64) / 255.0
    if not np.issubdtype(x.dtype, np.floating):
        raise ValueError(f"images must be uint8 or float in [0, 1], got dtype {x.dtype}")
    return x.astype(np.float64)


def _check_pair(pred: np.ndarray, true: np.ndarray, step_ndim: int) -> None:
    if np.shape(pred) != np.shape(true):
        raise ValueError(f"prediction {np.shape(pred)} and truth {np.shape(true)} differ in shape")
    if np.ndim(pred) < step_ndim:
        raise ValueError(f"expected [..., {step_ndim} per-step axes], got shape {np.shape(pred)}")


def _reduce_step(err: np.ndarray, step_ndim: int) -> np.ndarray:
    """Mean over the trailing per-step axes: [..., *step] -> [...]."""
    return err.reshape(*err.shape[: err.ndim - step_ndim], -1).mean(axis=-1)


def image_mse(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Per-step MSE per pixel value in [0, 1] units. [..., H, W, C] x2 -> [...]."""
    _check_pair(pred, true, 3)
    return _reduce_step(np.square(_unit_image(pred) - _unit_image(true)), 3)


def image_mae_255(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Per-step mean absolute error per pixel value on the 0-255 scale. [..., H, W, C] -> [...]."""
    _check_pair(pred, true, 3)
    return _reduce_step(255.0 * np.abs(_unit_image(pred) - _unit_image(true)), 3)


def vector_mse(pred: np.ndarray, true: np.ndarray, step_ndim: int = 1) -> np.ndarray:
    """Per-step MSE per value (raw units). [..., D] x2 -> [...]."""
    _check_pair(pred, true, step_ndim)
    diff = np.asarray(pred, np.float64) - np.asarray(true, np.float64)
    return _reduce_step(np.square(diff), step_ndim)


def vector_mae(pred: np.ndarray, true: np.ndarray, step_ndim: int = 1) -> np.ndarray:
    """Per-step mean absolute error per value (raw units). [..., D] x2 -> [...]."""
    _check_pair(pred, true, step_ndim)
    diff = np.asarray(pred, np.float64) - np.asarray(true, np.float64)
    return _reduce_step(np.abs(diff), step_ndim)


METRICS_BY_KIND = {
    "image": {"mse": image_mse, "mae_255": image_mae_255},
    "vector": {"mse": vector_mse, "mae": vector_mae},
}


def step_errors(kind: str, pred: np.ndarray, true: np.ndarray, step_ndim: int) -> dict:
    """Every metric of a modality kind: metric name -> per-step errors [...]."""
    if kind not in METRICS_BY_KIND:
        raise ValueError(f"unknown modality kind {kind!r}; known: {sorted(METRICS_BY_KIND)}")
    if kind == "image":
        return {name: fn(pred, true) for name, fn in METRICS_BY_KIND[kind].items()}
    return {name: fn(pred, true, step_ndim) for name, fn in METRICS_BY_KIND[kind].items()}


# ----------------------------------------------------------------------------- aggregation


def _check_steps(err: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    err, mask = np.asarray(err, np.float64), np.asarray(mask, bool)
    if err.ndim != 2 or err.shape != mask.shape:
        raise ValueError(f"errors and mask must both be [N, T], got {err.shape} and {mask.shape}")
    return err, mask


def episode_means(err: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Mean error of each episode over its valid steps. [N, T], bool [N, T] -> [N].

    An episode without valid steps is an error (its mean is undefined).
    """
    err, mask = _check_steps(err, mask)
    count = mask.sum(axis=1)
    if np.any(count == 0):
        raise ValueError(f"episodes {np.flatnonzero(count == 0).tolist()} have no valid step")
    return np.where(mask, err, 0.0).sum(axis=1) / count


def mean_and_spread(values) -> tuple[float, float]:
    """(mean, sample standard deviation (ddof 1; 0 for a single value)) of a 1-D sequence."""
    v = np.asarray(values, np.float64).reshape(-1)
    if v.size == 0:
        raise ValueError("mean_and_spread of no values")
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0


def error_by_offset(
    err: np.ndarray, mask: np.ndarray, cond: np.ndarray, direction: str = "both"
) -> dict[str, np.ndarray]:
    """Error as a function of the number of steps away from the conditioning step.

    err, mask: [N, T]; cond: int [N], each episode's conditioning step. direction: 'both' groups
    steps by |t - c| (0, 1, 2, ...), 'forward' keeps t >= c, 'backward' t <= c (offset c - t).
    Returns {'offset': int [K], 'mean': [K], 'std': [K] (over the points at that offset, ddof 0),
    'sem': [K] (std / sqrt(count)), 'count': int [K]} for the offsets that occur.
    """
    err, mask = _check_steps(err, mask)
    cond = np.asarray(cond, np.int64).reshape(-1)
    if cond.shape[0] != err.shape[0]:
        raise ValueError(f"cond has {cond.shape[0]} entries for {err.shape[0]} episodes")
    lengths = mask.sum(axis=1)
    if np.any(cond < 0) or np.any(cond >= np.maximum(lengths, 1)):
        raise ValueError("conditioning steps must lie inside their episodes")
    signed = np.arange(err.shape[1])[None, :] - cond[:, None]
    if direction == "both":
        offset, keep = np.abs(signed), mask
    elif direction == "forward":
        offset, keep = signed, mask & (signed >= 0)
    elif direction == "backward":
        offset, keep = -signed, mask & (signed <= 0)
    else:
        raise ValueError(f"direction must be 'both', 'forward' or 'backward', got {direction!r}")
    off, val = offset[keep], err[keep]
    offsets = np.unique(off)
    count = np.array([np.sum(off == k) for k in offsets], np.int64)
    mean = np.array([val[off == k].mean() for k in offsets])
    std = np.array([val[off == k].std() for k in offsets])
    return {
        "offset": offsets.astype(np.int64),
        "mean": mean,
        "std": std,
        "sem": std / np.sqrt(count),
        "count": count,
    }


# ----------------------------------------------------------------------------- latent space


def pairwise_distances(a: np.ndarray, b: np.ndarray, chunk: int = 1024) -> np.ndarray:
    """Euclidean distances [P, Q] between rows of a [P, L] and b [Q, L] (float64, chunked)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise ValueError(f"expected [P, L] and [Q, L], got {a.shape} and {b.shape}")
    out = np.empty((a.shape[0], b.shape[0]))
    b2 = np.sum(b * b, axis=1)
    for i in range(0, a.shape[0], chunk):
        x = a[i : i + chunk]
        d2 = np.sum(x * x, axis=1)[:, None] + b2[None, :] - 2.0 * x @ b.T
        out[i : i + chunk] = np.sqrt(np.maximum(d2, 0.0))
    return out


def blending_distances(z_a: np.ndarray, z_b: np.ndarray) -> tuple[float, float]:
    """(same, different): mean distance between the two modalities' encodings of the same state,
    and between encodings of different states (one from each modality, all i != j).

    z_a, z_b: [P, L], row i of both encodes state i (P >= 2).
    """
    z_a, z_b = np.asarray(z_a), np.asarray(z_b)
    if z_a.shape != z_b.shape or z_a.ndim != 2:
        raise ValueError(f"z_a and z_b must both be [P, L], got {z_a.shape} and {z_b.shape}")
    p = z_a.shape[0]
    if p < 2:
        raise ValueError("the blending ratio needs at least 2 states")
    d = pairwise_distances(z_a, z_b)
    same = float(np.mean(np.linalg.norm(np.asarray(z_a, np.float64) - z_b, axis=1)))
    different = float((d.sum() - np.trace(d)) / (p * (p - 1)))
    return same, different


def blending_ratio(
    z_a: np.ndarray, z_b: np.ndarray, max_states: int = 4000, seed: int = 0
) -> float:
    """Mean same-state distance / mean different-state distance (see ``blending_distances``).

    0 when both modalities encode every state identically; about 1 when an encoding says no more
    about which state it came from than a random other state's does (e.g. the two modalities in
    separate clusters). More than max_states states are subsampled (fixed seed) to bound the
    P x P distance matrix.
    """
    z_a, z_b = np.asarray(z_a), np.asarray(z_b)
    if z_a.ndim == 2 and z_a.shape == z_b.shape and z_a.shape[0] > max_states:
        keep = np.random.default_rng(seed).choice(z_a.shape[0], max_states, replace=False)
        z_a, z_b = z_a[keep], z_b[keep]
    same, different = blending_distances(z_a, z_b)
    if different == 0.0:
        raise ValueError("all encodings are identical; the blending ratio is undefined")
    return same / different


def knn_label_agreement(
    z: np.ndarray, labels, k: int = 1, groups: np.ndarray | None = None
) -> float:
    """Fraction of the k nearest neighbours (Euclidean, in z) that share each point's label.

    z: [P, L]; labels: [P]; groups: optional [P] ids (e.g. the trajectory of each state):
    neighbours from the point's own group are skipped, so consecutive states of one trajectory
    do not count as agreement.
    """
    z = np.asarray(z)
    labels = np.asarray(labels)
    if z.ndim != 2 or labels.shape != (z.shape[0],):
        raise ValueError(f"z [P, L] and labels [P] expected, got {z.shape} and {labels.shape}")
    d = pairwise_distances(z, z)
    np.fill_diagonal(d, np.inf)
    if groups is not None:
        groups = np.asarray(groups)
        if groups.shape != labels.shape:
            raise ValueError(f"groups must be [{labels.shape[0]}], got {groups.shape}")
        d[groups[:, None] == groups[None, :]] = np.inf
    candidates = int(np.min(np.sum(np.isfinite(d), axis=1)))
    if not 1 <= k <= candidates:
        raise ValueError(f"k must be in [1, {candidates}] (neighbours available), got {k}")
    nearest = np.argpartition(d, k - 1, axis=1)[:, :k]
    return float(np.mean(labels[nearest] == labels[:, None]))
