"""Ablation of the DMBN recipe: which of the authors' choices and of our recipe's
changes matter, beside the retrieval baselines.

Every variant of ``config.ablation`` (experiments/configs/ablation.py) is ``config.dmbn`` with a
few keys overridden, trained for ``config.ablation.train_steps`` (0: config.dmbn's; --train_steps
overrides both); a variant whose overrides the recipe already has is left out. Each is
trained into ``<workdir>/ablation/<variant>`` (re-running reuses or resumes it), restored at
its best validation checkpoint and queried as in the paper: ONE image just before contact ->
the whole trajectory. Rows: every variant, pixel-NN and latent-NN retrieval (latent-NN: the
recipe's encodings) over the same training split, and the training mean (a constant
prediction: the level a collapsed model sits at). Columns: validation and test MSE of images
(per pixel value, [0, 1] units) and joints (per value, dataset units), in how many test episodes
the row beats pixel-NN, and whether a variant sits at the constant level on validation.
Choose on validation; the test columns are reported, never used to choose.
Outputs under ``<workdir>/results/ablation/``: ``ablation.csv/.md``, ``info.json``.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence

import ml_collections
import numpy as np

from dmbn_jax.analysis import metrics
from dmbn_jax.analysis.comparison import retrieval_models
from dmbn_jax.analysis.eval_sets import (
    IMAGE_ONLY,
    EvalOptions,
    EvalSet,
    load_eval_set,
    plus_minus,
    trajectory_errors,
)
from dmbn_jax.analysis.models import Model, Trainable
from dmbn_jax.analysis.results import ResultsDir
from dmbn_jax.data import Dataset
from dmbn_jax.training.evaluate import constant_prediction_errors
from dmbn_jax.training.input_pipeline import load_trajectories

NAME = "ablation"
RUNS = "ablation"
KEYS = ("image/mse", "joint/mse")


@dataclasses.dataclass(frozen=True)
class Options(EvalOptions):
    """EvalOptions (split default 'test') plus variants: names to train (default:
    config.ablation.variants)."""

    variants: tuple[str, ...] = ()


def parse_override(text: str) -> tuple[str, object]:
    """'a.b=<json>' -> ('a.b', value); a value that is not JSON is taken as a string."""
    key, sep, raw = text.partition("=")
    if not sep or not key:
        raise ValueError(f"an override must be 'key=value', got {text!r}")
    try:
        return key, json.loads(raw)
    except json.JSONDecodeError:
        return key, raw


def _node(config: ml_collections.ConfigDict, key: str):
    *path, last = key.split(".")
    node = config
    for part in path:
        if part not in node:
            raise ValueError(f"override {key!r}: config has no {part!r}")
        node = node[part]
    return node, last


def apply_overrides(
    config: ml_collections.ConfigDict, overrides: Sequence[str]
) -> ml_collections.ConfigDict:
    """A copy of ``config`` with every 'key=value' set (new keys allowed at existing levels)."""
    out = config.copy_and_resolve_references()
    for text in overrides:
        key, value = parse_override(text)
        node, last = _node(out, key)
        node[last] = value
    return out


def changes(config: ml_collections.ConfigDict, overrides: Sequence[str]) -> bool:
    """Whether the overrides change ``config`` (a key absent counts as a change)."""
    for text in overrides:
        key, value = parse_override(text)
        node, last = _node(config, key)
        if last not in node or node[last] != value:
            return True
    return False


def selected_variants(ablation: ml_collections.ConfigDict, base, names=()) -> list[str]:
    """'recipe' first, then the asked-for variants that change the recipe."""
    names = tuple(names) or tuple(ablation.variants)
    unknown = sorted(set(names) - set(ablation.overrides))
    if unknown:
        raise ValueError(f"unknown variants {unknown}; known: {sorted(ablation.overrides)}")
    rest = [n for n in names if n != "recipe" and changes(base, ablation.overrides[n])]
    return ["recipe", *rest]


def _episode_errors(model: Model, ev: EvalSet, chunk: int) -> dict[str, np.ndarray]:
    err = trajectory_errors(model, ev, IMAGE_ONLY, chunk)
    return {k: err.per_episode(k) for k in KEYS}


def run(
    trainable: Trainable,
    ablation: ml_collections.ConfigDict,
    dataset: Dataset,
    options: Options,
    out: ResultsDir,
) -> str:
    """Train the variants of ``ablation`` (overrides of ``trainable.configs['dmbn']``, or reuse
    them), evaluate on val and test, write the table to ``out``; returns its Markdown."""
    split = options.split_or("test")
    base = trainable.configs["dmbn"]
    names = selected_variants(ablation, base, options.variants)
    for s in (base.data.train_split, base.data.eval_split, split):
        if s not in dataset.splits:
            raise ValueError(f"{dataset.path} has no split {s!r}: {sorted(dataset.splits)}")
    configs = {n: apply_overrides(base, ablation.overrides[n]) for n in names}
    models = {n: trainable.train(c, trainable.runs_dir / n) for n, c in configs.items()}
    specs = models["recipe"].specs
    sets = {
        s: load_eval_set(dataset, name, specs, base.eval, options.max_episodes)
        for s, name in (("val", base.data.eval_split), ("test", split))
    }
    train, _ = load_trajectories(dataset, base.data.train_split, specs)
    constant = {s: _constant_levels(train, ev, specs) for s, ev in sets.items()}
    baselines = retrieval_models(dataset, base.data.train_split, models["recipe"])
    errors = {
        label: {s: _episode_errors(m, ev, options.chunk_episodes) for s, ev in sets.items()}
        for label, m in [*models.items(), *((b.label, b) for b in baselines)]
    }
    rows = _rows(errors, ablation, set(models), constant)
    md = out.write_table("ablation", rows, md_rows=_markdown(rows))
    out.write_json(
        "info.json",
        {
            "experiment": "ablation of the DMBN recipe",
            "dataset": str(dataset.path),
            "splits": {"val": base.data.eval_split, "test": split},
            "condition": "image only, one step just before contact",
            "variants": {n: list(ablation.overrides[n]) for n in names},
            "runs_dir": str(trainable.runs_dir),
            "steps": {n: int(c.train.steps) for n, c in configs.items()},
            "units": "image MSE per pixel value in [0, 1]; joint MSE per value (rad)",
        },
    )
    return md


def _constant_levels(train, ev: EvalSet, specs) -> dict[str, float]:
    """KEYS -> the error of predicting the training mean at every step of ``ev``."""
    levels = constant_prediction_errors(train, ev.data, specs)
    return {key: levels[f"image/{key.split('/')[0]}_mse"] for key in KEYS}


def _rows(errors: dict, ablation, trained: set, constant: dict) -> list[dict]:
    """One row per model (mean and std over episodes), then the training-mean row."""
    pixel = errors["pixel-NN"]
    rows = []
    for label, err in errors.items():
        row: dict = {
            "variant": label,
            "changes": ablation.what[label] if label in trained else "retrieval baseline",
        }
        for s, per in err.items():
            for key in KEYS:
                mean, std = metrics.mean_and_spread(per[key])
                row[f"{s} {key.split('/')[0]}"], row[f"{s} {key.split('/')[0]} std"] = mean, std
        for key in KEYS:
            wins = int(np.sum(err["test"][key] < pixel["test"][key]))
            row[f"test {key.split('/')[0]} < pixel-NN"] = "" if label == "pixel-NN" else wins
        row["episodes"] = int(err["test"][KEYS[0]].size)
        collapsed = [k.split("/")[0] for k in KEYS if err["val"][k].mean() >= constant["val"][k]]
        row["at constant level (val)"] = ",".join(collapsed) if label in trained else ""
        rows.append(row)
    row = {"variant": "training mean", "changes": "constant prediction"}
    for s, levels in constant.items():
        for key in KEYS:
            row[f"{s} {key.split('/')[0]}"], row[f"{s} {key.split('/')[0]} std"] = levels[key], 0.0
    rows.append(row)
    return rows


def _markdown(rows: list[dict]) -> list[dict]:
    """'mean ± std' cells; wins as 'k/N'."""
    out = []
    for r in rows:
        md = {"variant": r["variant"], "changes": r["changes"]}
        for s in ("val", "test"):
            for name in ("image", "joint"):
                md[f"{s} {name} MSE"] = plus_minus(r[f"{s} {name}"], r[f"{s} {name} std"])
        for name in ("image", "joint"):
            wins = r.get(f"test {name} < pixel-NN", "")
            md[f"test {name}: episodes < pixel-NN"] = (
                f"{wins}/{r['episodes']}" if wins != "" else "–"
            )
        md["at constant level (val)"] = r.get("at constant level (val)", "") or "–"
        out.append(md)
    return out
