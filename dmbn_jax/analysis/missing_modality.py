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

import numpy as np

from dmbn_jax.analysis import metrics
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


def write_subset(dataset, path: pathlib.Path, train: np.ndarray, eval_split: str):
    """A dataset with the source's episodes `train` (split 'train') and its `eval_split`.

    An existing one is reused if it holds exactly these episodes of this source, else an error.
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
    with DatasetWriter(path, source=f"subset of {dataset.path}", atomic=True) as writer:
        for i in wanted:
            ep = dataset.episode(i)
            arrays = {k: np.asarray(v) for k, v in ep.arrays.items()}
            info = {**ep.info, "subset_of": str(dataset.path), "source_index": i}
            writer.add(Episode(arrays, ep.action, ep.theta, info))
        n = len(train)
        writer.set_splits({"train": list(range(n)), eval_split: list(range(n, len(wanted)))})
    return load_dataset(path)


def run(trainable: Trainable, dataset: Dataset, options: Options, out: ResultsDir) -> str:
    """Train the sweep of ``trainable.configs`` on subsets of ``dataset`` (or reuse it),
    evaluate, write results to ``out``; returns the summary Markdown."""
    split = options.split_or("test")
    configs = {k: trainable.configs[k] for k in options.trained}
    train_split = configs[options.trained[0]].data.train_split
    eval_splits = {c.data.eval_split for c in configs.values()}
    for s in (train_split, split, *eval_splits):
        if s not in dataset.splits:
            raise ValueError(f"{dataset.path} has no split {s!r}: {sorted(dataset.splits)}")
    if len(eval_splits) != 1:
        raise ValueError(f"the models' data.eval_split differ: {sorted(eval_splits)}")
    eval_split = eval_splits.pop()
    pool = np.asarray(dataset.split_indices(train_split))
    if max(options.sizes) > pool.size:
        raise ValueError(
            f"--sizes asks for {max(options.sizes)} training trajectories; split "
            f"{train_split!r} of {dataset.path} has {pool.size}"
        )
    runs = _train_and_evaluate(trainable, options, dataset, configs, pool, split, eval_split)
    summary = summarize(runs)
    out.write_table("runs", runs)
    md = out.write_table("summary", summary, md_rows=pivot(summary, options))
    out.save_figure(figure(summary), "missing_modality")
    out.write_json(
        "info.json",
        {
            "experiment": "5.2 missing-modality prediction vs training-set size",
            "dataset": str(dataset.path),
            "split": split,
            "sizes": list(options.sizes),
            "seeds": list(options.seeds),
            "runs_dir": str(trainable.runs_dir),
        },
    )
    return md


def _train_and_evaluate(trainable, options, dataset, configs, pool, split, eval_split) -> list:
    actions = [dataset.actions[int(i)] for i in pool]
    eval_sets, first = {}, {}
    rows = []
    root = trainable.runs_dir
    for seed in options.seeds:
        order = pool[subset_order(actions, seed)]
        for n in sorted(options.sizes):
            tag = f"n{n}_s{seed}"
            subset = write_subset(dataset, root / "data" / tag, order[:n], eval_split)
            trained = {}
            for kind in options.trained:
                config = configs[kind].copy_and_resolve_references()
                config.data.source = str(subset.path)
                config.train.seed = int(seed)
                trained[kind] = trainable.train(config, root / kind / tag)
            # Retrieval over the same n trajectories (latent-NN: this DMBN's encodings).
            like = trained[options.trained[0]]
            baselines = retrieval_models(
                subset, "train", like, options.retrieval, trained.get("dmbn")
            )
            for kind, model in [*trained.items(), *((b.kind, b) for b in baselines)]:
                if kind not in eval_sets:
                    # DMBN's conditioning rule for every model: the same steps for all.
                    rule = configs[options.trained[0]].eval
                    eval_sets[kind] = load_eval_set(
                        dataset, split, model.specs, rule, options.max_episodes
                    )
                    first[kind] = model
                    check_same_shapes(list(first.values()))
                ev = eval_sets[kind]
                for cname, availability in CONDITIONS.items():
                    err = trajectory_errors(model, ev, availability, options.chunk_episodes)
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
    """Markdown view: one row per training-set size, one 'mean ± std' column per panel+model."""
    rows = []
    for n in sorted(options.sizes):
        row: dict = {"n_train": n}
        for r in summary:
            if r["n_train"] == n and r["metric"] == metric:
                row[f"{r['panel'][:3]} {r['model']}"] = plus_minus(r["mean"], r["std"])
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
