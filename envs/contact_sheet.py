"""Contact sheets: grids of rendered frames to eyeball a dataset or the scene variants.

- `episode_sheet`: rows = (episode, view), columns = frames evenly spaced in time. Views are the
  scene's recording camera plus free cameras around the table (front, side, top).
- `variant_sheet`: one push and one grasp of every scene variant (by the other agent where the
  variant has one), from the recording camera; rolled out with C MuJoCo (fast on a CPU).
- `comparison_sheet`: our episodes beside the published episodes of the same action closest in
  direction (data2020), frames evenly spaced over each episode.

Images are uint8 [H, W, 3]; `save_png` writes atomically.
"""

from __future__ import annotations

import os
import pathlib
import uuid
from collections.abc import Sequence

import mujoco  # noqa: I001 (after envs.render, which sets MUJOCO_GL)
import numpy as np
from PIL import Image, ImageDraw

# isort: off
from envs.render import RenderSettings, StateRenderer  # first: picks the GL backend

# isort: on
from envs import calibration
from envs.rollout import plan_episodes, rollout_c
from envs.scene import VARIANTS, build_scene, load_calibration, scene_config

# Free views around the table: (azimuth deg, elevation deg, distance m). Azimuth 0 looks
# along +x (from behind our robot), 180 from across the table, 90 from our robot's right.
FREE_VIEWS: dict[str, tuple[float, float, float]] = {
    "across": (180.0, -30.0, 2.0),
    "right": (90.0, -25.0, 2.0),
    "top": (0.0, -89.0, 2.0),
}
LABEL_WIDTH = 96
HEADER_HEIGHT = 16
BACKGROUND = (255, 255, 255)


def free_camera(
    lookat: Sequence[float], azimuth: float, elevation: float, distance: float
) -> mujoco.MjvCamera:
    """A free MjvCamera orbiting `lookat` [3] (angles in degrees)."""
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = lookat
    cam.azimuth, cam.elevation, cam.distance = azimuth, elevation, distance
    return cam


def scene_views(camera: str, table_z: float) -> dict[str, str | mujoco.MjvCamera]:
    """The recording camera plus `FREE_VIEWS` aimed just above the table centre."""
    lookat = (0.0, 0.0, table_z + 0.1)
    views: dict[str, str | mujoco.MjvCamera] = {camera: camera}
    views.update({name: free_camera(lookat, *v) for name, v in FREE_VIEWS.items()})
    return views


def frame_indices(length: int, n: int) -> np.ndarray:
    """n [n] frame indices evenly spaced over 0..length-1, first and last included."""
    if length <= 0 or n <= 0:
        raise ValueError(f"need length > 0 and n > 0, got {length}, {n}")
    return np.unique(np.round(np.linspace(0, length - 1, n)).astype(int))


