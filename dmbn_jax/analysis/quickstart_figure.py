"""Quickstart figure: a held-out episode, conditioned on ONE image just before contact
(availability image only), the predicted images beside the true ones and the predicted joint
curves (mean +- 2 std) beside the true ones.

Written by the training command after a quickstart run (experiments/trainers.py), or for any
DMBN workdir by ``python -m experiments.quickstart_figure --workdir=runs/quickstart``.
"""

from __future__ import annotations

import os
import pathlib

import ml_collections
import numpy as np
from matplotlib.figure import Figure

from dmbn_jax.analysis.figures import frame_steps
from dmbn_jax.data import Dataset
from dmbn_jax.inference import model_config_of, predict
from dmbn_jax.training.evaluate import eval_conditioning_steps
from dmbn_jax.training.input_pipeline import load_trajectories
from dmbn_jax.training.types import TrajectoryData

FIGURE_NAME = "quickstart.png"


def quickstart_figure(
    params,
    config: ml_collections.ConfigDict,
    data: TrajectoryData,
    episode: int,
    cond: int,
    out_path: str | os.PathLike,
    *,
    num_frames: int = 8,
    title: str = "",
    overwrite: bool = False,
) -> pathlib.Path:
    """Write the figure for ``data`` episode ``episode`` conditioned on its step ``cond``.

    data: numpy TrajectoryData (stored units, images at the model's size) with an 'image'
    and a vector modality (the joints; every vector modality gets curves).
    """
    out_path = pathlib.Path(out_path)
    if out_path.exists() and not overwrite:
        raise FileExistsError(f"{out_path} exists; pass overwrite=True to replace it")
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
    pred = predict(params, config, obs, w, t)

    steps = frame_steps(length, num_frames - 1, always=(cond,))
    dims = sum(int(np.prod(specs[n].shape)) for n in vectors)
    curve_rows = max(int(np.ceil(dims / 4)), 1)
    ncols = max(len(steps), 1)
    fig = Figure(figsize=(1.6 * ncols, 3.4 + 2.0 * curve_rows))
    grid = fig.add_gridspec(3, 1, height_ratios=[1, 1, 1.2 * curve_rows], hspace=0.15)
    for row, (label, frames) in enumerate(
        (("true", true[img]), ("predicted", np.clip(pred[img][0], 0.0, 1.0)))
    ):
        sub = grid[row].subgridspec(1, ncols, wspace=0.05)
        for j, s in enumerate(steps):
            ax = fig.add_subplot(sub[j])
            ax.imshow(frames[s])
            ax.set_xticks([])
            ax.set_yticks([])
            if s == cond:
                for spine in ax.spines.values():
                    spine.set_edgecolor("red")
                    spine.set_linewidth(2.5)
            if row == 0:
                ax.set_title(f"t={s}" + (" (obs)" if s == cond else ""), fontsize=8)
            if j == 0:
                ax.set_ylabel(label, fontsize=9)
    curves = [(n, k) for n in vectors for k in range(int(np.prod(specs[n].shape)))]
    sub = grid[2].subgridspec(curve_rows, 4, hspace=0.5, wspace=0.3)
    for i, (n, k) in enumerate(curves):
        ax = fig.add_subplot(sub[i // 4, i % 4])
        mean = pred[n][0].reshape(length, -1)[:, k]
        std = pred[n][1].reshape(length, -1)[:, k]
        ax.plot(t, true[n].reshape(length, -1)[:, k], color="black", lw=1.2, label="true")
        ax.plot(t, mean, color="tab:blue", lw=1.2, label="predicted")
        ax.fill_between(t, mean - 2 * std, mean + 2 * std, color="tab:blue", alpha=0.2)
        ax.axvline(t[cond], color="red", lw=0.8, ls="--")
        ax.set_title(f"{n}[{k}]", fontsize=8)
        ax.tick_params(labelsize=6)
        if i == 0:
            ax.legend(fontsize=6, loc="best")
    fig.suptitle(title or "DMBN: conditioned on one image (red) before contact", fontsize=10)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_path.with_name(f".{out_path.stem}.tmp.png")
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    os.replace(tmp, out_path)
    return out_path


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
    workdir = pathlib.Path(workdir)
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
    return quickstart_figure(
        params,
        config,
        data,
        episode,
        cond,
        out_path or workdir / FIGURE_NAME,
        num_frames=int(fig_cfg.get("num_frames", 8)),
        title=f"{split} episode {episode}: conditioned on one image at step {cond} (red)",
        overwrite=overwrite,
    )
