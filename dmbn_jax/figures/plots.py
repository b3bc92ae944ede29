"""Matplotlib figures of the experiments, in a paper's style: labelled axes with units, legends,
(a)-(d) panel titles, a serif font at print size. Every function returns a
``matplotlib.figure.Figure`` made without pyplot (so no backend is chosen or needed, and nothing
is shown on screen or kept alive by pyplot); the caller saves it (``ResultsDir.save_figure``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import matplotlib
import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

STYLE = {
    "font.family": "serif",
    "font.size": 9,
    "axes.titlesize": 9,
    "axes.labelsize": 9,
    "legend.fontsize": 8,
    "xtick.labelsize": 8,
    "ytick.labelsize": 8,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "lines.linewidth": 1.4,
}
# Okabe & Ito's colour-blind-safe palette (any two of these stay apart for the common colour
# vision deficiencies); predicted and true curves also differ in line style.
PALETTE = {
    "black": "#000000",
    "orange": "#E69F00",
    "sky blue": "#56B4E9",
    "green": "#009E73",
    "yellow": "#F0E442",
    "blue": "#0072B2",
    "vermillion": "#D55E00",
    "purple": "#CC79A7",
    "gray": "#999999",
}
TRUE_COLOR = PALETTE["black"]
PRED_COLOR = PALETTE["blue"]
OBSERVED_COLOR = PALETTE["vermillion"]  # the observed step (marker line, frame border)
MODEL_COLORS = {"DMBN": PALETTE["blue"], "MVAE": PALETTE["vermillion"]}
ACTION_COLORS = {"push": PALETTE["green"], "move": PALETTE["green"], "grasp": PALETTE["vermillion"]}
MODALITY_COLORS = {"image": PALETTE["blue"], "joint": PALETTE["vermillion"]}
FALLBACK_COLORS = tuple(PALETTE[c] for c in ("orange", "sky blue", "purple", "yellow", "gray"))
# The joint modality's 7 values: the UR10's 6 joint angles in its joint order, then the hand
# opening (0 = open; negative = closing: about -0.11 closed in the published data, -0.09 m of
# finger travel in our simulator). One naming for every figure and the notebook.
JOINT_LABELS = (
    "shoulder pan (rad)",
    "shoulder lift (rad)",
    "elbow (rad)",
    "wrist 1 (rad)",
    "wrist 2 (rad)",
    "wrist 3 (rad)",
    "hand opening (0 = open)",
)
METRIC_LABELS = {
    "mse": "MSE",
    "mae": "MAE",
    "mae_255": "MAE (0-255 scale)",
}
BAND_LABEL = "predicted \u00b11\u03c3"  # the legend entry of a predicted mean's +-1 std band


def style():
    """Context manager applying the figure style."""
    return matplotlib.rc_context(STYLE)


def action_color(action: str, order: Sequence[str] = ()) -> str:
    if action in ACTION_COLORS:
        return ACTION_COLORS[action]
    others = [a for a in order if a not in ACTION_COLORS] or [action]
    return FALLBACK_COLORS[others.index(action) % len(FALLBACK_COLORS)] if action in others else "k"


def frame_steps(length: int, num_frames: int, always: Sequence[int] = ()) -> list[int]:
    """Steps of the frames a figure shows: ``num_frames`` spread evenly over 0..length-1 (both
    ends included, rounded half to even, no repeats), plus the ``always`` steps, sorted."""
    spread = np.linspace(0, length - 1, max(int(num_frames), 1)).round().astype(int)
    return sorted({int(s) for s in spread} | {int(s) for s in always})


def vector_labels(name: str, dim: int) -> list[str]:
    """Axis labels of a vector modality's values (the joint modality's are named, with units)."""
    if name == "joint" and dim == len(JOINT_LABELS):
        return list(JOINT_LABELS)
    return [f"{name}[{i}]" for i in range(dim)]


def error_label(modality: str, metric: str, kind: str) -> str:
    """y-axis label of an error with its unit (an MSE has the square of the values' unit)."""
    base = METRIC_LABELS.get(metric, metric)
    squared = metric == "mse"
    if kind == "image":
        scale = "0-255" if metric == "mae_255" else "[0, 1]"
        unit = f"per pixel value, {scale} scale" + (", squared" if squared else "")
    elif modality == "joint":
        unit = "per value, rad\u00b2" if squared else "per value, rad"
        unit += "; hand opening included"
    else:
        unit = "per value, raw units" + (" squared" if squared else "")
    return f"{modality} {base}\n({unit})"


def _to_float_image(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x)
    return x.astype(np.float32) / 255.0 if x.dtype == np.uint8 else np.clip(x, 0.0, 1.0)


def _image_axis(ax, image: np.ndarray, title: str | None = None) -> None:
    ax.imshow(_to_float_image(image), interpolation="nearest")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.grid(False)
    for side in ("left", "bottom", "top", "right"):
        ax.spines[side].set_visible(False)
    if title:
        ax.set_title(title, fontsize=8)


def trajectory_figure(
    true_images: np.ndarray,
    pred_images: np.ndarray,
    cond_step: int,
    frame_steps: Sequence[int],
    true_vector: np.ndarray,
    pred_vector: np.ndarray,
    vector_name: str = "joint",
    title: str = "",
    observed: str = "image",
) -> Figure:
    """Paper Fig. 4 for one episode: (I) the observed image, (II) predicted frames, (III) true
    frames at `frame_steps`, (IV) predicted vs true vector modality over the whole episode.

    true_images uint8 [T, H, W, 3]; pred_images float [T, H, W, 3] in [0, 1]; true_vector,
    pred_vector [T, D] in raw units; observed: what the model was given (for the headings).
    """
    k = len(frame_steps)
    d = true_vector.shape[-1]
    vec_cols = min(d, 4)
    vec_rows = int(np.ceil(d / vec_cols))
    width = max(1.05 * (k + 1.3), 2.0 * vec_cols)
    with style():
        fig = Figure(figsize=(width, 2.5 + 1.7 * vec_rows), layout="constrained")
        top, bottom = fig.subfigures(2, 1, height_ratios=[2.3, 1.7 * vec_rows])
        axes = top.subplots(2, k + 2, width_ratios=[1, 0.25] + [1] * k, squeeze=False)
        for ax in (axes[1, 0], axes[0, 1], axes[1, 1]):
            ax.set_visible(False)  # under the observed image; the gap before the strips
        _image_axis(axes[0, 0], true_images[cond_step], f"(I) observed\n{observed}, t={cond_step}")
        for j, s in enumerate(frame_steps):
            _image_axis(axes[0, j + 2], pred_images[s], f"t={s}")
            _image_axis(axes[1, j + 2], true_images[s])
        axes[0, 2].set_ylabel("(II) predicted")
        axes[1, 2].set_ylabel("(III) true")
        if title:
            top.suptitle(title)
        labels = vector_labels(vector_name, d)
        steps = np.arange(true_vector.shape[0])
        vaxes = bottom.subplots(vec_rows, vec_cols, squeeze=False)
        for i, ax in enumerate(vaxes.ravel()):
            if i >= d:
                ax.set_visible(False)
                continue
            ax.plot(steps, true_vector[:, i], color=TRUE_COLOR, label="true")
            ax.plot(steps, pred_vector[:, i], color=PRED_COLOR, linestyle="--", label="predicted")
            ax.axvline(
                cond_step, color=OBSERVED_COLOR, linestyle=":", linewidth=1, label="observed"
            )
            ax.set_title(labels[i])
            if i // vec_cols == vec_rows - 1 or i + vec_cols >= d:
                ax.set_xlabel("time step")
            if i == 0:
                ax.legend(loc="best", frameon=False, fontsize=7)
        bottom.suptitle(f"(IV) {vector_name} predicted from the observed {observed}, whole episode")
    return fig


def _band(ax, x, mean, spread, label: str, color: str, marker: str = "o") -> None:
    x, mean, spread = (np.asarray(v, np.float64) for v in (x, mean, spread))
    ax.plot(x, mean, marker=marker, markersize=3, color=color, label=label)
    ax.fill_between(x, mean - spread, mean + spread, color=color, alpha=0.2, linewidth=0)


def _legend_with_band(ax, band: str) -> None:
    """The axis' legend plus one grey patch entry saying what the shaded bands are."""
    handles, _ = ax.get_legend_handles_labels()
    patch = Patch(facecolor=PALETTE["gray"], alpha=0.4, linewidth=0, label=band)
    ax.legend(handles=[*handles, patch], frameon=False)


def missing_modality_figure(
    panels: Sequence[tuple[str, str, str]],
    curves: Mapping[tuple[str, str], Mapping[str, tuple[np.ndarray, np.ndarray, np.ndarray]]],
    metric: str = "mse",
) -> Figure:
    """Paper Fig. 5: error vs number of training trajectories, one panel per (target, cond).

    panels: (title, target modality, target kind) in order; curves: (title, model label) ->
    {'x', 'mean', 'std'} via a tuple (x [K], mean [K], std [K]) over seeds.
    """
    n = len(panels)
    cols = 2 if n > 1 else 1
    rows = int(np.ceil(n / cols))
    with style():
        fig = Figure(figsize=(3.4 * cols, 2.6 * rows))
        axes = fig.subplots(rows, cols, squeeze=False)
        for ax, (title, target, kind) in zip(axes.ravel(), panels, strict=False):
            for (panel, model), (x, mean, std) in curves.items():
                if panel == title:
                    _band(ax, x, mean, std, model, MODEL_COLORS.get(model, TRUE_COLOR))
            ax.set_xscale("log", base=2)
            xs = sorted({int(v) for (p, _), c in curves.items() if p == title for v in c[0]})
            ax.set_xticks(xs, [str(v) for v in xs])
            ax.minorticks_off()
            ys = [v for (p, _), c in curves.items() if p == title for v in np.ravel(c[1])]
            if ys and min(ys) > 0 and max(ys) / min(ys) > 20:  # log only for a wide range
                ax.set_yscale("log")
            ax.set_title(title)
            ax.set_xlabel("number of training trajectories")
            ax.set_ylabel(error_label(target, metric, kind))
            _legend_with_band(ax, "\u00b11\u03c3 over seeds")
        for ax in axes.ravel()[n:]:
            ax.set_visible(False)
        fig.suptitle("lines: mean over seeds; shaded: \u00b1 1 standard deviation", fontsize=8)
        fig.tight_layout()
    return fig


def horizon_figure(
    curves: Mapping[tuple[str, str], Mapping[str, np.ndarray]],
    modalities: Sequence[tuple[str, str]],
    metric: str = "mse",
) -> Figure:
    """Paper Fig. 6: error vs prediction step (steps away from the conditioning step).

    curves: (modality, model label) -> error_by_offset output ('offset', 'mean', 'sem');
    modalities: (name, kind) per panel. Shaded: +- one standard error over the points.
    """
    with style():
        fig = Figure(figsize=(3.4 * len(modalities), 2.6))
        axes = fig.subplots(1, len(modalities))
        axes = np.atleast_1d(axes)
        for ax, (name, kind) in zip(axes, modalities, strict=True):
            for (modality, model), c in curves.items():
                if modality == name:
                    color = MODEL_COLORS.get(model, TRUE_COLOR)
                    _band(ax, c["offset"], c["mean"], c["sem"], model, color, marker="")
            ax.set_xlabel("prediction step (steps from the observed step)")
            ax.set_ylabel(error_label(name, metric, kind))
            ax.set_title(f"{name} prediction")
            _legend_with_band(ax, "\u00b11 standard error")
        fig.suptitle(
            "lines: mean over all steps at that distance; shaded: \u00b1 1 standard error",
            fontsize=8,
        )
        fig.tight_layout()
    return fig


def latent_snapshots_figure(
    snapshots: Sequence[tuple[int, Mapping[str, np.ndarray]]],
    ratios: Sequence[float] | None = None,
) -> Figure:
    """Paper Fig. 7: one t-SNE map per training step, image encodings blue, joint encodings red.

    snapshots: (step, modality -> [P, 2]) per panel; ratios: the blending ratio per panel.
    """
    k = len(snapshots)
    with style():
        fig = Figure(figsize=(2.3 * k, 2.6))
        axes = fig.subplots(1, k, squeeze=False)
        for i, (ax, (step, groups)) in enumerate(zip(axes[0], snapshots, strict=True)):
            for j, (name, xy) in enumerate(groups.items()):
                color = MODALITY_COLORS.get(name, FALLBACK_COLORS[j % len(FALLBACK_COLORS)])
                ax.scatter(
                    xy[:, 0], xy[:, 1], s=4, color=color, alpha=0.6, label=name, linewidths=0
                )
            title = f"step {step:,}"
            if ratios is not None:
                title += f"\nblending ratio {ratios[i]:.3f}"
            ax.set_title(title)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_xlabel("t-SNE 1")
            if i == 0:
                ax.set_ylabel("t-SNE 2")
                ax.legend(frameon=False, markerscale=3, loc="best")
        fig.tight_layout()
    return fig


def ratio_figure(steps: Sequence[int], ratios: Sequence[float]) -> Figure:
    """Blending ratio against the training step."""
    with style():
        fig = Figure(figsize=(3.4, 2.4))
        ax = fig.subplots()
        ax.plot(steps, ratios, marker="o", markersize=3, color=PALETTE["purple"])
        ax.set_xlabel("training step")
        ax.set_ylabel("blending ratio\n(same-state / different-state distance)")
        ax.set_ylim(bottom=0)
        fig.tight_layout()
    return fig


def trajectory_tsne_figure(
    panels: Mapping[str, np.ndarray],
    episode: np.ndarray,
    step: np.ndarray,
    actions: Sequence[str],
) -> Figure:
    """Appendix D: every trajectory as a path in a t-SNE map, coloured by action (push green,
    grasp red), its first state a triangle and its last a star.

    panels: title -> xy [S, 2]; episode, step: int [S] (which trajectory / step each row is);
    actions: the action of each trajectory (indexed by `episode`).
    """
    order = sorted(set(actions))
    with style():
        fig = Figure(figsize=(3.6 * len(panels), 3.4))
        axes = fig.subplots(1, len(panels), squeeze=False)
        for ax, (title, xy) in zip(axes[0], panels.items(), strict=True):
            for e in np.unique(episode):
                rows = np.flatnonzero(episode == e)
                rows = rows[np.argsort(step[rows])]
                color = action_color(actions[e], order)
                ax.plot(xy[rows, 0], xy[rows, 1], color=color, alpha=0.5, linewidth=0.7)
                for row, marker, size in ((rows[0], "^", 18), (rows[-1], "*", 40)):  # start, end
                    ax.scatter(
                        *xy[row], marker=marker, color=color, s=size, edgecolors="k",
                        linewidths=0.3, zorder=3,
                    )  # fmt: skip
            handles = [Line2D([], [], color=action_color(a, order), label=a) for a in order] + [
                Line2D([], [], marker="^", color="k", linestyle="", label="start"),
                Line2D([], [], marker="*", color="k", linestyle="", markersize=8, label="end"),
            ]
            ax.legend(handles=handles, frameon=False, loc="best")
            ax.set_title(title)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_xlabel("t-SNE 1")
            ax.set_ylabel("t-SNE 2")
        fig.tight_layout()
    return fig
