"""Paper section 5.1: long-term prediction from vision only.

DMBN observes ONE image, the one just before contact (w_image = 1, w_joint = 0, p = 1/M), and
predicts every frame and every joint vector of the episode in one query. Outputs under
``<workdir>/results/long_term/``: ``errors.csv/.md`` (whole-episode errors over the split, per
action and overall, for DMBN and the pixel-NN / latent-NN retrieval baselines over the run's
training split, with the episodes in which each beats pixel-NN), one figure per shown episode
(observed image, predicted and true frames, predicted and true joint curves) and ``info.json``.

As shards (dmbn_jax/io/shards.py; dmbn_jax/analysis/sweep_shards.py): the study trains one
DMBN, so it is one shard, which trains or restores the run and scores it and the retrieval
baselines; its file also holds the drawn frames, so the merge needs neither the run nor a model.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import pathlib
from collections.abc import Callable, Mapping, Sequence

import ml_collections
import numpy as np

from dmbn_jax.analysis import sweep_shards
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
from dmbn_jax.io import shards
from dmbn_jax.io.shards import Shard
from dmbn_jax.model.modalities import modality_specs_from_config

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


@dataclasses.dataclass(frozen=True)
class Plan:
    """A checked 5.1 study: the DMBN run's config, ``get('dmbn') -> Model`` (the given run, or
    one trained now), the data, options, evaluated split and the positions drawn; shard files
    under ``root/shards``."""

    config: ml_collections.ConfigDict
    get: Callable[[str], Model]
    dataset: Dataset
    options: Options
    split: str
    shown: tuple[int, ...]
    root: pathlib.Path
    checkpoint: str = "best"


def prepare(
    config: ml_collections.ConfigDict,
    get: Callable[[str], Model],
    dataset: Dataset,
    options: Options,
    root: str | os.PathLike,
    checkpoint: str = "best",
) -> Plan:
    """The study of the DMBN run of ``config``, checked before any training."""
    split = options.split_or(SPLIT)
    specs = modality_specs_from_config(config.model)
    for needed in ("image", "joint"):
        if needed not in specs:
            raise ValueError(f"the model has no '{needed}' modality: {list(specs)}")
    for s in (split, config.data.train_split):
        if s not in dataset.splits:
            raise ValueError(f"{dataset.path} has no split {s!r}: {sorted(dataset.splits)}")
    indices = list(dataset.split_indices(split))
    if options.max_episodes > 0:
        indices = indices[: options.max_episodes]
    shown = list(options.episodes) or first_of_each_action([dataset.actions[i] for i in indices])
    bad = [e for e in shown if e >= len(indices)]
    if bad:
        raise ValueError(f"--episodes {bad} outside the {len(indices)} episodes of {split}")
    return Plan(config, get, dataset, options, split, tuple(shown), pathlib.Path(root), checkpoint)


def study_shards(plan: Plan) -> list[Shard]:
    """One shard: the study trains one DMBN (its shard scores the retrieval baselines too). The
    episodes drawn and their frames are in its name, not its hash: a rerun asking for other
    figures runs a new shard on the same run (restored, not trained again)."""
    o = plan.options
    key = sweep_shards.fingerprint(
        {"dmbn": plan.config},
        plan.dataset,
        split=plan.split,
        max_episodes=o.max_episodes,
        chunk_episodes=o.chunk_episodes,
        checkpoint=plan.checkpoint,
    )
    shown = list(plan.shown)
    name = f"dmbn-e{'.'.join(map(str, shown))}-f{o.num_frames}"
    spec = {"kind": "dmbn", "episodes": shown, "num_frames": o.num_frames, "config": key}
    return [Shard(name, spec)]


def score(plan: Plan, shard: Shard) -> dict:
    """The shard's result: the table's rows (DMBN, then retrieval beside it), the conditioning
    steps and the predictions the figures draw (exact, at the frames shown)."""
    model = plan.get(shard.spec["kind"])
    o = plan.options
    ev = load_eval_set(plan.dataset, plan.split, model.specs, model.config.eval, o.max_episodes)
    shown = list(plan.shown)
    errors = trajectory_errors(model, ev, IMAGE_ONLY, o.chunk_episodes, keep=shown)
    keys = sorted(errors.steps)
    # Retrieval over the run's training split: the baseline rows beside DMBN.
    baselines = retrieval_models(plan.dataset, model.config.data.train_split, model)
    base_errors = {
        b.label: trajectory_errors(b, ev, IMAGE_ONLY, o.chunk_episodes) for b in baselines
    }
    pixel = base_errors.get("pixel-NN")
    rows, md_rows = [], []
    for label, err in [(model.label, errors), *base_errors.items()]:
        ref = None if label == "pixel-NN" else pixel
        r, m = summary_rows(err, keys, {"model": label, "condition": "image only"}, ref)
        rows += r
        md_rows += m
    lengths = np.asarray(ev.data.lengths)
    figures = []
    for pos in shown:
        steps = frame_steps(int(lengths[pos]), o.num_frames)
        pred = errors.kept[pos]
        figures.append(
            {
                "position": pos,
                "steps": steps,
                "frames": shards.pack_array(pred["image"][steps]),
                "joint": shards.pack_array(pred["joint"]),
            }
        )
    return {
        "rows": rows,
        "md_rows": md_rows,
        "episodes": ev.num_episodes,
        "conditioning_steps": ev.cond.tolist(),
        "figures": figures,
        "workdir": str(model.workdir),
    }


def compose(
    plan: Plan, results: Mapping[str, Mapping], out: ResultsDir, missing: Sequence[str] = ()
) -> str:
    """The table, figures and info from the shard's result; returns the Markdown table."""
    if not results:
        raise ValueError("no finished shard with rows to merge")
    (result,) = results.values()
    md_rows = result["md_rows"]
    columns = list(dict.fromkeys(k for r in md_rows for k in r))
    md_rows = [{c: r.get(c, "–") for c in columns} for r in md_rows]
    md = out.write_table("errors", result["rows"], md_rows=md_rows)
    specs = modality_specs_from_config(plan.config.model)
    # the true frames: the split's first episodes, up to the last one drawn
    first = max(plan.shown, default=0) + 1
    ev = load_eval_set(plan.dataset, plan.split, specs, plan.config.eval, first)
    for fig_data in result["figures"]:
        pos, steps = int(fig_data["position"]), list(fig_data["steps"])
        length, cond = int(ev.data.lengths[pos]), int(result["conditioning_steps"][pos])
        true_images = np.asarray(ev.data.arrays["image"][pos, :length])
        frames = shards.unpack_array(fig_data["frames"])
        pred_images = np.zeros((length, *frames.shape[1:]), frames.dtype)
        pred_images[steps] = frames
        fig = trajectory_figure(
            true_images,
            pred_images,
            cond,
            steps,
            np.asarray(ev.data.arrays["joint"][pos, :length]),
            shards.unpack_array(fig_data["joint"]),
            "joint",
            title=f"{ev.actions[pos]}: {plan.split} episode {int(ev.indices[pos])}",
        )
        out.save_figure(fig, f"episode_{int(ev.indices[pos]):04d}_{ev.actions[pos]}")
    out.write_json(
        "info.json",
        {
            "experiment": "5.1 long-term prediction from vision only",
            "model_workdir": result["workdir"],
            "dataset": str(plan.dataset.path),
            "split": plan.split,
            "episodes": result["episodes"],
            "conditioning_steps": result["conditioning_steps"],
            "shown_episodes": [int(ev.indices[p]) for p in plan.shown],
            "availability": IMAGE_ONLY,
            "units": "image: per pixel value, mse in [0,1] units, mae on 0-255; joint: rad",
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
    """(Markdown table, names of the missing shards) from the finished shard files."""
    return sweep_shards.merge(
        plan.root, study_shards(plan), lambda results, missing: compose(plan, results, out, missing)
    )
