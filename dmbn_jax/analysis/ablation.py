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

As shards (dmbn_jax/io/shards.py; dmbn_jax/analysis/sweep_shards.py): one per variant (its
training and its per-episode errors; the recipe's also the retrieval baselines' and the training
mean's), files ``<workdir>/ablation/shards/``; ``merge`` makes the table from them.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
from collections.abc import Mapping, Sequence

import ml_collections
import numpy as np

from dmbn_jax.analysis import metrics, sweep_shards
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
from dmbn_jax.io import shards
from dmbn_jax.io.shards import Shard
from dmbn_jax.model.modalities import modality_specs_from_config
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


@dataclasses.dataclass(frozen=True)
class Plan:
    """A checked ablation: the variants' configs in table order ('recipe' first), the trainer,
    the data, options, splits; runs and shard files under ``root`` (``trainable.runs_dir``)."""

    trainable: Trainable
    ablation: ml_collections.ConfigDict
    configs: Mapping[str, ml_collections.ConfigDict]
    dataset: Dataset
    options: Options
    split: str
    checkpoint: str = "best"

    @property
    def root(self) -> pathlib.Path:
        return pathlib.Path(self.trainable.runs_dir)

    @property
    def base(self) -> ml_collections.ConfigDict:
        return self.trainable.configs["dmbn"]


def prepare(
    trainable: Trainable,
    ablation: ml_collections.ConfigDict,
    dataset: Dataset,
    options: Options,
    checkpoint: str = "best",
) -> Plan:
    """The variants of ``ablation`` (overrides of ``trainable.configs['dmbn']``), checked before
    any training."""
    split = options.split_or("test")
    base = trainable.configs["dmbn"]
    names = selected_variants(ablation, base, options.variants)
    if shards.SHARDS_DIR in names:  # a variant's run folder is runs_dir/<name>
        raise ValueError(f"a variant cannot be named {shards.SHARDS_DIR!r} (the shard files)")
    for s in (base.data.train_split, base.data.eval_split, split):
        if s not in dataset.splits:
            raise ValueError(f"{dataset.path} has no split {s!r}: {sorted(dataset.splits)}")
    configs = {n: apply_overrides(base, ablation.overrides[n]) for n in names}
    return Plan(trainable, ablation, configs, dataset, options, split, checkpoint)


def study_shards(plan: Plan) -> list[Shard]:
    """One shard per variant (a training each); the recipe's also scores the retrieval
    baselines (latent-NN: the recipe's encodings) and the training mean. Each spec hashes its
    own variant's config only: asking for more variants later keeps the finished shards."""
    o, base = plan.options, plan.base
    out = []
    for name, config in plan.configs.items():
        key = sweep_shards.fingerprint(
            {name: config},
            plan.dataset,
            splits=[base.data.train_split, base.data.eval_split, plan.split],
            max_episodes=o.max_episodes,
            chunk_episodes=o.chunk_episodes,
            checkpoint=plan.checkpoint,
        )
        out.append(Shard(name, {"variant": name, "config": key}))
    return out


class Worker:
    """Runs one variant's shard (``__call__`` -> {"errors": {label: {set: {key: per-episode
    errors}}}, and for the recipe "constant"}); the evaluation sets are loaded once per
    process."""

    def __init__(self, plan: Plan):
        self.plan = plan
        self._sets: dict[str, EvalSet] = {}

    def sets(self) -> dict[str, EvalSet]:
        if not self._sets:
            p, base = self.plan, self.plan.base
            specs = modality_specs_from_config(p.configs["recipe"].model)
            for s, name in (("val", base.data.eval_split), ("test", p.split)):
                self._sets[s] = load_eval_set(
                    p.dataset, name, specs, base.eval, p.options.max_episodes
                )
        return self._sets

    def __call__(self, shard: Shard) -> dict:
        p, base = self.plan, self.plan.base
        name = shard.spec["variant"]
        model = p.trainable.train(p.configs[name], p.root / name)
        models = [(name, model)]
        result: dict = {}
        if name == "recipe":
            baselines = retrieval_models(p.dataset, base.data.train_split, model)
            models += [(b.label, b) for b in baselines]
            train, _ = load_trajectories(p.dataset, base.data.train_split, model.specs)
            result["constant"] = {
                s: _constant_levels(train, ev, model.specs) for s, ev in self.sets().items()
            }
        chunk = p.options.chunk_episodes
        result["errors"] = {
            label: {
                s: {k: v.tolist() for k, v in _episode_errors(m, ev, chunk).items()}
                for s, ev in self.sets().items()
            }
            for label, m in models
        }
        return result


def compose(
    plan: Plan, results: Mapping[str, Mapping], out: ResultsDir, missing: Sequence[str] = ()
) -> str:
    """The table and info from shard results (variant -> a shard file's result), rows in the
    one-process order (the variants, the retrieval baselines, the training mean); returns the
    table's Markdown. The recipe's shard is needed (the baselines and wins are in it)."""
    if "recipe" not in results:
        raise ValueError("the recipe's shard (retrieval baselines, training mean) is not finished")
    trained = [n for n in plan.configs if n in results]
    errors = {
        label: {s: {k: np.asarray(v) for k, v in per.items()} for s, per in err.items()}
        for n in trained
        for label, err in results[n]["errors"].items()
    }
    order = [*trained, *(label for label in results["recipe"]["errors"] if label != "recipe")]
    errors = {label: errors[label] for label in order}
    rows = _rows(errors, plan.ablation, set(trained), results["recipe"]["constant"])
    md = out.write_table("ablation", rows, md_rows=_markdown(rows))
    base = plan.base
    out.write_json(
        "info.json",
        {
            "experiment": "ablation of the DMBN recipe",
            "dataset": str(plan.dataset.path),
            "splits": {"val": base.data.eval_split, "test": plan.split},
            "condition": "image only, one step just before contact",
            "variants": {n: list(plan.ablation.overrides[n]) for n in plan.configs},
            "runs_dir": str(plan.root),
            "steps": {n: int(c.train.steps) for n, c in plan.configs.items()},
            "units": "image MSE per pixel value in [0, 1]; joint MSE per value (rad)",
            "shards_missing": list(missing),
        },
    )
    return md


def run_shards(plan: Plan, index: int = 0, count: int = 1) -> dict[str, str]:
    """Run the index-th of count parts of the ablation's shards (files under <root>/shards)."""
    return sweep_shards.run_part(plan.root, study_shards(plan), Worker(plan), index, count)


def merge(plan: Plan, out: ResultsDir) -> tuple[str, list[str]]:
    """(table Markdown, names of the missing shards) from the finished shard files."""
    return sweep_shards.merge(
        plan.root, study_shards(plan), lambda results, missing: compose(plan, results, out, missing)
    )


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