def grid(
    cells: Sequence[Sequence[np.ndarray]],
    row_labels: Sequence[str],
    col_labels: Sequence[str] = (),
    title: str = "",
) -> np.ndarray:
    """Tiles cells[r][c] (uint8 [h, w, 3], all the same size) with labels -> uint8 [H, W, 3]."""
    if not cells or not cells[0]:
        raise ValueError("no cells to tile")
    h, w = cells[0][0].shape[:2]
    rows, cols = len(cells), max(len(r) for r in cells)
    top = HEADER_HEIGHT * (bool(title) + bool(col_labels))
    canvas = Image.new("RGB", (LABEL_WIDTH + cols * (w + 2), top + rows * (h + 2)), BACKGROUND)
    draw = ImageDraw.Draw(canvas)
    if title:
        draw.text((4, 2), title, fill=(0, 0, 0))
    for c, label in enumerate(col_labels):
        draw.text((LABEL_WIDTH + c * (w + 2) + 2, top - HEADER_HEIGHT + 2), label, fill=(0, 0, 0))
    for r, row in enumerate(cells):
        y = top + r * (h + 2)
        draw.text((4, y + h // 2 - 6), row_labels[r], fill=(0, 0, 0))
        for c, cell in enumerate(row):
            canvas.paste(
                Image.fromarray(np.asarray(cell, np.uint8)), (LABEL_WIDTH + c * (w + 2), y)
            )
    return np.asarray(canvas)


def episode_sheet(
    model: mujoco.MjModel,
    camera: str,
    table_z: float,
    episodes: Sequence[tuple[str, np.ndarray]],
    n_frames: int = 6,
    cell: int = 128,
    settings: RenderSettings | None = None,
    title: str = "",
) -> np.ndarray:
    """Rows = (episode, view), columns = frames. episodes: (label, qpos [T, nq]) pairs."""
    settings = settings or RenderSettings()
    settings = RenderSettings(cell, cell, settings.shadow_size, settings.multisamples)
    views = scene_views(camera, table_z)
    cells, labels = [], []
    col_labels: list[str] = []
    with StateRenderer(model, camera, settings) as renderer:
        for label, qpos in episodes:
            idx = frame_indices(len(qpos), n_frames)
            col_labels = [f"t={i}" for i in idx]
            for view_name, view in views.items():
                cells.append(list(renderer.render(np.asarray(qpos)[idx], camera=view)))
                labels.append(f"{label}\n{view_name}")
    return grid(cells, labels, col_labels, title)


def variant_sheet(
    variants: Sequence[str] | None = None,
    actions: Sequence[str] = ("push", "grasp"),
    theta: float = 0.6,
    n_frames: int = 6,
    cell: int = 128,
    settings: RenderSettings | None = None,
) -> np.ndarray:
    """One episode per (variant, action) from each variant's recording camera; columns are
    evenly spaced fractions of each episode.

    The other agent acts in variants that have one (that is what they are for), else our robot.
    """
    variants = tuple(VARIANTS if variants is None else variants)
    unknown = sorted(set(variants) - set(VARIANTS))
    if unknown:
        raise ValueError(f"unknown variants {unknown}; expected some of {VARIANTS}")
    settings = settings or RenderSettings()
    settings = RenderSettings(cell, cell, settings.shadow_size, settings.multisamples)
    cells, labels = [], []
    for variant in variants:
        model, info = build_scene(scene_config(variant, image_size=cell))
        agent = "other" if info.has_other else "self"
        specs = plan_episodes(model, info, list(actions), np.full(len(actions), theta), agent)
        traj = rollout_c(model, info, specs)
        with StateRenderer(model, info.camera, settings) as renderer:
            for action, q, t in zip(actions, traj["qpos"], traj["length"], strict=True):
                cells.append(list(renderer.render(q[frame_indices(int(t), n_frames)])))
                labels.append(f"{variant}\n{agent} {action}")
    cols = [f"{100 * k / max(n_frames - 1, 1):.0f}%" for k in range(n_frames)]
    return grid(cells, labels, cols, f"variants, theta={theta:.2f}")


PUBLISHED_ACTIONS = {"push": "move", "grasp": "grasp"}


def published_thetas(src) -> list[tuple[int, str, float]]:
    """(demo, folder action, theta) of every published episode: theta = the direction of the
    object's travel in the published robot's base frame."""
    base_yaw = float(load_calibration()["published"]["base_yaw"])
    out = []
    for f in calibration.read_folders(src, with_images=False):
        d = f.object_pos[-1, :2] - f.object_pos[0, :2]
        theta = (np.arctan2(d[1], d[0]) - base_yaw) % (2 * np.pi)
        out.append((f.demo, f.action, float(theta)))
    return out


def comparison_sheet(
    src,
    ours: Sequence[tuple[str, np.ndarray, float]],
    n_frames: int = 6,
    cell: int = 128,
) -> np.ndarray:
    """Rows: for each (label, frames [T, H, W, 3], theta, action in the label) of ours, the
    published episode of the same action nearest in theta, then ours."""
    from dmbn_jax.data.reference_import import decode_frame  # noqa: PLC0415

    pub = published_thetas(src)
    cells, labels = [], []
    for label, frames, theta in ours:
        action = next((a for a in PUBLISHED_ACTIONS if a in label), "push")
        cands = [p for p in pub if p[1] == PUBLISHED_ACTIONS[action]]
        gap = lambda p: abs((p[2] - theta + np.pi) % (2 * np.pi) - np.pi)  # noqa: B023
        demo, folder, th = min(cands, key=gap)
        path = pathlib.Path(src) / str(demo) / folder
        count = len(list(path.glob("*.jpeg")))
        pics = [decode_frame(path / f"{k}.jpeg") for k in frame_indices(count, n_frames)]
        ours_pics = list(np.asarray(frames)[frame_indices(len(frames), n_frames)])
        for row, text in ((pics, f"published\n{demo}/{folder}"), (ours_pics, f"ours\n{label}")):
            cells.append([_resize(p, cell) for p in row])
            labels.append(f"{text}\ntheta={np.degrees(th if row is pics else theta):.0f}")
    cols = [f"{100 * k / max(n_frames - 1, 1):.0f}%" for k in range(n_frames)]
    return grid(cells, labels, cols, "published (data2020) vs ours, default scene")


def _resize(image: np.ndarray, size: int) -> np.ndarray:
    if image.shape[0] == size:
        return np.asarray(image)
    return np.asarray(Image.fromarray(np.asarray(image)).resize((size, size), Image.BILINEAR))


def save_png(image: np.ndarray, path: str | os.PathLike) -> pathlib.Path:
    """Writes uint8 [H, W, 3] to `path` atomically (temp file + os.replace)."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{uuid.uuid4().hex[:8]}")
    try:
        Image.fromarray(np.asarray(image, np.uint8)).save(tmp, format="PNG")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path
