"""Kinematic replay of the published episodes in our scene, and how alike the frames are.

The published joint rows (data2020, CoppeliaSim UR5; our joint convention is theirs, see
envs/robot.py) drive our arm with physics off; the object is put where ``object_<demo>.txt``
says (mapped into our world through the calibrated base pose, raised by the calibrated lift to
its centre). Each state is rendered from the calibrated camera and compared with the published
frame taken at the same row:

- robot-silhouette IoU: robot pixels segmented by colour in both (`robot_mask`: grey, white or
  light blue; not the dark table, the black background or the yellow object);
- object centroid error (pixels) and object pixel area (`calibration.yellow_mask`), over the
  frames where the object is visible in both;
- image MSE: the mean squared difference of the two frames (RGB in [0, 1]);
- hand-region IoU: the robot IoU inside the box around the projected hand (`hand_boxes`: the
  flange and the TCP, each padded by HAND_REGION_RADIUS; set by the joints alone, so the box is
  the same in both frames and does not depend on our hand's shape).

`pixel_summary` / `format_pixel_table` set these against the twin's targets (REPLAY_TARGETS).
"""

from __future__ import annotations

import dataclasses

# isort: off
from envs.render import (  # first: picks the GL backend
    RenderSettings,
    StateRenderer,
    camera_matrices,
    project_points,
    set_state,
)

# isort: on
import mujoco
import numpy as np

from envs import calibration, robot
from envs.calibration import BasePose, Folder
from envs.scene import SceneInfo

ROBOT_MIN_GREY = 85  # robot pixels are brighter than the table (about 45)
BLUE_MARGIN = 25  # light-blue caps: blue this much above red
PUBLISHED_HAND_CLOSED = -0.11  # the published hand opening when closed (joint column 7)
MIN_VISIBLE = 5  # object pixels for "visible" at 128 x 128
HAND_REGION_RADIUS = 0.12  # m around the flange and the TCP (the published open hand: ~0.35 m wide)
# Targets of a replay that a published-trained model should accept: (metric, bound, kind).
REPLAY_TARGETS = (
    ("iou_median", 0.90, ">="),
    ("iou_p10", 0.80, ">="),
    ("hand_iou_median", 0.80, ">="),
    ("image_mse_median", 0.002, "<="),
)


def robot_mask(images: np.ndarray) -> np.ndarray:
    """uint8 [..., H, W, 3] -> bool [..., H, W]: the robot's pixels (grey, white, light blue)."""
    x = images.astype(np.int16)
    r, g, b = x[..., 0], x[..., 1], x[..., 2]
    yellowish = np.minimum(r, g) - b > 35
    bright = x.mean(-1) > ROBOT_MIN_GREY
    blue = (b - r > BLUE_MARGIN) & (b > 120)
    return (bright & ~yellowish) | blue


def iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-image IoU [...] of bool masks [..., H, W] (1 where both are empty)."""
    inter = (a & b).sum(axis=(-2, -1))
    union = (a | b).sum(axis=(-2, -1))
    return np.where(union > 0, inter / np.maximum(union, 1), 1.0)


def hand_opening(published: np.ndarray) -> np.ndarray:
    """Our hand opening for the published one (both 0 open; closed -0.11 -> HAND_CLOSED)."""
    return np.clip(
        np.asarray(published) * robot.HAND_CLOSED / PUBLISHED_HAND_CLOSED, robot.HAND_CLOSED, 0
    )


def replay_states(
    info: SceneInfo, base: BasePose, lift: float, folder: Folder, rows: np.ndarray | None = None
) -> np.ndarray:
    """qpos [T, nq] of our scene replaying `folder`'s rows (all by default)."""
    rows = np.arange(len(folder.joint)) if rows is None else np.asarray(rows)
    me = info.agents["self"]
    qpos = np.tile(info.qpos0, (len(rows), 1))
    qpos[:, me.joint_qpos_adr[:6]] = folder.joint[rows, :6]
    opening = hand_opening(folder.joint[rows, 6])
    qpos[:, me.joint_qpos_adr[6]] = opening
    qpos[:, me.finger_qpos_adr] = robot.FINGER_GAIN * opening[:, None]
    obj = base.to_base(folder.object_pos[rows]) + [0.0, 0.0, lift]
    c, s = np.cos(me.base_yaw), np.sin(me.base_yaw)
    world = obj @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]]) + me.base_pos
    adr = info.object_qpos_adr
    qpos[:, adr : adr + 3] = world
    qpos[:, adr + 3 : adr + 7] = [1.0, 0.0, 0.0, 0.0]
    return qpos


