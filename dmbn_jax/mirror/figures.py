"""Figures of the mirror experiments, like the paper's fig:effectimagine / fig:mirrorimagine
(observation, imagined frames and joints, executed result), fig:temp_matching and
fig:expgeneral. Made without pyplot (figures/plots.py's style); the caller saves them.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib.figure import Figure

from dmbn_jax.figures.plots import _image_axis, frame_steps, style
from dmbn_jax.training.input_pipeline import downsample_images
from envs.render import RenderSettings, StateRenderer

STRIP_LABELS = {
    "observed": "observed",
    "image_joint": "imagined\n(image + joint)",
    "executed": "executed\n(imagined joints)",
    "image_only": "imagined\n(image only)",
}


def render_steps(executor, qpos: np.ndarray, steps: Sequence[int], size: int) -> np.ndarray:
    """Frames [K, size, size, 3] of recorded states qpos [T, nq] of the executor's scene."""
    with StateRenderer(executor.model, executor.info.camera, RenderSettings(size, size)) as r:
        return r.render(np.asarray(qpos)[list(steps)])


def _strips(judged_by_kind, observed, executor, steps, size) -> list[tuple[str, np.ndarray]]:
    """(name, frames [K, size, size, 3]) per strip: observed, then what each model imagined."""
    strips = [("observed", observed)]
    joint = judged_by_kind.get("image_joint")
    if joint is not None:
        strips.append(("image_joint", joint.images[steps]))
        if joint.executed is not None:
            strips.append(("executed", render_steps(executor, joint.executed.qpos, steps, size)))
    if "image_only" in judged_by_kind:
        strips.append(("image_only", judged_by_kind["image_only"].images[steps]))
    return strips


def _caption(judged_by_kind, scenario) -> str:
    parts = [f"{scenario.name}: other agent {scenario.action}s ({scenario.variant})"]
    for kind, j in judged_by_kind.items():
        label = STRIP_LABELS[kind].replace("\n", " ")
        text = f"{label}: images {j.image_response} -> {j.image_verdict}"
        if j.executed is not None:
            text += f"; executed {j.executed.response or 'no action'} -> {j.joint_verdict}"
        parts.append(text)
    if scenario.paper:
        parts.append(f"paper: {scenario.paper}")
    return "\n".join(parts)


def scenario_figure(label: str, rows, executor, num_frames: int = 6) -> Figure:
    """One row block per scenario: strips of the observed frames, the imagined frames of each
    model, the executed imagined joints (rendered), and the imagined vs executed joint curves.

    rows: (scenario, kind -> Judged with images / joints kept) in order.
    """
    with style():
        fig = Figure(figsize=(1.25 * (num_frames + 4), 5.2 * len(rows)), layout="constrained")
        blocks = np.atleast_1d(fig.subfigures(len(rows), 1))
        for block, (scenario, by_kind) in zip(blocks, rows, strict=True):
            any_j = next(iter(by_kind.values()))
            obs = any_j.obs
            size = obs.images.shape[1] if any_j.images is None else any_j.images.shape[1]
            steps = frame_steps(len(obs.images), num_frames, always=(obs.cond,))
            observed = downsample_images(obs.images, obs.images.shape[1] // size)[steps]
            strips = _strips(by_kind, observed, executor, steps, size)
            left, right = block.subfigures(1, 2, width_ratios=[len(steps), 3.2])
            axes = left.subplots(len(strips), len(steps), squeeze=False)
            for r, (name, frames) in enumerate(strips):
                for c, s in enumerate(steps):
                    title = (f"t={s}" + (" (seen)" if s == obs.cond else "")) if r == 0 else None
                    _image_axis(axes[r, c], frames[c], title)
                axes[r, 0].set_ylabel(STRIP_LABELS[name], fontsize=7)
            left.suptitle(_caption(by_kind, scenario), fontsize=7)
            _joint_panels(right, by_kind.get("image_joint"), obs.cond)
        fig.suptitle(f"{label}: imagined from ONE observed image (w_image = 1, w_joint = 0)")
    return fig


def _joint_panels(sub, joint, cond: int) -> None:
    axes = sub.subplots(2, 1)
    if joint is None or joint.joints is None:
        for ax in axes:
            ax.set_visible(False)
        return
    steps = np.arange(joint.joints.shape[0])
    executed = joint.executed.joint if joint.executed is not None else None
    for i in range(6):
        color = f"C{i}"
        axes[0].plot(steps, joint.joints[:, i], color=color, linestyle="--", linewidth=1)
        if executed is not None:
            axes[0].plot(steps, executed[:, i], color=color, linewidth=0.8, alpha=0.7)
    axes[0].set_ylabel("arm joints (rad)")
    axes[0].set_title("imagined (dashed) vs executed (solid)", fontsize=7)
    axes[1].plot(steps, joint.joints[:, 6], "k--", linewidth=1, label="imagined")
    if executed is not None:
        axes[1].plot(steps, executed[:, 6], "k", linewidth=0.8, alpha=0.7, label="executed")
    axes[1].set_ylabel("hand opening (m)")
    axes[1].set_xlabel("time step")
    axes[1].legend(frameon=False, fontsize=6)
    for ax in axes:
        ax.axvline(cond, color="tab:gray", linestyle=":", linewidth=1)
