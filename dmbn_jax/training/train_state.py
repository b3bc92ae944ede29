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


LR_SCHEDULES = ("constant", "cosine")


def learning_rate_schedule(train_config: ml_collections.ConfigDict) -> optax.Schedule:
    """lr per step: linear warm-up from 0 over ``warmup_steps`` (0 = none), then constant
    (``lr_schedule='constant'``, the paper) or a cosine decay to ``final_lr_fraction`` x lr at
    ``train.steps`` ('cosine'). Absent keys (old configs): constant, no warm-up."""
    lr = float(train_config.learning_rate)
    warmup = int(train_config.get("warmup_steps", 0) or 0)
    kind = str(train_config.get("lr_schedule", "constant") or "constant")
    if kind not in LR_SCHEDULES:
        raise ValueError(f"train.lr_schedule must be one of {LR_SCHEDULES}, got {kind!r}")
    if kind == "constant":
        after = optax.constant_schedule(lr)
    else:
        decay = max(int(train_config.steps) - warmup, 1)
        final = float(train_config.get("final_lr_fraction", 0.0) or 0.0)
        after = optax.cosine_decay_schedule(lr, decay, alpha=final)
    if warmup <= 0:
        return after
    ramp = optax.linear_schedule(0.0, lr, warmup)
    return optax.join_schedules([ramp, after], [warmup])


def make_optimizer(train_config: ml_collections.ConfigDict) -> optax.GradientTransformation:
    """Adam (the paper: lr 1e-4, constant) on ``learning_rate_schedule``, with optional
    global-norm clipping (0 = off)."""
    tx = optax.adam(learning_rate_schedule(train_config))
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
