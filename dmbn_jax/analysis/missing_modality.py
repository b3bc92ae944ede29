"""Paper section 5.2: missing-modality prediction as a function of the training-set size.

For every size n and seed s, DMBN and the MVAE are trained on n training trajectories (drawn
per seed, balanced over actions, nested: the n of a seed start with its smaller sizes) and
evaluated on the whole test split: each model is conditioned on the step before contact with
ONE modality (the other missing, w = 0) and predicts both modalities over whole trajectories.
Four panels: (a) image from image only, (b) joint from image only, (c) image from joint only,
(d) joint from joint only; mean and standard deviation over seeds.

Training data: a dataset per (n, s) under ``<runs_dir>/data/n<n>_s<s>`` holding the n
trajectories (split 'train') and the source's evaluation split (for the best checkpoint); runs
in ``<runs_dir>/<model>/n<n>_s<s>`` (re-running resumes or reuses them), trained by the entry
points' trainer (``Trainable``).
"""

from __future__ import annotations

import dataclasses
import pathlib
import time
from collections.abc import Mapping, Sequence

import ml_collections
import numpy as np

from dmbn_jax.analysis import metrics, sweep_shards
from dmbn_jax.analysis.comparison import RETRIEVAL_KINDS, retrieval_models
from dmbn_jax.analysis.eval_sets import (
    IMAGE_ONLY,
    JOINT_ONLY,
    EvalOptions,
    check_same_shapes,
    load_eval_set,
    plus_minus,
    trajectory_errors,
)
from dmbn_jax.analysis.models import LABELS, Trainable
from dmbn_jax.analysis.results import ResultsDir
from dmbn_jax.data import Dataset, DatasetWriter, Episode, load_dataset
from dmbn_jax.figures.plots import missing_modality_figure
from dmbn_jax.io import locks
from dmbn_jax.io.shards import Shard

NAME = "missing_modality"
RUNS = "missing_modality"
# (panel title, target modality, conditioning label, availability)
PANELS = (
    ("(a) image from image only", "image", "image only", IMAGE_ONLY),
    ("(b) joint from image only", "joint", "image only", IMAGE_ONLY),
    ("(c) image from joint only", "image", "joint only", JOINT_ONLY),
    ("(d) joint from joint only", "joint", "joint only", JOINT_ONLY),
)
CONDITIONS = {"image only": IMAGE_ONLY, "joint only": JOINT_ONLY}


@dataclasses.dataclass(frozen=True)
class Options(EvalOptions):
    """EvalOptions (split default 'test') plus sizes: training-set sizes; seeds: one run per
    seed and size; models: 'dmbn', 'mvae' (trained) and the retrieval baselines 'pixel_nn',
    'latent_nn' (over the same n training trajectories; latent-NN needs 'dmbn')."""

    sizes: tuple[int, ...] = (5, 10, 20, 40, 80)
    seeds: tuple[int, ...] = (0, 1, 2)
    models: tuple[str, ...] = ("dmbn", "mvae", "pixel_nn", "latent_nn")

    def __post_init__(self):
        super().__post_init__()
        if (
            not self.sizes
            or any(n < 1 for n in self.sizes)
            or len(set(self.sizes)) != len(self.sizes)
        ):
            raise ValueError(f"--sizes must be distinct positive integers, got {self.sizes}")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"--seeds must be distinct integers, got {self.seeds}")
        unknown = sorted(set(self.models) - set(LABELS))
        if not self.trained or unknown:
            raise ValueError(
                f"--models must be among {sorted(LABELS)} with at least one trained model "
                f"(dmbn, mvae), got {self.models}"
            )
        if "latent_nn" in self.models and "dmbn" not in self.models:
            raise ValueError("--models: latent_nn uses the DMBN's encodings; add dmbn")

    @property
    def trained(self) -> tuple[str, ...]:
        return tuple(m for m in self.models if m not in RETRIEVAL_KINDS)

    @property
    def retrieval(self) -> tuple[str, ...]:
        return tuple(m for m in self.models if m in RETRIEVAL_KINDS)


