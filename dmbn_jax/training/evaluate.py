"""Whole-trajectory evaluation as in the paper: condition on ONE observation at the step just
before contact, predict every step of the trajectory, compare with the truth.

Conditioning sets: each modality alone (w one-hot, e.g. image only = (1, 0)) and all together
(w = 1); p = 1/M. Errors: images MSE per pixel value in [0, 1]; vectors MSE per value in raw
units (scale undone). Each episode's error is the mean over its valid steps; the reported
error is the mean over episodes. ``loss`` is the mean over conditioning sets of the
loss-weighted whole-trajectory NLL (model units), the metric used to keep the best checkpoint.

`conditioning_step` is the one place the "step before contact" rule lives; experiments reuse it
(`eval_conditioning_steps` applies it to padded episodes per config.eval, `load_eval_split`
loads a split with its conditioning steps).

Shared by the trainers: each brings its jitted ``eval_chunk`` (params, episodes, cond) ->
per-episode metrics (DMBN: training/dmbn/eval_program.py; the MVAE: training/mvae/trainer.py) and
`evaluate_trajectories` averages them; 'loss' is the mean of the '<cond>/<loss_key>' metrics.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from dmbn_jax.model.modalities import ModalitySpec, from_model_units, to_model_units
from dmbn_jax.training.config_checks import require
from dmbn_jax.training.input_pipeline import load_trajectories
from dmbn_jax.training.types import TrajectoryData

ALL = "all"
CONDITION_RULES = ("auto", "contact", "object_motion", "fraction")


def _onset(signal: np.ndarray, threshold: float) -> int | None:
    """First step whose value is more than threshold from step 0 (L2 over the last axis)."""
    x = np.asarray(signal, np.float64)
    x = x.reshape(x.shape[0], -1)
    moved = np.linalg.norm(x - x[0], axis=-1) > threshold
    return int(np.argmax(moved)) if moved.any() else None


def conditioning_step(
    length: int,
    object_pos: np.ndarray | None = None,
    hand_opening: np.ndarray | None = None,
    *,
    rule: str = "auto",
    fraction: float = 0.5,
    threshold: float = 0.005,
    hand_threshold: float = 0.005,
) -> int:
    """The step just before the robot interacts with the object, in 0..length-1.

    rule 'contact': the earliest onset, minus 1, of (a) the object moving more than
    ``threshold`` (m) from its initial position (object_pos [>= length, 3]) and (b) the hand
    starting to close, i.e. the hand-opening value moving more than ``hand_threshold`` from its
    initial value (hand_opening [>= length]). (b) matters for grasps: the hand closes on the
    object well before it lifts (published data: 12-17 steps earlier); pushes never close it.
    'object_motion': (a) only. 'fraction': round(fraction * (length - 1)).
    'auto': 'contact' with the signals given, 'fraction' when there are none. A signal that
    never changes falls back to the fraction rule.
    """
    if length < 1:
        raise ValueError(f"length must be >= 1, got {length}")
    if rule == "auto":
        rule = "fraction" if object_pos is None and hand_opening is None else "contact"
    if rule == "fraction":
        return int(round(float(fraction) * (length - 1)))
    if rule not in ("contact", "object_motion"):
        raise ValueError(f"unknown conditioning rule {rule!r}")
    if object_pos is None and (rule == "object_motion" or hand_opening is None):
        raise ValueError(f"rule {rule!r} needs object positions")
    onsets = []
    if object_pos is not None:
        onsets.append(_onset(np.asarray(object_pos)[:length], threshold))
    if rule == "contact" and hand_opening is not None:
        onsets.append(_onset(np.asarray(hand_opening)[:length], hand_threshold))
    onsets = [o for o in onsets if o is not None]
    if not onsets:
        return conditioning_step(length, rule="fraction", fraction=fraction)
    return max(min(onsets) - 1, 0)


def conditioning_steps(
    lengths: np.ndarray,
    object_pos: np.ndarray | None = None,
    hand_opening: np.ndarray | None = None,
    **rule_kwargs,
) -> np.ndarray:
    """int32 [N]: ``conditioning_step`` per episode. object_pos [N, Tmax, 3], hand_opening
    [N, Tmax] (or None); rule_kwargs: rule, fraction, threshold, hand_threshold."""
    return np.array(
        [
            conditioning_step(
                int(n),
                None if object_pos is None else object_pos[i],
                None if hand_opening is None else hand_opening[i],
                **rule_kwargs,
            )
            for i, n in enumerate(np.asarray(lengths))
        ],
        np.int32,
    )


def default_eval_config(chunk_episodes: int) -> ml_collections.ConfigDict:
    """``config.eval`` shared by the DMBN and MVAE configs, so both are judged alike.

    Conditioning step ("just before contact"): 'auto' = the earliest of object motion and hand
    closing, minus 1; 'fraction' where neither exists (see `conditioning_step`).
    """
    c = ml_collections.ConfigDict()
    c.condition_rule = "auto"
    c.condition_fraction = 0.5
    c.motion_threshold = 0.005  # metres the object must move
    c.hand_modality = "joint"  # hand opening = joint[..., 6] ('' / -1: unused)
    c.hand_index = 6
    c.hand_threshold = 0.005
    c.chunk_episodes = chunk_episodes  # episodes per evaluation call (all their steps at once)
    c.max_episodes = 0  # 0 = the whole evaluation split
    c.best_metric = "loss"
    c.at_start = True
    return c


def eval_conditioning_steps(
    eval_config, data: TrajectoryData, extras: Mapping[str, np.ndarray]
) -> np.ndarray:
    """Conditioning steps per ``config.eval`` for padded episodes (data + extras such as
    'object_pos'); the hand-opening signal is ``data.arrays[hand_modality][..., hand_index]``
    (hand_index < 0: not used)."""
    hand = None
    name, index = eval_config.get("hand_modality", ""), int(eval_config.get("hand_index", -1))
    if index >= 0 and name in data.arrays:
        hand = np.asarray(data.arrays[name])[..., index]
    return conditioning_steps(
        np.asarray(data.lengths),
        extras.get("object_pos"),
        hand,
        rule=eval_config.condition_rule,
        fraction=float(eval_config.condition_fraction),
        threshold=float(eval_config.motion_threshold),
        hand_threshold=float(eval_config.get("hand_threshold", 0.005)),
    )


def condition_sets(names: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Conditioning name -> availability w [M]: each modality alone, then all."""
    m = len(names)
    sets = {name: np.eye(m, dtype=np.float32)[i] for i, name in enumerate(names)}
    if m > 1:
        sets[ALL] = np.ones(m, np.float32)
    return sets


