"""Kinematic replay of the published episodes in our scene, and how alike the frames are.

The published joint rows (data2020, CoppeliaSim UR5; our joint convention is theirs, see
envs/robot.py) drive our arm with physics off; the object is put where ``object_<demo>.txt``
says (mapped into our world through the calibrated base pose, raised by the calibrated lift to
its centre). Each state is rendered from the calibrated camera and compared with the published
frame taken at the same row:

- robot-silhouette IoU: robot pixels segmented by colour in both (`robot_mask`: grey, white or
  light blue; not the dark table, the black background or the yellow object);
- object centroid error (pixels) and object pixel area (`calibration.yellow_mask`), over the
  frames where the object is visible in both.
"""

from __future__ import annotations

import dataclasses

# isort: off
from envs.render import RenderSettings, StateRenderer  # first: picks the GL backend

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
    qpos[:, me.finger_qpos_adr] = hand_opening(folder.joint[rows, 6])[:, None]
    obj = base.to_base(folder.object_pos[rows]) + [0.0, 0.0, lift]
    c, s = np.cos(me.base_yaw), np.sin(me.base_yaw)
    world = obj @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]]) + me.base_pos
    adr = info.object_qpos_adr
    qpos[:, adr : adr + 3] = world
    qpos[:, adr + 3 : adr + 7] = [1.0, 0.0, 0.0, 0.0]
    return qpos


@dataclasses.dataclass(frozen=True)
class FrameComparison:
    """Per compared frame [N]: robot IoU, object centroid error (px, NaN unless visible in
    both), published and our object areas (px)."""

    iou: np.ndarray
    centroid_error: np.ndarray
    area_published: np.ndarray
    area_ours: np.ndarray


def compare_frames(published: np.ndarray, ours: np.ndarray, rgba=(1, 1, 0, 1)) -> FrameComparison:
    """Metrics of our frames against the published ones (uint8 [N, H, W, 3] each)."""
    scale = published.shape[1] * published.shape[2] / 128**2
    m_pub = calibration.object_mask(published, (0.95, 0.92, 0.08, 1))
    m_our = calibration.object_mask(ours, rgba)
    c_pub, n_pub = calibration.mask_centroids(m_pub)
    c_our, n_our = calibration.mask_centroids(m_our)
    both = (n_pub >= MIN_VISIBLE * scale) & (n_our >= MIN_VISIBLE * scale)
    err = np.where(both, np.linalg.norm(c_pub - c_our, axis=1), np.nan)
    return FrameComparison(
        iou(robot_mask(published), robot_mask(ours)), err, n_pub / scale, n_our / scale
    )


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
