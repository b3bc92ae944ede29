"""Training state: params, optimizer state, step and the base PRNG key of the run; and what a
trainer's ``train_and_evaluate`` returns.

The key of step s is ``fold_in(rng, s)``, so a resumed run draws the same batches as an
uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import pathlib
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax.training import train_state


class TrainState(train_state.TrainState):
    """flax TrainState plus ``rng`` (uint32 [2], the run's base key)."""

    rng: jax.Array


@dataclasses.dataclass
class TrainResult:
    """What a run returns: final state, the last and the initial validation metrics, and the
    collapse detector's warnings [(step, metric, message)]."""

    state: TrainState
    eval_metrics: dict[str, float]
    initial_eval_metrics: dict[str, float] | None
    workdir: pathlib.Path
    collapse_warnings: list = dataclasses.field(default_factory=list)


LR_SCHEDULES = ("constant", "cosine", "late_cosine")


def learning_rate_schedule(
    learning_rate: float,
    kind: str = "constant",
    warmup_steps: int = 0,
    total_steps: int = 1,
    final_lr_fraction: float = 0.0,
    decay_fraction: float = 1.0 / 3.0,
) -> optax.Schedule:
    """lr per step: linear warm-up from 0 over ``warmup_steps`` (0 = none), then constant
    ('constant', the paper), a cosine decay to ``final_lr_fraction`` x lr at ``total_steps``
    ('cosine'), or constant and then that cosine decay over the last ``decay_fraction`` of
    ``total_steps`` ('late_cosine': a constant-lr run's curve up to there, ending decayed)."""
    lr = float(learning_rate)
    if kind not in LR_SCHEDULES:
        raise ValueError(f"lr_schedule must be one of {LR_SCHEDULES}, got {kind!r}")
    if not 0.0 < decay_fraction <= 1.0:
        raise ValueError(f"decay_fraction must be in (0, 1]: {decay_fraction}")
    rest = max(int(total_steps) - int(warmup_steps), 1)
    if kind == "constant":
        after = optax.constant_schedule(lr)
    elif kind == "cosine":
        after = optax.cosine_decay_schedule(lr, rest, alpha=float(final_lr_fraction))
    else:
        decay = max(round(decay_fraction * int(total_steps)), 1)
        hold = max(rest - decay, 0)
        tail = optax.cosine_decay_schedule(lr, decay, alpha=float(final_lr_fraction))
        after = optax.join_schedules([optax.constant_schedule(lr), tail], [hold])
    if warmup_steps <= 0:
        return after
    ramp = optax.linear_schedule(0.0, lr, int(warmup_steps))
    return optax.join_schedules([ramp, after], [int(warmup_steps)])


def make_optimizer(
    learning_rate: float | optax.Schedule, grad_clip_norm: float = 0.0
) -> optax.GradientTransformation:
    """Adam (the DMBN paper: lr 1e-4, constant; a schedule: learning_rate_schedule), with
    optional global-norm clipping (0 = off)."""
    lr = learning_rate if callable(learning_rate) else float(learning_rate)
    tx = optax.adam(lr)
    if grad_clip_norm > 0:
        tx = optax.chain(optax.clip_by_global_norm(float(grad_clip_norm)), tx)
    return tx


def create_train_state(
    params: Any, apply_fn, tx: optax.GradientTransformation, rng: jax.Array
) -> TrainState:
    """A fresh state at step 0 (step a strong int32, so a restored state, whose step is not
    weakly typed, hits the same compiled step)."""
    state = TrainState.create(apply_fn=apply_fn, params=params, tx=tx, rng=rng)
    return state.replace(step=jnp.asarray(0, jnp.int32))