def squared_error(spec: ModalitySpec, name: str, mean: jax.Array, raw: jax.Array) -> jax.Array:
    """Per-step MSE [E, T]: images in [0, 1] units, vectors in raw units."""
    if spec.kind == "image":
        err = jnp.square(mean - to_model_units(name, spec, raw))
    else:
        err = jnp.square(from_model_units(name, spec, mean) - raw.astype(jnp.float32))
    return jnp.mean(err.reshape(*err.shape[:2], -1), axis=-1)


def _valid_mean(x: np.ndarray, lengths: np.ndarray, scale: float) -> np.ndarray:
    """Mean over episodes and valid steps of x [N, Tmax, *shape] (float64, one episode at a
    time so uint8 images are never converted all at once), divided by ``scale``."""
    total = np.zeros(x.shape[2:], np.float64)
    for i, n in enumerate(np.asarray(lengths)):
        total += np.asarray(x[i, :n], np.float64).sum(axis=0)
    return total / (scale * max(int(np.sum(lengths)), 1))


def constant_prediction_errors(
    train: TrajectoryData, data: TrajectoryData, specs: Mapping[str, ModalitySpec]
) -> dict[str, float]:
    """'<cond>/<modality>_mse' -> the error (as ``evaluate_trajectories`` measures it) of
    predicting the training set's mean frame / vector at every step, whatever is observed:
    the level a collapsed model sits at. train, data: numpy TrajectoryData (stored units)."""
    out = {}
    lengths = np.asarray(data.lengths)
    for name, spec in specs.items():
        scale = 255.0 if spec.kind == "image" else 1.0
        mean = _valid_mean(train.arrays[name], train.lengths, scale)
        per_episode = [
            np.mean(np.square(np.asarray(data.arrays[name][i, :n], np.float64) / scale - mean))
            for i, n in enumerate(lengths)
        ]
        for cond in condition_sets(tuple(specs)):
            out[f"{cond}/{name}_mse"] = float(np.mean(per_episode))
    return out


