"""Which frame of a published folder goes with joint row 0? Two measurements per offset.

For a candidate offset o (frame k = row r + o):
- motion: correlation between frame-to-frame image change |I[r+o+1] - I[r+o]| and joint speed
  |q[r+1] - q[r]| (6 arm angles);
- object: RMS residual (pixels) of a least-squares linear map from the object position
  (object_<demo>.txt row r) to the yellow object's pixel centroid in frame r + o, over frames where
  the object is fully visible.
The right offset maximises the first and minimises the second. Rows are restricted to those valid
for every candidate offset, so the offsets are compared on the same rows.
"""

from __future__ import annotations

import concurrent.futures
import os
import pathlib
from collections.abc import Sequence

import numpy as np

from dmbn_jax.data.reference_import import decode_frame, discover, plan_folder

OFFSETS = (-1, 0, 1, 2)


def frame_motion(images: np.ndarray) -> np.ndarray:
    """uint8 [N, H, W, 3] -> float32 [N-1]: mean absolute change between consecutive frames."""
    x = images.astype(np.float32)
    return np.abs(np.diff(x, axis=0)).mean(axis=(1, 2, 3))


def common_rows(num_rows: int, num_frames: int, offsets: Sequence[int], margin: int) -> np.ndarray:
    """Rows r with 0 <= r + o and r + o + margin < num_frames for every o, r + margin < num_rows."""
    lo = max(0, -min(offsets))
    hi = min(num_rows - margin, num_frames - margin - max(offsets))
    return np.arange(lo, max(lo, hi))


def motion_correlations(
    images: np.ndarray, joint: np.ndarray, offsets: Sequence[int] = OFFSETS
) -> np.ndarray:
    """float [len(offsets)]: corr(image change at frame r + o, joint speed at row r)."""
    di = frame_motion(images)
    dq = np.linalg.norm(np.diff(joint[:, :6], axis=0), axis=1)
    rows = common_rows(joint.shape[0], images.shape[0], offsets, margin=1)
    if rows.size < 3:
        return np.full(len(offsets), np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):  # constant signal -> NaN
        return np.array([np.corrcoef(di[rows + o], dq[rows])[0, 1] for o in offsets])


def yellow_centroids(images: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel centroid [N, 2] (row, col) and pixel count [N] of the yellow object per frame."""
    x = images.astype(np.int16)
    mask = (x[..., 0] > 180) & (x[..., 1] > 180) & (x[..., 2] < 90)
    counts = mask.sum(axis=(1, 2))
    rr, cc = np.mgrid[: images.shape[1], : images.shape[2]]
    sums = np.stack([(mask * rr).sum(axis=(1, 2)), (mask * cc).sum(axis=(1, 2))], axis=1)
    return sums / np.maximum(counts, 1)[:, None], counts


def object_fit_residuals(
    images: np.ndarray,
    object_pos: np.ndarray,
    offsets: Sequence[int] = OFFSETS,
    min_frames: int = 8,
) -> np.ndarray:
    """float [len(offsets)]: RMS pixel residual of centroid ~ linear(object position); NaN if the
    object is fully visible in fewer than min_frames of the common rows."""
    centroids, counts = yellow_centroids(images)
    min_pixels = 30 * images.shape[1] * images.shape[2] / 128**2
    visible = (counts >= 0.85 * np.percentile(counts, 95)) & (counts > min_pixels)
    rows = common_rows(object_pos.shape[0], images.shape[0], offsets, margin=0)
    out = []
    for o in offsets:
        good = rows[visible[rows + o]]
        if good.size < min_frames:
            out.append(np.nan)
            continue
        x = np.c_[object_pos[good], np.ones(good.size)]
        y = centroids[good + o]
        beta, *_ = np.linalg.lstsq(x, y, rcond=None)
        out.append(float(np.sqrt(np.mean((x @ beta - y) ** 2))))
    return np.array(out)


def measure_alignment(
    src: str | os.PathLike, offsets: Sequence[int] = OFFSETS, workers: int = 2
) -> dict[str, np.ndarray]:
    """Per folder F of `src`: 'motion' [F, O] correlations, 'object' [F, O] residuals, 'actions'."""
    motion, objects, actions = [], [], []
    with concurrent.futures.ThreadPoolExecutor(workers) as pool:
        for demo, action, folder in discover(pathlib.Path(src)):
            plan = plan_folder(demo, action, folder, frame_offset=0)
            paths = [folder / f"{k}.jpeg" for k in range(plan.num_frames)]
            images = np.stack(list(pool.map(decode_frame, paths)))
            motion.append(motion_correlations(images, plan.tables["joint"], offsets))
            objects.append(object_fit_residuals(images, plan.tables["object_pos"], offsets))
            actions.append(action)
    return {"motion": np.array(motion), "object": np.array(objects), "actions": np.array(actions)}


def format_alignment(result: dict[str, np.ndarray], offsets: Sequence[int] = OFFSETS) -> str:
    """Table: per offset, mean motion correlation and wins; mean object residual and wins."""
    motion, objects = result["motion"], result["object"]
    m_ok = ~np.isnan(motion).any(axis=1)
    o_ok = ~np.isnan(objects).any(axis=1)
    m_wins = np.bincount(np.argmax(motion[m_ok], axis=1), minlength=len(offsets))
    o_wins = np.bincount(np.argmin(objects[o_ok], axis=1), minlength=len(offsets))
    lines = [
        f"frame k = joint row r + offset; motion over {m_ok.sum()} folders, object over "
        f"{o_ok.sum()} folders",
        f"{'offset':>7}{'motion r':>10}{'best in':>9}{'object px':>11}{'best in':>9}",
    ]
    for j, o in enumerate(offsets):
        m_mean = motion[m_ok, j].mean() if m_ok.any() else np.nan
        o_mean = objects[o_ok, j].mean() if o_ok.any() else np.nan
        lines.append(f"{o:>7}{m_mean:>10.3f}{m_wins[j]:>9}{o_mean:>11.3f}{o_wins[j]:>9}")
    return "\n".join(lines)
