"""Paper section 5.4: the multimodal latent space during training.

DMBN is trained in stages up to each snapshot step (one run in ``<runs_dir>/dmbn``, by the
entry points' trainer: ``Trainable``, resumed from stage to stage); at each snapshot every
state of the chosen split's trajectories is encoded by each modality alone (R^image_i,
R^joint_i). One t-SNE map per snapshot shows image encodings blue and joint encodings red
(paper Fig. 7), and the blending ratio (mean distance
between the two encodings of the same state / mean distance between encodings of different
states; ``metrics.blending_ratio``) measures how far they have merged.

The snapshots are the paper's 0, 7k, 25k, 75k and 150k steps scaled to the run's
``train.steps`` (150k -> the last step), unless given explicitly. Encodings of finished
snapshots are kept in ``<runs_dir>/encodings/`` so a re-run does not retrain.
Outputs under ``<workdir>/results/latent/``: ``tsne.png``, ``ratio.png``, ``ratio.csv/.md``,
``tsne.npz`` (the 2-D maps), ``info.json``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import pathlib

import numpy as np

from dmbn_jax.analysis import metrics
from dmbn_jax.analysis.eval_sets import EvalOptions, EvalSet, load_eval_set
from dmbn_jax.analysis.models import Encodings, Model, Trainable, encode_states
from dmbn_jax.analysis.results import ResultsDir
from dmbn_jax.analysis.tsne import tsne_groups
from dmbn_jax.data import Dataset
from dmbn_jax.figures.plots import latent_snapshots_figure, ratio_figure
from dmbn_jax.training import checkpoint as ckpt_lib

NAME = "latent"
SPLIT = "train"  # evaluated unless --split says otherwise
RUNS = "latent"
PAPER_STEPS = (0, 7_000, 25_000, 75_000, 150_000)
PAPER_LENGTH = 150_000
PAIR = ("image", "joint")


@dataclasses.dataclass(frozen=True)
class Options(EvalOptions):
    """EvalOptions (split default 'train') plus snapshot_steps: explicit training steps
    (default: the paper's, scaled to the run); max_states: states used by the blending ratio
    (subsampled beyond, fixed seed)."""

    snapshot_steps: tuple[int, ...] = ()
    max_states: int = 4000

    def __post_init__(self):
        super().__post_init__()
        if any(s < 0 for s in self.snapshot_steps):
            raise ValueError(f"--snapshot_steps must be >= 0, got {self.snapshot_steps}")
        if self.max_states < 2:
            raise ValueError(f"--max_states must be >= 2, got {self.max_states}")


def snapshot_steps(total: int, explicit: tuple[int, ...] = ()) -> list[int]:
    """Sorted distinct snapshot steps: `explicit`, else PAPER_STEPS * total / 150k (rounded)."""
    if explicit:
        return sorted(set(int(s) for s in explicit))
    if total < 0:
        raise ValueError(f"the run's length must be >= 0, got {total}")
    return sorted({int(round(s * total / PAPER_LENGTH)) for s in PAPER_STEPS})


def _fingerprint(config, ev: EvalSet) -> str:
    """What a cached snapshot depends on: the run's config (but its length) and the states."""
    cfg = json.loads(config.to_json())
    cfg["train"].pop("steps", None)
    blob = json.dumps(
        [cfg, ev.indices.tolist(), np.asarray(ev.data.lengths).tolist()], sort_keys=True
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _save_encodings(path: pathlib.Path, enc: Encodings, fingerprint: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        np.savez(
            f,
            fingerprint=fingerprint,
            blended=enc.blended,
            episode=enc.episode,
            step=enc.step,
            t=enc.t,
            **{f"z_{k}": v for k, v in enc.per_modality.items()},
        )
    os.replace(tmp, path)


def _load_encodings(path: pathlib.Path, fingerprint: str) -> Encodings:
    with np.load(path) as f:
        if str(f["fingerprint"]) != fingerprint:
            raise ValueError(
                f"{path} was computed for another config or dataset; remove {path.parent} (and "
                f"its run) or use another --workdir"
            )
        per = {k[2:]: f[k] for k in f.files if k.startswith("z_")}
        return Encodings(per, f["blended"], f["episode"], f["step"], f["t"])


def train_snapshots(trainable: Trainable, options: Options, dataset: Dataset, ev_split: str):
    """Encodings at every snapshot step: {step: Encodings}, the run's config, the EvalSet.

    trainable.train(config, workdir) must return the model at the end of the run (its last
    state, not its best checkpoint)."""
    config = trainable.configs["dmbn"].copy_and_resolve_references()
    steps = snapshot_steps(int(config.train.steps), options.snapshot_steps)
    config.train.keep_checkpoints = max(int(config.train.keep_checkpoints), len(steps))
    ev = load_eval_set(
        dataset, ev_split, Model("dmbn", config, None).specs, config.eval, options.max_episodes
    )
    run_dir = trainable.runs_dir / "dmbn"
    cache = trainable.runs_dir / "encodings"
    cache.mkdir(parents=True, exist_ok=True)
    fingerprint = _fingerprint(config, ev)
    out = {}
    for step in steps:
        path = cache / f"step_{step:09d}.npz"
        if path.exists():
            out[step] = _load_encodings(path, fingerprint)
            continue
        if ckpt_lib.has_checkpoint(run_dir):
            checkpointer = ckpt_lib.Checkpointer(run_dir, keep=int(config.train.keep_checkpoints))
            latest = checkpointer.latest_step()
            checkpointer.close()
            if latest is not None and latest > step:
                raise ValueError(
                    f"{run_dir} is already at step {latest} > snapshot {step} whose encodings "
                    f"are missing from {cache}; remove {trainable.runs_dir} to redo the run"
                )
        config.train.steps = int(step)
        model = trainable.train(config, run_dir)
        out[step] = encode_states(model, ev.data)
        _save_encodings(path, out[step], fingerprint)
    return out, config, ev


def run(trainable: Trainable, dataset: Dataset, options: Options, out: ResultsDir) -> str:
    """Train ``trainable.configs['dmbn']`` on ``dataset`` in stages, map its encodings, write
    to ``out``; returns the Markdown table."""
    split = options.split_or(SPLIT)
    snapshots, config, ev = train_snapshots(trainable, options, dataset, split)
    for name in PAIR:
        if name not in next(iter(snapshots.values())).per_modality:
            raise ValueError(f"the model has no '{name}' modality")
    rows, maps, ratios = [], [], []
    arrays = {}
    for step, enc in snapshots.items():
        za, zb = (enc.per_modality[n] for n in PAIR)
        same, different = metrics.blending_distances(*_subsample(za, zb, options, options.seed))
        ratio = same / different
        groups = tsne_groups(
            {n: enc.per_modality[n] for n in PAIR},
            options.seed,
            options.tsne_perplexity,
            options.tsne_iters,
        )
        rows.append(
            {
                "step": step,
                "states": int(za.shape[0]),
                "same_state_distance": same,
                "different_state_distance": different,
                "blending_ratio": ratio,
            }
        )
        maps.append((step, groups))
        ratios.append(ratio)
        for n, xy in groups.items():
            arrays[f"step{step}_{n}"] = xy
    md = out.write_table("ratio", rows)
    out.save_figure(latent_snapshots_figure(maps, ratios), "tsne")
    out.save_figure(ratio_figure([r["step"] for r in rows], ratios), "ratio")
    enc0 = next(iter(snapshots.values()))
    out.save_arrays("tsne", episode=enc0.episode, step=enc0.step, **arrays)
    out.write_json(
        "info.json",
        {
            "experiment": "5.4 latent space during training",
            "run": str(trainable.runs_dir / "dmbn"),
            "dataset": str(dataset.path),
            "split": split,
            "episodes": ev.num_episodes,
            "snapshot_steps": list(snapshots),
            "run_length": int(config.train.steps),
            "tsne": {
                "seed": options.seed,
                "perplexity": options.tsne_perplexity,
                "iterations": options.tsne_iters,
            },
        },
    )
    return md


def _subsample(za: np.ndarray, zb: np.ndarray, options: Options, seed: int):
    if za.shape[0] <= options.max_states:
        return za, zb
    keep = np.random.default_rng(seed).choice(za.shape[0], options.max_states, replace=False)
    return za[keep], zb[keep]