def hand_boxes(model: mujoco.MjModel, info: SceneInfo, qpos: np.ndarray, size: int) -> np.ndarray:
    """int [T, 4] (row0, row1, col0, col1), clipped to the image: the box around our hand's
    flange and TCP, each padded by HAND_REGION_RADIUS at its depth, for states qpos [T, nq]."""
    data = mujoco.MjData(model)
    me = info.agents["self"]
    boxes = np.zeros((len(qpos), 4), np.int64)
    for t, q in enumerate(np.asarray(qpos)):
        set_state(model, data, q)
        points = np.stack(
            [data.xpos[model.site_bodyid[me.tcp_site_id]], data.site_xpos[me.tcp_site_id]]
        )
        pix, depth = project_points(model, data, info.camera, points, size, size)
        K = camera_matrices(model, data, info.camera, size, size)[0]
        pad = K[0, 0] * HAND_REGION_RADIUS / np.maximum(depth, 1e-3)
        lo, hi = (pix - pad[:, None]).min(0), (pix + pad[:, None]).max(0)
        boxes[t] = [lo[1], hi[1], lo[0], hi[0]]
    return np.clip(np.round(boxes), 0, size).astype(np.int64)


def box_iou(a: np.ndarray, b: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """IoU [N] of bool masks [N, H, W] inside boxes [N, 4] (row0, row1, col0, col1)."""
    rows, cols = np.arange(a.shape[1]), np.arange(a.shape[2])
    r0, r1, c0, c1 = (boxes[:, k, None] for k in range(4))
    inside = ((rows >= r0) & (rows < r1))[:, :, None] & ((cols >= c0) & (cols < c1))[:, None, :]
    return iou(a & inside, b & inside)


def image_mse(published: np.ndarray, ours: np.ndarray) -> np.ndarray:
    """Per-frame mean squared difference [N] of uint8 frames [N, H, W, 3], in [0, 1] units."""
    diff = (published.astype(np.float32) - ours.astype(np.float32)) / 255.0
    return np.mean(diff**2, axis=(1, 2, 3))


@dataclasses.dataclass(frozen=True)
class FrameComparison:
    """Per compared frame [N]: robot IoU, object centroid error (px, NaN unless visible in
    both), published and our object areas (px), image MSE, hand-region IoU (NaN without
    boxes)."""

    iou: np.ndarray
    centroid_error: np.ndarray
    area_published: np.ndarray
    area_ours: np.ndarray
    image_mse: np.ndarray
    hand_iou: np.ndarray


def compare_frames(
    published: np.ndarray, ours: np.ndarray, rgba=(1, 1, 0, 1), boxes: np.ndarray | None = None
) -> FrameComparison:
    """Metrics of our frames against the published ones (uint8 [N, H, W, 3] each); boxes
    [N, 4]: hand regions (`hand_boxes`)."""
    scale = published.shape[1] * published.shape[2] / 128**2
    m_pub = calibration.object_mask(published, (0.95, 0.92, 0.08, 1))
    m_our = calibration.object_mask(ours, rgba)
    c_pub, n_pub = calibration.mask_centroids(m_pub)
    c_our, n_our = calibration.mask_centroids(m_our)
    both = (n_pub >= MIN_VISIBLE * scale) & (n_our >= MIN_VISIBLE * scale)
    err = np.where(both, np.linalg.norm(c_pub - c_our, axis=1), np.nan)
    r_pub, r_our = robot_mask(published), robot_mask(ours)
    hand = np.full(len(published), np.nan) if boxes is None else box_iou(r_pub, r_our, boxes)
    return FrameComparison(
        iou(r_pub, r_our), err, n_pub / scale, n_our / scale, image_mse(published, ours), hand
    )


def pixel_summary(comparisons: list[FrameComparison]) -> dict[str, float]:
    """Medians / p10 over all frames of `comparisons`: the REPLAY_TARGETS metrics."""
    cat = lambda name: np.concatenate([getattr(c, name) for c in comparisons])  # noqa: E731
    ious, hand, mse = cat("iou"), cat("hand_iou"), cat("image_mse")
    return {
        "frames": int(ious.size),
        "iou_median": float(np.median(ious)),
        "iou_p10": float(np.percentile(ious, 10)),
        "hand_iou_median": float(np.nanmedian(hand)) if np.isfinite(hand).any() else float("nan"),
        "hand_iou_p10": float(np.nanpercentile(hand, 10)) if np.isfinite(hand).any() else np.nan,
        "image_mse_median": float(np.median(mse)),
        "image_mse_p90": float(np.percentile(mse, 90)),
    }


def format_pixel_table(table: dict[str, dict[str, float]]) -> str:
    """Rows per split (pixel_summary's), then each REPLAY_TARGETS line on the last split."""
    head = (
        f"{'demos':<14}{'frames':>8}{'IoU med':>9}{'IoU p10':>9}{'hand IoU med':>14}"
        f"{'hand p10':>10}{'img MSE med':>13}{'img MSE p90':>13}"
    )
    lines = [head]
    for name, s in table.items():
        lines.append(
            f"{name:<14}{s['frames']:>8}{s['iou_median']:>9.3f}{s['iou_p10']:>9.3f}"
            f"{s['hand_iou_median']:>14.3f}{s['hand_iou_p10']:>10.3f}"
            f"{s['image_mse_median']:>13.5f}{s['image_mse_p90']:>13.5f}"
        )
    last = table[list(table)[-1]]
    for metric, bound, kind in REPLAY_TARGETS:
        value = last[metric]
        ok = value >= bound if kind == ">=" else value <= bound
        lines.append(
            f"target {metric} {kind} {bound:g}: {value:.4g} ({'met' if ok else 'NOT met'})"
        )
    return "\n".join(lines)


def render_replay(
    model: mujoco.MjModel,
    info: SceneInfo,
    base: BasePose,
    lift: float,
    folders: list[Folder],
    every: int = 1,
    renderer: StateRenderer | None = None,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """(published frames, our frames) [T_i, H, W, 3] of every `every`-th row of each folder."""
    own = renderer is None
    size = folders[0].images.shape[1] if folders else 128
    renderer = renderer or StateRenderer(model, info.camera, RenderSettings(size, size))
    try:
        out = []
        for f in folders:
            rows = np.arange(0, len(f.joint), every)
            out.append((f.images[rows], renderer.render(replay_states(info, base, lift, f, rows))))
        return out
    finally:
        if own:
            renderer.close()


def compare_folder(
    model: mujoco.MjModel,
    info: SceneInfo,
    base: BasePose,
    lift: float,
    folder: Folder,
    every: int,
    renderer: StateRenderer,
) -> tuple[np.ndarray, np.ndarray, FrameComparison]:
    """(published frames, our replay's frames, their comparison with hand regions) of every
    `every`-th row of `folder`."""
    rows = np.arange(0, len(folder.joint), every)
    qpos = replay_states(info, base, lift, folder, rows)
    ours = renderer.render(qpos)
    pub = folder.images[rows]
    boxes = hand_boxes(model, info, qpos, pub.shape[1])
    return pub, ours, compare_frames(pub, ours, info.config.object_rgba, boxes)
