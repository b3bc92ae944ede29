"""Evaluation sets (a split's trajectories + conditioning steps), per-step prediction errors,
and the options every experiment shares.

The conditioning step is the training code's rule (``dmbn_jax.training.evaluate.
conditioning_step``: the step before the object starts to move, read from the run's
``config.eval``); trajectories are loaded by ``dmbn_jax.training.evaluate.load_eval_split`` at
the model's image size. Errors use ``dmbn_jax.analysis.metrics`` (see its units).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import ml_collections
import numpy as np

from dmbn_jax.analysis import metrics
from dmbn_jax.analysis.models import Model, predict_trajectories
from dmbn_jax.model.modalities import ModalitySpec
from dmbn_jax.training.evaluate import load_eval_split
from dmbn_jax.training.types import TrajectoryData

# Conditioning sets by name -> availability per modality (missing names: 0).
IMAGE_ONLY = {"image": 1.0}
JOINT_ONLY = {"joint": 1.0}


@dataclasses.dataclass(frozen=True)
class EvalOptions:
    """Options every experiment takes (each experiment's ``Options`` extends it).

    split: the split evaluated (None: the experiment's default); max_episodes: the first N of
    it (0 = all); chunk_episodes: episodes per prediction call; seed: of t-SNE and of any
    subsampling; tsne_perplexity, tsne_iters: t-SNE settings.
    """

    split: str | None = None
    max_episodes: int = 0
    chunk_episodes: int = 4
    seed: int = 0
    tsne_perplexity: float = 30.0
    tsne_iters: int = 1000

    def __post_init__(self):
        if self.max_episodes < 0 or self.chunk_episodes < 1:
            raise ValueError("--max_episodes must be >= 0 and --chunk_episodes >= 1")
        if self.tsne_iters < 250 or self.tsne_perplexity <= 0:
            raise ValueError("--tsne_iters must be >= 250 and --tsne_perplexity > 0")

    def split_or(self, default: str) -> str:
        return self.split or default


def check_same_shapes(models: Sequence[Model]) -> None:
    """Models compared on one evaluation set must agree on their modalities' shapes."""
    shapes = [{n: s.shape for n, s in m.specs.items()} for m in models]
    if any(s != shapes[0] for s in shapes[1:]):
        raise ValueError(
            "the models differ in modalities or image size, so their errors are not comparable: "
            + "; ".join(f"{m.label}: {s}" for m, s in zip(models, shapes, strict=True))
        )


@dataclasses.dataclass(frozen=True)
class EvalSet:
    """Trajectories of one split. data: numpy TrajectoryData [N, Tmax, ...] (stored units, model
    image size); cond: int32 [N] conditioning steps; actions: N labels; indices: int64 [N]
    episode indices in the dataset."""

    data: TrajectoryData
    cond: np.ndarray
    actions: tuple[str, ...]
    indices: np.ndarray
    split: str

    @property
    def num_episodes(self) -> int:
        return int(self.cond.shape[0])

    @property
    def mask(self) -> np.ndarray:
        """bool [N, Tmax]: valid steps."""
        lengths = np.asarray(self.data.lengths)
        return np.arange(self.data.t.shape[1])[None, :] < lengths[:, None]

    def take(self, positions: Sequence[int] | np.ndarray) -> EvalSet:
        """The episodes at `positions` (0..N-1), in that order."""
        idx = np.asarray(positions, np.int64).reshape(-1)
        if idx.size and (idx.min() < 0 or idx.max() >= self.num_episodes):
            raise IndexError(f"positions {idx.tolist()} outside [0, {self.num_episodes})")
        data = TrajectoryData(
            arrays={k: np.asarray(v)[idx] for k, v in self.data.arrays.items()},
            t=np.asarray(self.data.t)[idx],
            lengths=np.asarray(self.data.lengths)[idx],
        )
        return EvalSet(
            data, self.cond[idx], tuple(self.actions[i] for i in idx), self.indices[idx], self.split
        )


def load_eval_set(
    dataset,
    split: str,
    specs: Mapping[str, ModalitySpec],
    eval_config: ml_collections.ConfigDict,
    max_episodes: int = 0,
) -> EvalSet:
    """Trajectories of `split` with their conditioning steps (rule from `eval_config`)."""
    if split not in dataset.splits:
        raise ValueError(f"{dataset.path} has no split {split!r}; splits: {sorted(dataset.splits)}")
    data, cond = load_eval_split(dataset, split, specs, eval_config, max_episodes)
    indices = np.asarray(dataset.split_indices(split))
    if max_episodes > 0:
        indices = indices[:max_episodes]
    actions = tuple(dataset.actions[int(i)] for i in indices)
    return EvalSet(data, cond, actions, indices.astype(np.int64), split)


@dataclasses.dataclass(frozen=True)
class TrajectoryErrors:
    """Per-step errors of whole-trajectory predictions of an EvalSet.

    steps: '<modality>/<metric>' -> [N, Tmax] (metrics per modality kind, see metrics.py);
    mask, cond, actions as in the EvalSet; kept: position -> name -> prediction [T_i, ...] for
    the episodes asked for.
    """

    steps: dict[str, np.ndarray]
    mask: np.ndarray
    cond: np.ndarray
    actions: tuple[str, ...]
    kept: dict[int, dict[str, np.ndarray]]

    def per_episode(self, key: str) -> np.ndarray:
        """[N]: each episode's mean over its valid steps."""
        return metrics.episode_means(self.steps[key], self.mask)

    def mean(self, key: str, action: str | None = None) -> tuple[float, float, int]:
        """(mean, std over episodes, number of episodes), optionally of one action only."""
        values = self.per_episode(key)
        if action is not None:
            values = values[np.asarray(self.actions) == action]
        if values.size == 0:
            return float("nan"), float("nan"), 0
        mean, std = metrics.mean_and_spread(values)
        return mean, std, int(values.size)


def trajectory_errors(
    model: Model,
    ev: EvalSet,
    availability: Mapping[str, float],
    chunk_episodes: int = 4,
    keep: Sequence[int] = (),
) -> TrajectoryErrors:
    """Predict every episode of `ev` from its conditioning step and measure every step.

    Episodes go through the model in chunks of a fixed size (the last padded by repetition) so
    one compiled call serves the whole set; predictions are kept only for `keep` positions.
    """
    if chunk_episodes < 1:
        raise ValueError(f"chunk_episodes must be >= 1, got {chunk_episodes}")
    specs = model.specs
    missing = sorted(set(specs) - set(ev.data.arrays))
    if missing:
        raise ValueError(f"evaluation data lack the model's modalities {missing}")
    n, tmax = ev.num_episodes, ev.data.t.shape[1]
    size = min(chunk_episodes, n)
    steps: dict[str, np.ndarray] = {}
    kept: dict[int, dict[str, np.ndarray]] = {}
    lengths = np.asarray(ev.data.lengths)
    for start in range(0, n, size):
        pos = np.arange(start, start + size)
        valid = pos < n
        pos = np.where(valid, pos, n - 1)
        part = ev.take(pos)
        pred = predict_trajectories(model, part.data, part.cond, availability)
        for name, spec in specs.items():
            step_ndim = len(spec.shape)
            errs = metrics.step_errors(spec.kind, pred[name], part.data.arrays[name], step_ndim)
            for metric, values in errs.items():
                key = f"{name}/{metric}"
                if key not in steps:
                    steps[key] = np.zeros((n, tmax))
                steps[key][pos[valid]] = values[valid]
        for j in np.flatnonzero(valid):
            p = int(pos[j])
            if p in keep:
                kept[p] = {k: np.asarray(v[j, : lengths[p]]) for k, v in pred.items()}
    return TrajectoryErrors(steps, ev.mask, ev.cond, ev.actions, kept)


def first_of_each_action(actions: Sequence[str], limit: int = 2) -> list[int]:
    """Positions of the first episode of each action (sorted action names), at most `limit`."""
    seen: dict[str, int] = {}
    for i, a in enumerate(actions):
        seen.setdefault(a, i)
    return [seen[a] for a in sorted(seen)][:limit]


def plus_minus(mean: float, std: float) -> str:
    """'mean ± std' with 4 significant digits (Markdown cells)."""
    return f"{mean:.4g} ± {std:.4g}"


def summary_rows(
    errors: TrajectoryErrors,
    keys: Sequence[str],
    extra: Mapping[str, object] | None = None,
    reference: TrajectoryErrors | None = None,
    reference_label: str = "pixel-NN",
) -> tuple[list[dict], list[dict]]:
    """Episode-mean errors per action group ('all', then each action).

    Returns (csv rows with '<key>' and '<key>_std' columns, markdown rows with 'mean ± std').
    reference: errors of a baseline on the same episodes; adds, per key, in how many episodes
    of the group ``errors`` is below it ('<key>_wins'; Markdown '<key> < <label>': 'k/N').
    """
    extra = dict(extra or {})
    rows, md = [], []
    for group in ("all", *sorted(set(errors.actions))):
        action = None if group == "all" else group
        row = {**extra, "action": group}
        md_row = dict(row)
        for key in keys:
            mean, std, count = errors.mean(key, action)
            row["episodes"] = md_row["episodes"] = count
            col = key.replace("/", "_")
            row[col], row[f"{col}_std"] = mean, std
            md_row[col] = plus_minus(mean, std)
            if reference is not None:
                keep = (
                    np.ones(len(errors.actions), bool)
                    if action is None
                    else (np.asarray(errors.actions) == action)
                )
                wins = int(np.sum((errors.per_episode(key) < reference.per_episode(key))[keep]))
                row[f"{col}_wins"] = wins
                md_row[f"{col} < {reference_label}"] = f"{wins}/{count}"
        rows.append(row)
        md.append(md_row)
    return rows, md
