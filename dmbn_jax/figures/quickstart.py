"""Quickstart figure: a held-out episode, conditioned on ONE image just before contact
(availability image only), the predicted images beside the true ones and the predicted joint
curves (mean and its +-1 std band) beside the true ones.

Written by the training command after a quickstart run (experiments/trainers.py), drawn into
TensorBoard at each evaluation with the predicted-vs-true frame strip (`quickstart_images`,
given to the trainer as an evaluation hook), or for any DMBN workdir by
``python -m experiments.quickstart_figure --workdir=runs/quickstart``.
"""

from __future__ import annotations

import io
import os
import pathlib

import ml_collections
import numpy as np
from matplotlib.figure import Figure
from PIL import Image

from dmbn_jax.data import Dataset
from dmbn_jax.figures.plots import (
    BAND_LABEL,
    OBSERVED_COLOR,
    PRED_COLOR,
    TRUE_COLOR,
    frame_steps,
    style,
    vector_labels,
)
from dmbn_jax.inference import model_config_of, predict
from dmbn_jax.training.evaluate import eval_conditioning_steps
from dmbn_jax.training.input_pipeline import load_trajectories
from dmbn_jax.training.types import TrajectoryData

FIGURE_NAME = "quickstart.png"
STRIP_GAP = 2  # white pixels between the strip's frames and rows
STRIP_HEIGHT = 128  # smaller frames are enlarged (nearest) to about this height in the strip


def _episode_prediction(params, config, data: TrajectoryData, episode: int, cond: int):
    """(image modality name, vector names, t [T], true name -> [T, ...], prediction) for one
    episode conditioned on its image at step ``cond``."""
    specs = model_config_of(config).specs
    images = [n for n, s in specs.items() if s.kind == "image"]
    vectors = [n for n, s in specs.items() if s.kind == "vector"]
    if len(images) != 1:
        raise ValueError(f"the quickstart figure needs exactly one image modality, got {images}")
    img = images[0]
    length = int(np.asarray(data.lengths)[episode])
    if not 0 <= cond < length:
        raise ValueError(f"conditioning step {cond} outside episode of length {length}")
    t = np.asarray(data.t)[episode, :length]
    true = {n: np.asarray(data.arrays[n])[episode, :length] for n in specs}
    w = {n: float(n == img) for n in specs}
    obs = {img: (t[cond : cond + 1], true[img][cond : cond + 1])}
    return img, vectors, t, true, predict(params, config, obs, w, t)


def frame_strip(true: np.ndarray, pred: np.ndarray, steps, scale: int = 1) -> np.ndarray:
    """uint8 [2 h + gap, K (w + gap) - gap, 3] (h, w = scale H, scale W): predicted frames at
    ``steps`` above the true ones, each pixel repeated ``scale`` times.

    true: uint8 [T, H, W, 3]; pred: float [T, H, W, 3] in [0, 1]."""
    pred_u8 = np.round(np.clip(np.asarray(pred, np.float32), 0.0, 1.0) * 255).astype(np.uint8)
    up = lambda x: x.repeat(scale, axis=1).repeat(scale, axis=2)  # noqa: E731
    pred_u8, true = up(pred_u8), up(np.asarray(true))
    h, w = true.shape[1:3]
    out = np.full((2 * h + STRIP_GAP, len(steps) * (w + STRIP_GAP) - STRIP_GAP, 3), 255, np.uint8)
    for j, s in enumerate(steps):
        x = j * (w + STRIP_GAP)
        out[:h, x : x + w] = pred_u8[s]
        out[h + STRIP_GAP :, x : x + w] = true[s]
    return out


