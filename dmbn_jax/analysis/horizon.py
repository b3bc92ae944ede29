"""Paper section 5.3: error against the prediction step, DMBN vs MVAE vs retrieval.

The models are conditioned on the step before contact (by default with both modalities) and
predict whole test trajectories: DMBN queries every step at once, the MVAE rolls out forward and
backward, feeding its predictions back; pixel-NN and latent-NN return the training trajectory
closest at the conditioning step (over DMBN's training split). The error of every step is
grouped by its distance |t - c| from the conditioning step c (and, in the CSV, forward t > c
and backward t < c apart).
Outputs under ``<workdir>/results/horizon/``: ``by_step.csv`` (every offset), ``summary.md/.csv``
(selected offsets and whole-trajectory means), ``horizon.png``, ``info.json``.

As shards (dmbn_jax/io/shards.py; dmbn_jax/analysis/sweep_shards.py): one per model kind
('dmbn', 'mvae'), which trains or restores its run and scores it (the DMBN's shard the retrieval
baselines too); ``merge`` writes the tables from whatever shard files exist.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import pathlib
from collections.abc import Callable, Mapping, Sequence

import ml_collections
import numpy as np

from dmbn_jax.analysis import metrics, sweep_shards
from dmbn_jax.analysis.comparison import retrieval_models
from dmbn_jax.analysis.eval_sets import EvalOptions, load_eval_set, trajectory_errors
from dmbn_jax.analysis.models import Model
from dmbn_jax.analysis.results import ResultsDir
from dmbn_jax.data import Dataset
from dmbn_jax.figures.plots import horizon_figure
from dmbn_jax.io.shards import Shard
from dmbn_jax.model.modalities import modality_specs_from_config

NAME = "horizon"
SPLIT = "test"  # evaluated unless --split says otherwise
DIRECTIONS = ("both", "forward", "backward")
CURVE = {"offset": "step", "mean": "mean", "std": "std", "sem": "sem", "count": "points"}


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


@dataclasses.dataclass(frozen=True)
class Plan:
    """A checked 5.3 study: the runs' configs by kind ('dmbn' first: its conditioning rule and
    training split serve all), ``get(kind) -> Model`` (the given run, or one trained now), the
    data, options, evaluated split and availability; shard files under ``root/shards``."""

    configs: Mapping[str, ml_collections.ConfigDict]
    get: Callable[[str], Model]
    dataset: Dataset
    options: Options
    split: str
    availability: Mapping[str, float]
    root: pathlib.Path
    checkpoint: str = "best"


def prepare(
    configs: Mapping[str, ml_collections.ConfigDict],
    get: Callable[[str], Model],
    dataset: Dataset,
    options: Options,
    root: str | os.PathLike,
    checkpoint: str = "best",
) -> Plan:
    """The study of ``configs`` (kinds in order, 'dmbn' first), checked before any training:
    the models' shapes agree, the condition and metric exist, the splits are there."""
    if next(iter(configs), None) != "dmbn":
        raise ValueError(f"the horizon study needs a DMBN first, got {list(configs)}")
    specs = {k: modality_specs_from_config(c.model) for k, c in configs.items()}
    shapes = {k: {n: s.shape for n, s in v.items()} for k, v in specs.items()}
    if any(s != shapes["dmbn"] for s in shapes.values()):
        raise ValueError(
            "the models differ in modalities or image size, so their errors are not "
            f"comparable: {shapes}"
        )
    w = availability(options.condition, list(specs["dmbn"]))
    known = sorted({m for s in specs["dmbn"].values() for m in metrics.METRICS_BY_KIND[s.kind]})
    if options.metric not in known:
        raise ValueError(f"--metric must be one of {known}, got {options.metric!r}")
    split = options.split_or(SPLIT)
    train_split = configs["dmbn"].data.train_split
    for s in (split, train_split):
        if s not in dataset.splits:
            raise ValueError(f"{dataset.path} has no split {s!r}: {sorted(dataset.splits)}")
    return Plan(configs, get, dataset, options, split, w, pathlib.Path(root), checkpoint)


def study_shards(plan: Plan) -> list[Shard]:
    """One shard per model kind, '<kind>-<condition>': it trains (or restores) its run and
    scores it; the DMBN's shard also scores the retrieval baselines over its training split.
    The condition is in the name, not the hash: a rerun with another one scores the same runs."""
    o = plan.options
    key = sweep_shards.fingerprint(
        plan.configs,
        plan.dataset,
        split=plan.split,
        max_episodes=o.max_episodes,
        chunk_episodes=o.chunk_episodes,
        checkpoint=plan.checkpoint,
    )
    return [
        Shard(f"{kind}-{o.condition}", {"kind": kind, "condition": o.condition, "config": key})
        for kind in plan.configs
    ]


