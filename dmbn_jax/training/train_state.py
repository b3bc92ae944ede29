"""Training state: params, optimizer state, step and the base PRNG key of the run.

The key of step s is ``fold_in(rng, s)``, so a resumed run draws the same batches as an
uninterrupted one.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import optax
from flax.training import train_state


class TrainState(train_state.TrainState):
    """flax TrainState plus ``rng`` (uint32 [2], the run's base key)."""

    rng: jax.Array


def make_optimizer(train_config: ml_collections.ConfigDict) -> optax.GradientTransformation:
    """Adam (the paper: lr 1e-4), with optional global-norm clipping (0 = off)."""
    tx = optax.adam(float(train_config.learning_rate))
    clip = float(train_config.get("grad_clip_norm", 0.0) or 0.0)
    if clip > 0:
        tx = optax.chain(optax.clip_by_global_norm(clip), tx)
    return tx


def create_train_state(
    params: Any, apply_fn, tx: optax.GradientTransformation, rng: jax.Array
) -> TrainState:
    """A fresh state at step 0 (step a strong int32, so a restored state, whose step is not
    weakly typed, hits the same compiled step)."""
    state = TrainState.create(apply_fn=apply_fn, params=params, tx=tx, rng=rng)
    return state.replace(step=jnp.asarray(0, jnp.int32))
