"""The train step: a pure function (state, batch) -> (state, metrics), and its fused form that
samples the batch from a device-resident dataset inside the same jitted call.

Data parallelism (training/sharding.py, the only training module the step depends on besides
the sampler): given a mesh, the steps are jitted with the state replicated
and the sampled batch (of the global batch size, config.train.batch_size, drawn before it is
split) constrained to be sharded over the mesh's 'data' axis; without one, plain jit.

Non-finite guard: a step whose loss or gradient is not finite leaves the state unchanged and
reports ``finite = 0`` and per-modality losses, so the host loop can stop with a message naming
the step and the modality while the state (and the last checkpoint) stay good.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import jax
import jax.numpy as jnp
import optax

from dmbn_jax.model import dmbn_loss, to_model_units
from dmbn_jax.model.modalities import ModalitySpec
from dmbn_jax.training import sharding
from dmbn_jax.training.dmbn.sampler import (
    Batch,
    SamplerConfig,
    TrajectoryData,
    packed_size,
    sample_batch,
)
from dmbn_jax.training.train_state import TrainState


def batch_to_model_units(batch: Batch, specs: Mapping[str, ModalitySpec]) -> Batch:
    """Convert obs and targets to model units (images uint8 -> [0, 1]; vectors x scale)."""
    return batch.replace(
        obs={n: to_model_units(n, specs, batch.obs[n]) for n in specs},
        targets={n: to_model_units(n, specs, batch.targets[n]) for n in specs},
    )


def poison_targets(batch: Batch, step: jax.Array, nan_step: int, modality: str) -> Batch:
    """Debug knob (config.train.debug_nan_step): NaN targets of one modality at one step."""
    if nan_step < 0:
        return batch
    target = batch.targets[modality]
    poisoned = jnp.where(step == nan_step, jnp.nan, target)
    return batch.replace(targets={**batch.targets, modality: poisoned})


def make_loss_fn(model, specs: Mapping[str, ModalitySpec], max_obs: int | None = None) -> Callable:
    """loss_fn(params, batch) -> (loss, per-modality NLLs); batch in model units.

    max_obs: the sampler's ``packed_size``: the model encodes only the observations present
    (the same loss); None: every slot."""

    def loss_fn(params, batch: Batch):
        out = model.apply(
            {"params": params},
            batch.obs,
            batch.obs_t,
            batch.obs_mask,
            batch.w,
            batch.p,
            batch.target_t,
            max_obs,
        )
        # The loss in float32 whatever the model's compute dtype.
        out = jax.tree.map(lambda x: x.astype(jnp.float32), out)
        mask = jnp.ones(batch.target_t.shape, bool)
        return dmbn_loss(out, batch.targets, mask, specs)

    return loss_fn


def train_step(state: TrainState, batch: Batch, loss_fn: Callable) -> tuple[TrainState, dict]:
    """One Adam update on a model-unit batch. Pure; a non-finite step leaves state unchanged.

    Returns (state, metrics) with metrics: loss, nll_<m> per modality, grad_norm, finite (0/1).
    """
    (loss, nlls), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params, batch)
    grad_norm = optax.tree.norm(grads)
    finite = jnp.isfinite(loss) & jnp.isfinite(grad_norm)
    updated = state.apply_gradients(grads=grads)
    new_state = jax.tree.map(lambda new, old: jnp.where(finite, new, old), updated, state)
    metrics = {"loss": loss, "grad_norm": grad_norm, "finite": finite.astype(jnp.float32)}
    metrics.update({f"nll_{name}": v for name, v in nlls.items()})
    return new_state, metrics


def make_sample_and_step_fn(
    model,
    specs: Mapping[str, ModalitySpec],
    sampler_cfg: SamplerConfig,
    nan_step: int = -1,
    nan_modality: str = "",
    mesh: jax.sharding.Mesh | None = None,
    packed: bool = True,
) -> Callable[[TrainState, TrajectoryData], tuple[TrainState, dict]]:
    """Pure (state, data) -> (state, metrics): sample a batch on device, convert, update.

    data: TrajectoryData on device (arrays [N, Tmax, ...] in stored dtype). The batch key is
    fold_in(state.rng, state.step). mesh: shard the sampled batch over its 'data' axis.
    packed: encode only the observations present (`packed_obs`); False encodes every slot
    (the same values; benchmarks.train_speed --flops_only compares the two).
    """
    loss_fn = make_loss_fn(model, specs, packed_obs(sampler_cfg, mesh) if packed else None)

    def step(state: TrainState, data: TrajectoryData):
        key = jax.random.fold_in(state.rng, state.step)
        batch = sample_batch(key, data, sampler_cfg)
        if mesh is not None:
            batch = sharding.constrain_batch(batch, mesh)
        return _stored_units_step(state, batch, specs, loss_fn, nan_step, nan_modality)

    return step


def _stored_units_step(state, batch, specs, loss_fn, nan_step, nan_modality):
    """Stored-unit batch -> model units (-> debug NaN targets) -> `train_step`."""
    batch = batch_to_model_units(batch, specs)
    batch = poison_targets(batch, state.step, nan_step, nan_modality)
    return train_step(state, batch, loss_fn)


def make_sample_and_step(
    model,
    specs: Mapping[str, ModalitySpec],
    sampler_cfg: SamplerConfig,
    nan_step: int = -1,
    nan_modality: str = "",
    mesh: jax.sharding.Mesh | None = None,
) -> Callable[[TrainState, TrajectoryData], tuple[TrainState, dict]]:
    """`make_sample_and_step_fn` jitted (state donated; with a mesh: state replicated)."""
    step = make_sample_and_step_fn(model, specs, sampler_cfg, nan_step, nan_modality, mesh)
    return _jit(step, mesh)


def make_batch_step(
    model,
    specs: Mapping[str, ModalitySpec],
    sampler_cfg: SamplerConfig,
    nan_step: int = -1,
    nan_modality: str = "",
    mesh: jax.sharding.Mesh | None = None,
) -> Callable[[TrainState, Batch], tuple[TrainState, dict]]:
    """Jitted (state, batch in stored units, drawn per ``sampler_cfg``) -> (state, metrics),
    for a host-resident dataset (with a mesh the batch comes sharded over 'data':
    `sharding.global_batch`)."""
    loss_fn = make_loss_fn(model, specs, packed_obs(sampler_cfg, mesh))

    def step(state: TrainState, batch: Batch):
        return _stored_units_step(state, batch, specs, loss_fn, nan_step, nan_modality)

    return _jit(step, mesh)


def packed_obs(sampler_cfg: SamplerConfig, mesh: jax.sharding.Mesh | None) -> int | None:
    """The model's ``max_obs`` for batches of ``sampler_cfg``: its ``packed_size`` on one data
    device. Split over several, the packed observations would not follow the trajectories'
    shards (XLA would gather them across devices), so every slot is encoded there: the same
    values, the old cost."""
    if mesh is not None and sharding.data_devices(mesh) > 1:
        return None
    return packed_size(sampler_cfg)


def _jit(step: Callable, mesh: jax.sharding.Mesh | None) -> Callable:
    return jax.jit(step, donate_argnums=0) if mesh is None else sharding.jit_step(step, mesh)