def score(plan: Plan, shard: Shard) -> dict:
    """One shard's result: {"models": {label: {"by_step", "overall", "workdir"}},
    "conditioning_steps"}."""
    kind = shard.spec["kind"]
    model = plan.get(kind)
    dmbn = plan.configs["dmbn"]
    models = [model]
    if kind == "dmbn":  # retrieval over DMBN's training split: the baseline rows
        models += retrieval_models(plan.dataset, dmbn.data.train_split, model)
    o = plan.options
    ev = load_eval_set(plan.dataset, plan.split, model.specs, dmbn.eval, o.max_episodes)
    out = {}
    for m in models:
        err = trajectory_errors(m, ev, plan.availability, o.chunk_episodes)
        rows = _model_rows(m.label, err)
        out[m.label] = {**rows, "workdir": None if m.workdir is None else str(m.workdir)}
    return {"models": out, "conditioning_steps": ev.cond.tolist()}


def _model_rows(label: str, err) -> dict[str, list[dict]]:
    by_step, overall = [], []
    for key in sorted(err.steps):
        name, metric = key.split("/")
        mean, std = metrics.mean_and_spread(err.per_episode(key))
        overall.append(
            {"model": label, "modality": name, "metric": metric, "mean": mean, "std": std}
        )
        for direction in DIRECTIONS:
            c = metrics.error_by_offset(err.steps[key], err.mask, err.cond, direction)
            for k in range(c["offset"].size):
                by_step.append(
                    {
                        "model": label,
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
    return {"by_step": by_step, "overall": overall}


def _curves(by_step: list[dict], metric: str) -> dict:
    """(modality, model) -> the 'both' directions' curve of ``metric`` (horizon_figure's)."""
    curves: dict = {}
    for r in by_step:
        if r["metric"] == metric and r["direction"] == "both":
            c = curves.setdefault((r["modality"], r["model"]), {k: [] for k in CURVE})
            for k, column in CURVE.items():
                c[k].append(r[column])
    return {key: {k: np.asarray(v) for k, v in c.items()} for key, c in curves.items()}


def compose(
    plan: Plan, results: Mapping[str, Mapping], out: ResultsDir, missing: Sequence[str] = ()
) -> str:
    """The study's tables, figure and info from shard results (shard name -> a shard file's result),
    rows in the one-process order (the kinds, then retrieval); returns the summary Markdown."""
    units = [results[s.name] for s in study_shards(plan) if s.name in results]
    if not units:
        raise ValueError("no finished shard with rows to merge")
    # the trained models (each shard's first), then the retrieval baselines of the DMBN's shard
    labels = [next(iter(u["models"])) for u in units]
    labels += [k for u in units for k in u["models"] if k not in labels]
    models = {k: next(u["models"][k] for u in units if k in u["models"]) for k in labels}
    by_step = [r for m in models.values() for r in m["by_step"]]
    overall = [r for m in models.values() for r in m["overall"]]
    metric = plan.options.metric
    curves = _curves(by_step, metric)
    out.write_table("by_step", by_step)
    whole = out.write_table("overall", overall)
    md = out.write_table("summary", summary_table(by_step, metric))
    md = f"{md}\nwhole trajectories:\n\n{whole}"
    specs = modality_specs_from_config(plan.configs["dmbn"].model)
    kinds = [(n, s.kind) for n, s in specs.items() if any(k[0] == n for k in curves)]
    out.save_figure(horizon_figure(curves, kinds, metric), "horizon")
    out.write_json(
        "info.json",
        {
            "experiment": "5.3 error vs prediction step",
            "models": {k: m["workdir"] for k, m in models.items() if m["workdir"] is not None},
            "dataset": str(plan.dataset.path),
            "split": plan.split,
            "availability": dict(plan.availability),
            "conditioning_steps": units[0]["conditioning_steps"],
            "shards_missing": list(missing),
        },
    )
    return md


def run_shards(plan: Plan, index: int = 0, count: int = 1) -> dict[str, str]:
    """Run the index-th of count parts of the study's shards (files under <root>/shards)."""
    return sweep_shards.run_part(
        plan.root, study_shards(plan), functools.partial(score, plan), index, count
    )


def merge(plan: Plan, out: ResultsDir) -> tuple[str, list[str]]:
    """(summary Markdown, names of the missing shards) from the finished shard files."""
    return sweep_shards.merge(
        plan.root, study_shards(plan), lambda results, missing: compose(plan, results, out, missing)
    )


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
