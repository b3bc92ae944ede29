"""Paper appendix D: t-SNE of the encodings of every state of all training trajectories.

Three maps (each its own t-SNE): the image encodings R^image_i, the joint encodings R^joint_i and
the blended representation R of both (w = 1, p = 1/2) of every state. Each trajectory is a path,
pushes green and grasps red, its first state a triangle and its last a star.
The table gives, per encoding, how often a state's nearest neighbours from OTHER trajectories
have the same action (in the encoding space itself, not in the 2-D map), and the blending ratio.
Outputs under ``<workdir>/results/tsne_all/``: ``tsne_all.png``, ``neighbours.csv/.md``,
``tsne_all.npz``, ``info.json``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from dmbn_jax.analysis import metrics
from dmbn_jax.analysis.eval_sets import EvalOptions, load_eval_set
from dmbn_jax.analysis.models import Model, encode_states
from dmbn_jax.analysis.results import ResultsDir
from dmbn_jax.analysis.tsne import tsne_2d
from dmbn_jax.data import Dataset
from dmbn_jax.figures.plots import trajectory_tsne_figure

NAME = "tsne_all"
SPLIT = "train"  # evaluated unless --split says otherwise


@dataclasses.dataclass(frozen=True)
class Options(EvalOptions):
    """EvalOptions (split default 'train') plus neighbours: k of the nearest-neighbour action
    agreement; max_states: states used by the blending ratio."""

    neighbours: int = 5
    max_states: int = 4000

    def __post_init__(self):
        super().__post_init__()
        if self.neighbours < 1:
            raise ValueError(f"--neighbours must be >= 1, got {self.neighbours}")


def run(model: Model, dataset: Dataset, options: Options, out: ResultsDir) -> str:
    """The map of a DMBN ``model``'s encodings of ``dataset``, written to ``out``; returns the
    Markdown table."""
    split = options.split_or(SPLIT)
    ev = load_eval_set(dataset, split, model.specs, model.config.eval, options.max_episodes)
    if ev.num_episodes < 2:
        raise ValueError(f"split {split!r} needs at least 2 trajectories for the map")
    enc = encode_states(model, ev.data)
    panels = {f"{n} encodings": z for n, z in enc.per_modality.items()}
    panels["blended (all modalities)"] = enc.blended
    labels = np.asarray(ev.actions)[enc.episode]
    ratio = (
        metrics.blending_ratio(
            enc.per_modality["image"],
            enc.per_modality["joint"],
            options.max_states,
            options.seed,
        )
        if {"image", "joint"} <= set(enc.per_modality)
        else float("nan")
    )
    rows, maps = [], {}
    k = min(options.neighbours, int(enc.episode.size - np.bincount(enc.episode).max()))
    for title, z in panels.items():
        maps[title] = tsne_2d(z, options.seed, options.tsne_perplexity, options.tsne_iters)
        agreement = metrics.knn_label_agreement(z, labels, k, groups=enc.episode)
        rows.append(
            {
                "encoding": title,
                "states": int(z.shape[0]),
                "trajectories": ev.num_episodes,
                f"same action among {k} nearest (other trajectories)": agreement,
            }
        )
    md = out.write_table("neighbours", rows)
    md += f"\nimage-joint blending ratio: {ratio:.4g}\n"
    out.write_text("blending_ratio.txt", f"{ratio!r}\n")
    out.save_figure(
        trajectory_tsne_figure(maps, enc.episode, enc.step, list(ev.actions)), "tsne_all"
    )
    out.save_arrays(
        "tsne_all",
        episode=enc.episode,
        step=enc.step,
        actions=np.asarray(ev.actions),
        dataset_index=ev.indices,
        **{title.split(" ")[0]: xy for title, xy in maps.items()},
    )
    out.write_json(
        "info.json",
        {
            "experiment": "appendix D: t-SNE of all training trajectories' encodings",
            "model_workdir": str(model.workdir),
            "dataset": str(dataset.path),
            "split": split,
            "episodes": ev.num_episodes,
            "states": int(enc.episode.size),
            "blending_ratio": ratio,
            "tsne": {
                "seed": options.seed,
                "perplexity": options.tsne_perplexity,
                "iterations": options.tsne_iters,
            },
        },
    )
    return md