def quickstart_figure(
    params,
    config: ml_collections.ConfigDict,
    data: TrajectoryData,
    episode: int,
    cond: int,
    *,
    num_frames: int = 8,
    title: str = "",
) -> tuple[Figure, np.ndarray]:
    """The figure for ``data`` episode ``episode`` conditioned on its step ``cond``, and the
    frame strip of the same prediction (`frame_strip`: predicted row above the true one).

    data: numpy TrajectoryData (stored units, images at the model's size) with an 'image'
    and a vector modality (the joints; every vector modality gets curves).
    """
    img, vectors, t, true, pred = _episode_prediction(params, config, data, episode, cond)
    specs = model_config_of(config).specs
    length = t.shape[0]
    steps = frame_steps(length, num_frames - 1, always=(cond,))
    curves = [(n, k, label) for n in vectors for k, label in enumerate(_labels(n, specs[n]))]
    curve_rows = max(int(np.ceil(len(curves) / 4)), 1)
    ncols = max(len(steps), 1)
    with style():
        fig = Figure(figsize=(1.6 * ncols, 3.4 + 2.2 * curve_rows))
        grid = fig.add_gridspec(3, 1, height_ratios=[1, 1, 1.25 * curve_rows], hspace=0.2)
        rows = (("true", true[img]), ("predicted", np.clip(pred[img][0], 0.0, 1.0)))
        for row, (label, frames) in enumerate(rows):
            sub = grid[row].subgridspec(1, ncols, wspace=0.05)
            for j, s in enumerate(steps):
                ax = fig.add_subplot(sub[j])
                ax.imshow(frames[s])
                ax.set_xticks([])
                ax.set_yticks([])
                ax.grid(False)
                if s == cond:
                    for spine in ax.spines.values():
                        spine.set_visible(True)
                        spine.set_edgecolor(OBSERVED_COLOR)
                        spine.set_linewidth(2.5)
                if row == 0:
                    ax.set_title(f"t={s}" + (" (observed)" if s == cond else ""), fontsize=8)
                if j == 0:
                    ax.set_ylabel(label, fontsize=9)
        sub = grid[2].subgridspec(curve_rows, 4, hspace=0.7, wspace=0.35)
        for i, (n, k, label) in enumerate(curves):
            ax = fig.add_subplot(sub[i // 4, i % 4])
            mean = pred[n][0].reshape(length, -1)[:, k]
            std = pred[n][1].reshape(length, -1)[:, k]
            ax.plot(t, true[n].reshape(length, -1)[:, k], color=TRUE_COLOR, lw=1.2, label="true")
            ax.plot(t, mean, color=PRED_COLOR, lw=1.2, ls="--", label="predicted mean")
            ax.fill_between(
                t, mean - std, mean + std, color=PRED_COLOR, alpha=0.2, label=BAND_LABEL
            )
            ax.axvline(t[cond], color=OBSERVED_COLOR, lw=0.8, ls=":", label="observed image")
            ax.set_title(label, fontsize=8)
            ax.tick_params(labelsize=6)
            if i // 4 == curve_rows - 1 or i + 4 >= len(curves):
                ax.set_xlabel("time (0 = start, 1 = end)", fontsize=7)
            if i == 0:
                fig.legend(
                    *ax.get_legend_handles_labels(), loc="lower right", fontsize=7, frameon=False
                )
        fig.suptitle(title or "DMBN: conditioned on one image before contact", fontsize=10)
    scale = max(1, STRIP_HEIGHT // true[img].shape[1])
    return fig, frame_strip(true[img], pred[img][0], steps, scale)


def _labels(name: str, spec) -> list[str]:
    return vector_labels(name, int(np.prod(spec.shape)))


def figure_png(fig: Figure, dpi: int = 110) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    return buf.getvalue()


def figure_array(fig: Figure, dpi: int = 110) -> np.ndarray:
    """uint8 [H, W, 3]: the figure as it is saved (for TensorBoard)."""
    with Image.open(io.BytesIO(figure_png(fig, dpi))) as image:
        return np.asarray(image.convert("RGB"))


def save_png(png: bytes, out_path: str | os.PathLike, overwrite: bool = False) -> pathlib.Path:
    """Write PNG bytes atomically (FileExistsError unless ``overwrite``)."""
    out_path = pathlib.Path(out_path)
    if out_path.exists() and not overwrite:
        raise FileExistsError(f"{out_path} exists; pass overwrite=True to replace it")
    out_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_path.with_name(f".{out_path.stem}.tmp.png")
    tmp.write_bytes(png)
    os.replace(tmp, out_path)
    return out_path


def _figure_episode(config, dataset: Dataset, split: str | None, episode: int | None):
    """(data, episode, cond, split) of the figure: config.figure's split and episode unless
    given, the episode's conditioning step by config.eval's rule."""
    fig_cfg = config.get("figure", ml_collections.ConfigDict())
    split = split or fig_cfg.get("split", config.data.eval_split)
    episode = int(fig_cfg.get("episode", 0) if episode is None else episode)
    specs = model_config_of(config).specs
    data, extras = load_trajectories(
        dataset, split, specs, extras=("object_pos",), max_episodes=episode + 1
    )
    if episode >= int(np.asarray(data.lengths).shape[0]):
        raise ValueError(f"split {split!r} has no episode {episode}")
    cond = int(eval_conditioning_steps(config.eval, data, extras)[episode])
    return data, episode, cond, split


def _title(split: str, episode: int, cond: int, step: int | None = None) -> str:
    at = "" if step is None else f"training step {step}: "
    return f"{at}{split} episode {episode}, conditioned on one image at step {cond}"


def quickstart_images(
    params, config: ml_collections.ConfigDict, dataset: Dataset, step: int | None = None
) -> dict[str, np.ndarray]:
    """{'quickstart': the figure, 'frames': predicted-vs-true frame strip} as uint8 [H, W, 3]
    arrays (TensorBoard images at an evaluation step)."""
    data, episode, cond, split = _figure_episode(config, dataset, None, None)
    num_frames = int(config.get("figure", {}).get("num_frames", 8))
    fig, strip = quickstart_figure(
        params, config, data, episode, cond, num_frames=num_frames,
        title=_title(split, episode, cond, step),
    )  # fmt: skip
    return {"quickstart": figure_array(fig), "frames": strip}


def write_quickstart_figure(
    workdir: str | os.PathLike,
    dataset: Dataset,
    out_path: str | os.PathLike | None = None,
    *,
    params,
    config: ml_collections.ConfigDict,
    split: str | None = None,
    episode: int | None = None,
    overwrite: bool = False,
) -> pathlib.Path:
    """The figure of a DMBN run (``config``, ``params``) on ``dataset`` (the run's data), as
    ``<workdir>/quickstart.png`` unless ``out_path``; split and episode default to
    config.figure's."""
    out_path = pathlib.Path(out_path or pathlib.Path(workdir) / FIGURE_NAME)
    if out_path.exists() and not overwrite:
        raise FileExistsError(f"{out_path} exists; pass overwrite=True to replace it")
    data, episode, cond, split = _figure_episode(config, dataset, split, episode)
    num_frames = int(config.get("figure", {}).get("num_frames", 8))
    fig, _ = quickstart_figure(
        params, config, data, episode, cond, num_frames=num_frames,
        title=_title(split, episode, cond),
    )  # fmt: skip
    return save_png(figure_png(fig), out_path, overwrite=overwrite)