def subset_order(actions: list[str], seed: int) -> np.ndarray:
    """Positions 0..N-1 in a seeded order that alternates the actions (so every prefix is as
    balanced as possible): a permutation within each action, then interleaved."""
    rng = np.random.default_rng(seed)
    labels = np.asarray(actions)
    groups = [rng.permutation(np.flatnonzero(labels == a)) for a in sorted(set(actions))]
    order = []
    for k in range(max(len(g) for g in groups)):
        order += [int(g[k]) for g in groups if k < len(g)]
    return np.asarray(order, np.int64)


def write_subset(
    dataset, path: pathlib.Path, train: np.ndarray, eval_split: str, lock: bool = True
):
    """A dataset with the source's episodes `train` (split 'train') and its `eval_split`.

    An existing one is reused if it holds exactly these episodes of this source, else an error.
    lock: take the lock of `path` while writing (False: the caller holds it).
    """
    evals = np.asarray(dataset.split_indices(eval_split))
    wanted = [int(i) for i in train] + [int(i) for i in evals]
    if path.exists():
        sub = load_dataset(path)
        have = [e.get("source_index") for e in sub.infos]
        same_source = all(e.get("subset_of") == str(dataset.path) for e in sub.infos)
        if have != wanted or not same_source:
            raise FileExistsError(
                f"{path} holds a different subset (episodes {have[:8]}...); remove it or use "
                "another --workdir"
            )
        return sub
    source = f"subset of {dataset.path}"
    with DatasetWriter(path, source=source, atomic=True, lock=lock) as writer:
        for i in wanted:
            ep = dataset.episode(i)
            arrays = {k: np.asarray(v) for k, v in ep.arrays.items()}
            info = {**ep.info, "subset_of": str(dataset.path), "source_index": i}
            writer.add(Episode(arrays, ep.action, ep.theta, info))
        n = len(train)
        writer.set_splits({"train": list(range(n)), eval_split: list(range(n, len(wanted)))})
    return load_dataset(path)


@dataclasses.dataclass(frozen=True)
class Sweep:
    """A checked sweep: what every shard needs (the models' configs, the pool of training
    trajectories, the evaluated split and the runs' evaluation split)."""

    trainable: Trainable
    dataset: Dataset
    options: Options
    configs: Mapping[str, ml_collections.ConfigDict]
    pool: np.ndarray
    split: str
    eval_split: str

    @property
    def root(self) -> pathlib.Path:
        return pathlib.Path(self.trainable.runs_dir)

    @property
    def host(self) -> str:
        """The trained kind whose shard also scores the retrieval baselines (latent-NN uses the
        DMBN's encodings)."""
        return "dmbn" if "dmbn" in self.options.trained else self.options.trained[0]


def prepare(trainable: Trainable, dataset: Dataset, options: Options) -> Sweep:
    """The sweep of ``trainable.configs`` on subsets of ``dataset``, checked before any work."""
    split = options.split_or("test")
    configs = {k: trainable.configs[k] for k in options.trained}
    train_split = configs[options.trained[0]].data.train_split
    eval_splits = {c.data.eval_split for c in configs.values()}
    for s in (train_split, split, *eval_splits):
        if s not in dataset.splits:
            raise ValueError(f"{dataset.path} has no split {s!r}: {sorted(dataset.splits)}")
    if len(eval_splits) != 1:
        raise ValueError(f"the models' data.eval_split differ: {sorted(eval_splits)}")
    pool = np.asarray(dataset.split_indices(train_split))
    if max(options.sizes) > pool.size:
        raise ValueError(
            f"--sizes asks for {max(options.sizes)} training trajectories; split "
            f"{train_split!r} of {dataset.path} has {pool.size}"
        )
    return Sweep(trainable, dataset, options, configs, pool, split, eval_splits.pop())


def fingerprint(sweep: Sweep) -> str:
    """The hash of the sweep's configs, data and evaluation (sweep_shards.fingerprint): shard
    files of another sweep in the same folder are refused."""
    o = sweep.options
    return sweep_shards.fingerprint(
        sweep.configs,
        sweep.dataset,
        split=sweep.split,
        max_episodes=o.max_episodes,
        chunk_episodes=o.chunk_episodes,
        retrieval=list(o.retrieval),
    )


