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
    """What a run returns: final state, the last and the initial validation metrics."""

    state: TrainState
    eval_metrics: dict[str, float]
    initial_eval_metrics: dict[str, float] | None
    workdir: pathlib.Path


def make_optimizer(
    learning_rate: float, grad_clip_norm: float = 0.0
) -> optax.GradientTransformation:
    """Adam (the DMBN paper: lr 1e-4), with optional global-norm clipping (0 = off)."""
    tx = optax.adam(float(learning_rate))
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
