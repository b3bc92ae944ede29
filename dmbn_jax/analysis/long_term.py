"""Paper section 5.1: long-term prediction from vision only.

DMBN observes ONE image, the one just before contact (w_image = 1, w_joint = 0, p = 1/M), and
predicts every frame and every joint vector of the episode in one query. Outputs under
``<workdir>/results/long_term/``: ``errors.csv/.md`` (whole-episode errors over the split, per
action and overall, for DMBN and the pixel-NN / latent-NN retrieval baselines over the run's
training split, with the episodes in which each beats pixel-NN), one figure per shown episode
(observed image, predicted and true frames, predicted and true joint curves) and ``info.json``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from dmbn_jax.analysis.comparison import retrieval_models
from dmbn_jax.analysis.eval_sets import (
    IMAGE_ONLY,
    EvalOptions,
    first_of_each_action,
    load_eval_set,
    summary_rows,
    trajectory_errors,
)
from dmbn_jax.analysis.models import Model
from dmbn_jax.analysis.results import ResultsDir
from dmbn_jax.data import Dataset
from dmbn_jax.figures.plots import frame_steps, trajectory_figure

NAME = "long_term"
SPLIT = "test"  # evaluated unless --split says otherwise


@dataclasses.dataclass(frozen=True)
class Options(EvalOptions):
    """EvalOptions (split default 'test') plus num_frames: frames shown per episode (evenly
    spaced over it); episodes: positions in the split to draw (default: the first episode of
    each action, e.g. a push and a grasp)."""

    num_frames: int = 8
    episodes: tuple[int, ...] = ()

    def __post_init__(self):
        super().__post_init__()
        if self.num_frames < 1:
            raise ValueError(f"--num_frames must be >= 1, got {self.num_frames}")
        if any(e < 0 for e in self.episodes):
            raise ValueError(f"--episodes must be positions >= 0, got {self.episodes}")


def run(model: Model, dataset: Dataset, options: Options, out: ResultsDir) -> str:
    """The experiment on ``model`` (a DMBN) and ``dataset``, written to ``out``; returns the
    Markdown table (also errors.md)."""
    split = options.split_or(SPLIT)
    for needed in ("image", "joint"):
        if needed not in model.specs:
            raise ValueError(f"the model has no '{needed}' modality: {list(model.specs)}")
    ev = load_eval_set(dataset, split, model.specs, model.config.eval, options.max_episodes)
    shown = list(options.episodes) or first_of_each_action(ev.actions)
    bad = [e for e in shown if e >= ev.num_episodes]
    if bad:
        raise ValueError(f"--episodes {bad} outside the {ev.num_episodes} episodes of {split}")
    errors = trajectory_errors(model, ev, IMAGE_ONLY, options.chunk_episodes, keep=shown)
    keys = sorted(errors.steps)
    # Retrieval over the run's training split: the baseline rows beside DMBN.
    baselines = retrieval_models(dataset, model.config.data.train_split, model)
    base_errors = {
        b.label: trajectory_errors(b, ev, IMAGE_ONLY, options.chunk_episodes) for b in baselines
    }
    pixel = base_errors.get("pixel-NN")
    rows, md_rows = [], []
    for label, err in [(model.label, errors), *base_errors.items()]:
        ref = None if label == "pixel-NN" else pixel
        r, m = summary_rows(err, keys, {"model": label, "condition": "image only"}, ref)
        rows += r
        md_rows += m
    columns = list(dict.fromkeys(k for r in md_rows for k in r))
    md_rows = [{c: r.get(c, "–") for c in columns} for r in md_rows]
    md = out.write_table("errors", rows, md_rows=md_rows)
    lengths = np.asarray(ev.data.lengths)
    for pos in shown:
        length, cond = int(lengths[pos]), int(ev.cond[pos])
        pred = errors.kept[pos]
        fig = trajectory_figure(
            np.asarray(ev.data.arrays["image"][pos, :length]),
            pred["image"],
            cond,
            frame_steps(length, options.num_frames),
            np.asarray(ev.data.arrays["joint"][pos, :length]),
            pred["joint"],
            "joint",
            title=f"{ev.actions[pos]}: {split} episode {int(ev.indices[pos])}",
        )
        out.save_figure(fig, f"episode_{int(ev.indices[pos]):04d}_{ev.actions[pos]}")
    out.write_json(
        "info.json",
        {
            "experiment": "5.1 long-term prediction from vision only",
            "model_workdir": str(model.workdir),
            "dataset": str(dataset.path),
            "split": split,
            "episodes": ev.num_episodes,
            "conditioning_steps": ev.cond.tolist(),
            "shown_episodes": [int(ev.indices[p]) for p in shown],
            "availability": IMAGE_ONLY,
            "units": "image: per pixel value, mse in [0,1] units, mae on 0-255; joint: rad",
        },
    )
    return md