def study_shards(sweep: Sweep) -> list[Shard]:
    """One shard per (seed, size, trained kind), seed-major then size: it trains its run, scores
    it (and, for the host kind, the retrieval baselines over the same trajectories)."""
    key = fingerprint(sweep)
    out = []
    for seed in sweep.options.seeds:
        for n in sorted(sweep.options.sizes):
            for kind in sweep.options.trained:
                spec = {"kind": kind, "n_train": int(n), "seed": int(seed), "config": key}
                out.append(Shard(f"{kind}-n{n}-s{seed}", spec))
    return out


class Worker:
    """Runs one shard (``__call__`` -> {"rows": {kind: rows}}); evaluation sets are loaded once
    per process and model kind."""

    def __init__(self, sweep: Sweep):
        self.sweep = sweep
        self._eval_sets: dict = {}
        self._first: dict = {}

    def __call__(self, shard: Shard) -> dict:
        sw, o = self.sweep, self.sweep.options
        kind, n, seed = shard.spec["kind"], int(shard.spec["n_train"]), int(shard.spec["seed"])
        actions = [sw.dataset.actions[int(i)] for i in sw.pool]
        order = sw.pool[subset_order(actions, seed)]
        tag = f"n{n}_s{seed}"
        subset = _subset(sw.dataset, sw.root / "data" / tag, order[:n], sw.eval_split)
        config = sw.configs[kind].copy_and_resolve_references()
        config.data.source = str(subset.path)
        config.train.seed = seed
        model = sw.trainable.train(config, sw.root / kind / tag)
        models = [(kind, model)]
        if kind == sw.host:  # retrieval over the same n trajectories
            dmbn = model if kind == "dmbn" else None
            baselines = retrieval_models(subset, "train", model, o.retrieval, dmbn)
            models += [(b.kind, b) for b in baselines]
        return {"rows": {k: self.score(m, n, seed) for k, m in models}}

    def score(self, model, n: int, seed: int) -> list[dict]:
        sw = self.sweep
        if model.kind not in self._eval_sets:
            # DMBN's conditioning rule for every model: the same steps for all.
            rule = sw.configs[sw.options.trained[0]].eval
            self._eval_sets[model.kind] = load_eval_set(
                sw.dataset, sw.split, model.specs, rule, sw.options.max_episodes
            )
            self._first[model.kind] = model
            check_same_shapes(list(self._first.values()))
        ev = self._eval_sets[model.kind]
        rows = []
        for cname, availability in CONDITIONS.items():
            err = trajectory_errors(model, ev, availability, sw.options.chunk_episodes)
            for key in sorted(err.steps):
                target, metric = key.split("/")
                rows.append(
                    {
                        "model": model.label,
                        "n_train": n,
                        "seed": seed,
                        "condition": cname,
                        "target": target,
                        "metric": metric,
                        "value": float(err.per_episode(key).mean()),
                        "episodes": ev.num_episodes,
                    }
                )
        return rows


def _subset(dataset, path: pathlib.Path, train: np.ndarray, eval_split: str):
    """write_subset, waiting while another process (a shard of the other kind) writes it."""
    while True:
        try:
            with locks.locked(path, "dataset"):
                return write_subset(dataset, path, train, eval_split, lock=False)
        except locks.WorkdirInUseError:
            time.sleep(1.0)