def _take(data: TrajectoryData, idx: np.ndarray) -> TrajectoryData:
    return TrajectoryData(
        arrays={k: np.asarray(v)[idx] for k, v in data.arrays.items()},
        t=np.asarray(data.t)[idx],
        lengths=np.asarray(data.lengths)[idx],
    )


def evaluate_trajectories(
    eval_chunk: Callable,
    params,
    data: TrajectoryData,
    cond: np.ndarray,
    chunk_episodes: int = 4,
    loss_key: str = "nll",
) -> dict[str, float]:
    """Mean over episodes of every metric of ``eval_chunk``, plus 'loss': the mean of its
    '<cond>/<loss_key>' metrics ('nll' for DMBN, 'loss' for the MVAE).

    data: numpy TrajectoryData of the evaluation episodes; cond: [N] conditioning steps. Chunks
    have a fixed size (the last is padded by repeating episode 0, weight 0) so one compile serves.
    """
    n = int(np.asarray(data.lengths).shape[0])
    if n == 0:
        raise ValueError("no episodes to evaluate")
    cond = np.asarray(cond, np.int32)
    size = min(int(chunk_episodes), n)
    totals: dict[str, float] = {}
    for start in range(0, n, size):
        idx = np.arange(start, start + size)
        weight = (idx < n).astype(np.float64)
        idx = np.where(idx < n, idx, 0)
        values = jax.device_get(eval_chunk(params, _take(data, idx), jnp.asarray(cond[idx])))
        for k, v in values.items():
            totals[k] = totals.get(k, 0.0) + float(np.sum(np.asarray(v, np.float64) * weight))
    metrics = {k: v / n for k, v in totals.items()}
    losses = [v for k, v in metrics.items() if k.endswith(f"/{loss_key}")]
    if not losses:
        raise ValueError(f"eval_chunk gives no '<cond>/{loss_key}' metric: {sorted(metrics)}")
    metrics["loss"] = float(np.mean(losses))
    return metrics


def load_eval_split(
    dataset,
    split: str,
    specs: Mapping[str, ModalitySpec],
    eval_config: ml_collections.ConfigDict,
    max_episodes: int = 0,
) -> tuple[TrajectoryData, np.ndarray]:
    """Trajectories of `split` and their conditioning steps [N] (rule from `eval_config`)."""
    data, extras = load_trajectories(
        dataset, split, specs, extras=("object_pos",), max_episodes=max_episodes
    )
    return data, eval_conditioning_steps(eval_config, data, extras)


def validate_eval(ev: ml_collections.ConfigDict, specs: Mapping, loss_key: str = "nll") -> None:
    """The eval section: conditioning rule and its thresholds, chunking, the best metric.

    loss_key: the per-condition loss metric ('nll' for DMBN, 'loss' for the MVAE).
    """
    require(
        ev.condition_rule in CONDITION_RULES,
        f"eval.condition_rule must be one of {CONDITION_RULES}, got {ev.condition_rule!r}",
    )
    require(0.0 <= float(ev.condition_fraction) <= 1.0, "eval.condition_fraction must be in [0, 1]")
    require(float(ev.motion_threshold) > 0, "eval.motion_threshold must be > 0")
    require(int(ev.chunk_episodes) >= 1, "eval.chunk_episodes must be >= 1")
    require(int(ev.max_episodes) >= 0, "eval.max_episodes must be >= 0 (0 = all)")
    hand, index = ev.get("hand_modality", ""), int(ev.get("hand_index", -1))
    if hand and index >= 0:
        require(
            hand in specs and specs[hand].kind == "vector" and index < specs[hand].shape[-1],
            f"eval.hand_modality/hand_index {hand!r}[{index}] is not a vector modality entry",
        )
    metrics = {"loss"}
    for cond in condition_sets(tuple(specs)):
        metrics |= {f"{cond}/{loss_key}"} | {f"{cond}/{n}_mse" for n in specs}
    require(
        ev.best_metric in metrics,
        f"eval.best_metric {ev.best_metric!r} is not one of {sorted(metrics)}",
    )
