"""Paper section 5.3: error against the prediction step, DMBN vs MVAE vs retrieval.

The models are conditioned on the step before contact (by default with both modalities) and
predict whole test trajectories: DMBN queries every step at once, the MVAE rolls out forward and
backward, feeding its predictions back; pixel-NN and latent-NN return the training trajectory
closest at the conditioning step (over DMBN's training split). The error of every step is
grouped by its distance |t - c| from the conditioning step c (and, in the CSV, forward t > c
and backward t < c apart).
Outputs under ``<workdir>/results/horizon/``: ``by_step.csv`` (every offset), ``summary.md/.csv``
(selected offsets and whole-trajectory means), ``horizon.png``, ``info.json``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from dmbn_jax.analysis import metrics
from dmbn_jax.analysis.comparison import retrieval_models
from dmbn_jax.analysis.eval_sets import (
    EvalOptions,
    check_same_shapes,
    load_eval_set,
    trajectory_errors,
)
from dmbn_jax.analysis.models import Model
from dmbn_jax.analysis.results import ResultsDir
from dmbn_jax.data import Dataset
from dmbn_jax.figures.plots import horizon_figure

NAME = "horizon"
SPLIT = "test"  # evaluated unless --split says otherwise
DIRECTIONS = ("both", "forward", "backward")


@dataclasses.dataclass(frozen=True)
class Options(EvalOptions):
    """EvalOptions (split default 'test') plus condition: modalities observed at the
    conditioning step ('all', or one modality name); metric: the error plotted ('mse'; the CSV
    holds every metric)."""

    condition: str = "all"
    metric: str = "mse"


def availability(condition: str, names) -> dict[str, float]:
    if condition == "all":
        return {n: 1.0 for n in names}
    if condition not in names:
        raise ValueError(f"--condition must be 'all' or one of {list(names)}, got {condition!r}")
    return {condition: 1.0}


def summary_steps(max_offset: int) -> list[int]:
    """Offsets shown in the Markdown table: 1, 2, 5, 10, 20, 30, ... up to max_offset."""
    steps = [s for s in (1, 2, 5) if s <= max_offset]
    steps += list(range(10, max_offset + 1, 10))
    return steps or [max_offset]


def run(models: Sequence[Model], dataset: Dataset, options: Options, out: ResultsDir) -> str:
    """The experiment on ``models`` (DMBN first: its conditioning rule is used for all) and
    ``dataset``, written to ``out``; returns the summary Markdown."""
    split = options.split_or(SPLIT)
    check_same_shapes(models)
    # Retrieval over DMBN's training split: the baseline rows (pixel-NN, latent-NN).
    models = [*models, *retrieval_models(dataset, models[0].config.data.train_split, models[0])]
    specs = models[0].specs
    w = availability(options.condition, list(specs))
    # One evaluation set (DMBN's conditioning rule) for both models.
    ev = load_eval_set(dataset, split, specs, models[0].config.eval, options.max_episodes)
    by_step, curves, overall = [], {}, []
    for model in models:
        err = trajectory_errors(model, ev, w, options.chunk_episodes)
        for key in sorted(err.steps):
            name, metric = key.split("/")
            mean, std = metrics.mean_and_spread(err.per_episode(key))
            overall.append(
                {
                    "model": model.label,
                    "modality": name,
                    "metric": metric,
                    "mean": mean,
                    "std": std,
                }
            )
            for direction in DIRECTIONS:
                c = metrics.error_by_offset(err.steps[key], err.mask, err.cond, direction)
                if metric == options.metric and direction == "both":
                    curves[(name, model.label)] = c
                for k in range(c["offset"].size):
                    by_step.append(
                        {
                            "model": model.label,
                            "modality": name,
                            "metric": metric,
                            "direction": direction,
                            "step": int(c["offset"][k]),
                            "points": int(c["count"][k]),
                            "mean": float(c["mean"][k]),
                            "std": float(c["std"][k]),
                            "sem": float(c["sem"][k]),
                        }
                    )
    if not curves:
        raise ValueError(f"--metric {options.metric!r} is not one of the computed metrics")
    out.write_table("by_step", by_step)
    whole = out.write_table("overall", overall)
    md = out.write_table("summary", summary_table(by_step, options.metric))
    md = f"{md}\nwhole trajectories:\n\n{whole}"
    kinds = [(n, s.kind) for n, s in specs.items() if any(k[0] == n for k in curves)]
    out.save_figure(horizon_figure(curves, kinds, options.metric), "horizon")
    out.write_json(
        "info.json",
        {
            "experiment": "5.3 error vs prediction step",
            "models": {m.label: str(m.workdir) for m in models if m.workdir is not None},
            "dataset": str(dataset.path),
            "split": split,
            "availability": w,
            "conditioning_steps": ev.cond.tolist(),
        },
    )
    return md


def summary_table(by_step: list[dict], metric: str) -> list[dict]:
    """Rows: selected prediction steps; columns: '<model> <modality>' error at that step."""
    rows = [r for r in by_step if r["metric"] == metric and r["direction"] == "both"]
    max_offset = max(r["step"] for r in rows)
    table = []
    for step in summary_steps(max_offset):
        row: dict = {"prediction step": step}
        for r in rows:
            if r["step"] == step:
                row[f"{r['model']} {r['modality']} {metric}"] = r["mean"]
                row["points"] = r["points"]
        table.append(row)
    values = sorted({k for r in table for k in r} - {"prediction step", "points"})
    columns = ["prediction step", *values, "points"]
    return [{c: r.get(c, np.nan) for c in columns} for r in table]