def compose(
    sweep: Sweep, results: Mapping[str, Mapping], out: ResultsDir, missing: Sequence[str] = ()
) -> str:
    """The sweep's tables, figure and info from shard results (name -> a shard file's result),
    in the one-process order (seed, size, trained kinds then retrieval); returns the summary
    Markdown."""
    by_unit: dict = {}
    for result in results.values():
        for kind, rows in result["rows"].items():
            if rows:
                by_unit.setdefault((rows[0]["seed"], rows[0]["n_train"]), {})[kind] = rows
    if not by_unit:
        raise ValueError("no finished shard with rows to merge")
    o = sweep.options
    runs = [
        row
        for seed in o.seeds
        for n in sorted(o.sizes)
        for kind in (*o.trained, *o.retrieval)
        for row in by_unit.get((seed, n), {}).get(kind, ())
    ]
    summary = summarize(runs)
    out.write_table("runs", runs)
    md = out.write_table("summary", summary, md_rows=pivot(summary, o))
    out.save_figure(figure(summary), "missing_modality")
    out.write_json(
        "info.json",
        {
            "experiment": "5.2 missing-modality prediction vs training-set size",
            "dataset": str(sweep.dataset.path),
            "split": sweep.split,
            "sizes": list(o.sizes),
            "seeds": list(o.seeds),
            "runs_dir": str(sweep.root),
            "shards_missing": list(missing),
        },
    )
    return md


def run_shards(sweep: Sweep, index: int = 0, count: int = 1) -> dict[str, str]:
    """Run the index-th of count parts of the sweep's shards (files under <runs_dir>/shards)."""
    return sweep_shards.run_part(sweep.root, study_shards(sweep), Worker(sweep), index, count)


def merge(sweep: Sweep, out: ResultsDir) -> tuple[str, list[str]]:
    """(summary Markdown, names of the missing shards) from the finished shard files."""
    return sweep_shards.merge(
        sweep.root,
        study_shards(sweep),
        lambda results, missing: compose(sweep, results, out, missing),
    )


def summarize(runs: list[dict]) -> list[dict]:
    """Mean and std over seeds per (panel, model, n_train), for every metric of the panels."""
    out = []
    for title, target, cname, _ in PANELS:
        for model in sorted({r["model"] for r in runs}):
            for metric in sorted({r["metric"] for r in runs if r["target"] == target}):
                for n in sorted({r["n_train"] for r in runs}):
                    values = [
                        r["value"]
                        for r in runs
                        if (r["model"], r["n_train"], r["condition"], r["target"], r["metric"])
                        == (model, n, cname, target, metric)
                    ]
                    if not values:
                        continue
                    mean, std = metrics.mean_and_spread(values)
                    out.append(
                        {
                            "panel": title,
                            "model": model,
                            "n_train": n,
                            "target": target,
                            "condition": cname,
                            "metric": metric,
                            "mean": mean,
                            "std": std,
                            "seeds": len(values),
                        }
                    )
    return out


def pivot(summary: list[dict], options: Options, metric: str = "mse") -> list[dict]:
    """Markdown view: one row per training-set size, one 'mean ± std' column per panel+model,
    and per panel DMBN's mean over the best retrieval mean ('0.4x' wins, '3.5x' loses by
    that factor) where both were run."""
    retrieval = {LABELS[k] for k in RETRIEVAL_KINDS}
    rows = []
    for n in sorted(options.sizes):
        row: dict = {"n_train": n}
        at_n = [r for r in summary if r["n_train"] == n and r["metric"] == metric]
        for r in at_n:
            row[f"{r['panel'][:3]} {r['model']}"] = plus_minus(r["mean"], r["std"])
        for title, *_ in PANELS:
            means = {r["model"]: r["mean"] for r in at_n if r["panel"] == title}
            best = min((means[m] for m in retrieval if m in means), default=None)
            if "DMBN" in means and best:
                row[f"{title[:3]} DMBN / best retrieval"] = f"{means['DMBN'] / best:.2g}x"
        rows.append(row)
    return rows


def figure(summary: list[dict], metric: str = "mse"):
    curves = {}
    for title, _, _, _ in PANELS:
        for model in sorted({r["model"] for r in summary}):
            rs = sorted(
                (
                    r
                    for r in summary
                    if (r["panel"], r["model"], r["metric"]) == (title, model, metric)
                ),
                key=lambda r: r["n_train"],
            )
            if rs:
                curves[(title, model)] = tuple(
                    np.array([r[k] for r in rs]) for k in ("n_train", "mean", "std")
                )
    panels = [
        (title, target, "image" if target == "image" else "vector")
        for title, target, _, _ in PANELS
    ]
    return missing_modality_figure(panels, curves, metric)
