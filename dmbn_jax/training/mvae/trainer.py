"""`train_and_evaluate(config, workdir, dataset)` for the MVAE baseline (config.model.name =
'mvae'); the network is dmbn_jax/baselines/mvae.py.

`MVAETask` in the one training setup shared with DMBN (training/run.py): config checks, then
the workdir's config (resume), then the (already resolved) dataset, and only then compile;
TensorBoard + JSONL metrics, the last N checkpoints plus the best by validation loss,
automatic resume, a non-finite step stops the run with the state unchanged.

The run's "params" (what checkpoints and `restore` hold) are {'net': Flax params, 'stats':
global min/max per modality}; the optimizer leaves 'stats' untouched.

Batches: one epoch is a permutation of every (episode, t) with t + 1 valid; step s takes slots
[b B, (b + 1) B) of epoch s // steps_per_epoch (the last batch wraps around), so a resumed run
draws the same pairs. Pairs are gathered, normalised and corrupted inside the jitted step.

Evaluation (DMBN's protocol, dmbn_jax/training/evaluate.py): condition on the step before contact
with each modality alone and with all, roll out forward and backward over the whole trajectory,
'<cond>/<modality>_mse' per pixel value in [0, 1] / per vector value in raw units; 'loss' is the
mean over conditioning sets of the whole-trajectory MSE in normalised units (best checkpoint).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax
from absl import logging

from dmbn_jax.baselines import mvae
from dmbn_jax.data import Dataset
from dmbn_jax.training import checkpoint as ckpt_lib
from dmbn_jax.training import config_checks as checks
from dmbn_jax.training import input_pipeline
from dmbn_jax.training import run as run_lib
from dmbn_jax.training.evaluate import (
    condition_sets,
    evaluate_trajectories,
    squared_error,
    validate_eval,
)
from dmbn_jax.training.train_state import TrainResult, TrainState, create_train_state
from dmbn_jax.training.types import TrajectoryData

Params = dict  # {'net': flax params, 'stats': mvae.Stats}
LOSS_KEY = "loss"  # '<cond>/loss': the whole-trajectory MSE in normalised units


# ----------------------------------------------------------------------------- config


def validate_config(config: ml_collections.ConfigDict) -> tuple[mvae.ModalitySpec, ...]:
    """Check every section the MVAE run reads; returns the modality specs (model order)."""
    checks.require_sections(config, ("model", "data", "train", "eval"))
    name = config.model.get("name")
    checks.require(name == "mvae", f"model.name must be 'mvae', got {name!r}")
    for key in ("sample_latent", "clip"):
        checks.bool_value(config.model, key, "model")
    checks.bool_value(config.train, "amsgrad", "train")
    specs = checks.build(lambda: mvae.modality_specs(config.model))
    checks.int_at_least(config.model, "feature_dim", 1, "model")
    checks.int_at_least(config.model, "latent_dim", 1, "model")
    checks.require(float(config.model.kl_weight) >= 0, "model.kl_weight must be >= 0")
    t = config.train
    for key in ("num_epochs", "steps"):
        checks.int_at_least(t, key, 0, "train")
    checks.require(t.steps > 0 or t.num_epochs > 0, "train.steps or train.num_epochs must be > 0")
    for key in ("batch_size", "log_every", "eval_every", "checkpoint_every", "keep_checkpoints"):
        checks.int_at_least(t, key, 1, "train")
    lr = float(t.learning_rate)
    checks.require(
        math.isfinite(lr) and lr > 0, f"train.learning_rate must be finite and > 0: {lr}"
    )
    probs = np.asarray(t.half_mask_probs, np.float64)
    checks.require(
        probs.shape == (3,) and np.all(probs >= 0) and abs(probs.sum() - 1.0) < 1e-6,
        f"train.half_mask_probs must be 3 probabilities (none, t, t+1) summing to 1: {probs}",
    )
    checks.require(
        0.0 <= float(t.drop_prob) < 1.0, f"train.drop_prob must be in [0, 1): {t.drop_prob}"
    )
    validate_eval(config.eval, {sp.name: sp for sp in specs}, LOSS_KEY)
    return specs


def make_optimizer(train_config: ml_collections.ConfigDict) -> optax.GradientTransformation:
    """Adam or AMSGrad on 'net'; 'stats' (normalisation) never changes."""
    lr = float(train_config.learning_rate)
    net_tx = optax.amsgrad(lr) if train_config.amsgrad else optax.adam(lr)
    return optax.multi_transform({"net": net_tx, "stats": optax.set_to_zero()}, _labels)


def _labels(params: Params) -> dict:
    return {k: jax.tree.map(lambda _, label=k: label, v) for k, v in params.items()}


# ----------------------------------------------------------------------------- pairs


def pair_index(lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every (episode, t) with t + 1 < length: (episode int32 [P], t int32 [P])."""
    lengths = np.asarray(lengths, np.int64)
    episode = np.repeat(np.arange(lengths.size), np.maximum(lengths - 1, 0))
    t = np.concatenate([np.arange(n - 1) for n in lengths]) if lengths.size else np.zeros(0)
    if episode.size == 0:
        raise ValueError("no (t, t+1) pairs: every training episode has a single step")
    return episode.astype(np.int32), t.astype(np.int32)


def batch_slots(rng: jax.Array, step: jax.Array, num_pairs: int, batch_size: int) -> jax.Array:
    """Pair indices int32 [B] of training step `step` (epoch-wise permutations, see module doc)."""
    steps_per_epoch = math.ceil(num_pairs / batch_size)
    epoch, b = step // steps_per_epoch, step % steps_per_epoch
    perm = jax.random.permutation(jax.random.fold_in(rng, epoch), num_pairs)
    return perm[(b * batch_size + jnp.arange(batch_size)) % num_pairs]


def gather_steps(data: TrajectoryData, episode, t, names) -> tuple[dict, dict]:
    """(x_t, x_(t+1)): name -> [B, *shape] in stored units (numpy or jax indexing)."""
    return (
        {n: data.arrays[n][episode, t] for n in names},
        {n: data.arrays[n][episode, t + 1] for n in names},
    )


def normalized_pairs(specs, stats: mvae.Stats, x_t: dict, x_t1: dict) -> dict:
    """Stored-unit steps -> normalised pairs name -> [B, *pair_shape] in [-1, 1]."""
    a, b = mvae.normalize(specs, stats, x_t), mvae.normalize(specs, stats, x_t1)
    return {s.name: mvae.make_pair(a[s.name], b[s.name]) for s in specs}


# ----------------------------------------------------------------------------- train step


def make_loss_fn(model: mvae.MVAE, config: ml_collections.ConfigDict) -> Callable:
    """loss_fn(params, pairs normalised, key) -> (loss, {'mse_<m>', 'kl'})."""
    mc, tc = config.model, config.train
    kl_weight = float(mc.kl_weight)

    def loss_fn(params: Params, target: dict, key: jax.Array):
        k_corrupt, k_sample = jax.random.split(key)
        noisy, _ = mvae.corrupt(
            k_corrupt,
            target,
            half_probs=tuple(float(p) for p in tc.half_mask_probs),
            drop_prob=float(tc.drop_prob),
            mask_value=float(mc.mask_value),
            drop_value=float(mc.drop_value),
        )
        sample_key = k_sample if mc.sample_latent else None
        recon, mu, logstd = model.apply({"params": params["net"]}, noisy, sample_key)
        loss, per = mvae.reconstruction_loss(model.specs, recon, target)
        kl = mvae.kl_to_standard_normal(mu, logstd)
        aux = {f"mse_{n}": v for n, v in per.items()}
        aux["kl"] = kl
        return loss + kl_weight * kl, aux

    return loss_fn


def train_step(state: TrainState, target: dict, loss_fn: Callable) -> tuple[TrainState, dict]:
    """One update on normalised pairs; a non-finite loss or gradient leaves the state unchanged."""
    key = jax.random.fold_in(jax.random.fold_in(state.rng, state.step), 1)
    (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params, target, key)
    grad_norm = optax.tree.norm(grads["net"])
    finite = jnp.isfinite(loss) & jnp.isfinite(grad_norm)
    updated = state.apply_gradients(grads=grads)
    new_state = jax.tree.map(lambda new, old: jnp.where(finite, new, old), updated, state)
    metrics = {"loss": loss, "grad_norm": grad_norm, "finite": finite.astype(jnp.float32), **aux}
    return new_state, metrics


def make_steps(model: mvae.MVAE, config, num_pairs: int):
    """(fused_step(state, data, pair_ep, pair_t), batch_step(state, x_t, x_t1), slots(rng, step)).

    fused: gathers the step's pairs from a device-resident TrajectoryData; batch: takes the two
    steps in stored units gathered on the host. Both jitted, state donated. The loss never reads
    params['stats'], so its gradient there is zero (and the optimizer ignores it anyway).
    """
    specs, names = model.specs, tuple(s.name for s in model.specs)
    batch_size = int(config.train.batch_size)
    loss_fn = make_loss_fn(model, config)

    def slots(rng, step):
        return batch_slots(rng, step, num_pairs, batch_size)

    def from_steps(state, x_t, x_t1):
        target = normalized_pairs(specs, state.params["stats"], x_t, x_t1)
        return train_step(state, target, loss_fn)

    def fused(state, data, pair_ep, pair_t):
        idx = slots(state.rng, state.step)
        return from_steps(state, *gather_steps(data, pair_ep[idx], pair_t[idx], names))

    return (
        jax.jit(fused, donate_argnums=0),
        jax.jit(from_steps, donate_argnums=0),
        jax.jit(slots),
    )


# ----------------------------------------------------------------------------- evaluation


def make_eval_chunk(model: mvae.MVAE, config) -> Callable:
    """Jitted (params, data chunk, cond [E]) -> per-episode values [E] (see module doc)."""
    specs = model.specs
    spec_of = {s.name: s for s in specs}
    names = tuple(spec_of)
    sets = condition_sets(names)
    kwargs = dict(
        mask_value=float(config.model.mask_value),
        drop_value=float(config.model.drop_value),
        clip=bool(config.model.clip),
    )

    # Availability of every modality per conditioning set: [S, M] (each alone, then all).
    set_names = tuple(sets)
    set_avail = np.stack([sets[c] > 0 for c in set_names])

    def chunk(params: Params, data: TrajectoryData, cond: jax.Array) -> dict:
        e, tmax = data.t.shape
        rows = jnp.arange(e)
        mask = jnp.arange(tmax)[None, :] < data.lengths[:, None]
        count = jnp.maximum(jnp.sum(mask, axis=1), 1)
        cond_obs = {n: data.arrays[n][rows, cond] for n in names}
        truth = mvae.normalize(specs, params["stats"], data.arrays)
        avail = {
            n: jnp.broadcast_to(set_avail[:, i, None], (len(set_names), e))
            for i, n in enumerate(names)
        }

        def one(obs, c, av):
            return mvae.rollout(model, params["net"], params["stats"], obs, c, tmax, av, **kwargs)

        # One traced rollout for all sets x episodes: pred name -> [S, E, T, *shape].
        per_set = jax.vmap(jax.vmap(one), in_axes=(None, None, 0))
        pred = per_set(cond_obs, cond, avail)
        norm_pred = mvae.normalize_model_units(specs, params["stats"], pred)
        out = {}
        for k, cname in enumerate(set_names):
            loss = 0.0
            for n in names:
                mse = squared_error(spec_of[n], n, pred[n][k], data.arrays[n])
                out[f"{cname}/{n}_mse"] = jnp.sum(jnp.where(mask, mse, 0.0), axis=1) / count
                sq = jnp.square(norm_pred[n][k] - truth[n]).reshape(e, tmax, -1).mean(axis=-1)
                loss = loss + spec_of[n].loss_weight * jnp.sum(jnp.where(mask, sq, 0.0), 1) / count
            out[f"{cname}/loss"] = loss / len(names)
        return out

    return jax.jit(chunk)


def evaluate(eval_chunk: Callable, params: Params, data, cond, chunk_episodes: int) -> dict:
    """Episode means of every eval_chunk metric; 'loss' = mean of the '<cond>/loss' values."""
    return evaluate_trajectories(eval_chunk, params, data, cond, chunk_episodes, LOSS_KEY)


# ----------------------------------------------------------------------------- state and restore


def build(config: ml_collections.ConfigDict) -> mvae.MVAE:
    """The MVAE module of a run's full config."""
    return mvae.build_model(config.model)


def initial_state(model: mvae.MVAE, config, stats: mvae.Stats) -> TrainState:
    """Fresh parameters (seeded by config.train.seed) and optimizer state at step 0."""
    init_key, run_key = jax.random.split(jax.random.PRNGKey(int(config.train.seed)))
    params = {"net": mvae.init_params(model, init_key), "stats": stats}
    return create_train_state(params, model.apply, make_optimizer(config.train), run_key)


def params_template(model: mvae.MVAE) -> Params:
    """Shapes/dtypes of the run's params, for restoring."""
    net = jax.eval_shape(lambda: mvae.init_params(model, jax.random.PRNGKey(0)))
    scalar = jax.ShapeDtypeStruct((), jnp.float32)
    stats = {s.name: {"min": scalar, "max": scalar} for s in model.specs}
    return {"net": net, "stats": stats}


def restore(workdir, which: str = "best") -> tuple[ml_collections.ConfigDict, Params]:
    """(config, params) of an MVAE workdir; params = {'net', 'stats'}; which: 'best' | 'latest'."""
    config = ckpt_lib.load_config(workdir)
    if config.model.get("name") != "mvae":
        raise ValueError(f"{workdir} holds a {config.model.get('name')!r} run, not an MVAE")
    model = build(config)
    checkpointer = ckpt_lib.Checkpointer(workdir, keep=int(config.train.keep_checkpoints))
    try:
        _, params = checkpointer.restore_params(params_template(model), which=which)
    finally:
        checkpointer.close()
    return config, params


# ----------------------------------------------------------------------------- the run


def train_and_evaluate(
    config: ml_collections.ConfigDict,
    workdir: str | os.PathLike,
    dataset: Dataset | str | os.PathLike,
    eval_images: Callable | None = None,
) -> TrainResult:
    """Train the MVAE per `config` in `workdir` (resuming if it holds a run) on `dataset` (a
    directory or a loaded Dataset): `run.run` with an `MVAETask`. eval_images: (step, params)
    -> name -> uint8 [H, W, 3] images for TensorBoard at each evaluation."""
    images = None if eval_images is None else lambda _: eval_images
    return run_lib.run(config, workdir, dataset, MVAETask(), images)


def total_steps(train_config, num_pairs: int) -> int:
    """train.steps, or num_epochs * ceil(num_pairs / batch_size) when steps is 0."""
    if int(train_config.steps) > 0:
        return int(train_config.steps)
    return int(train_config.num_epochs) * math.ceil(num_pairs / int(train_config.batch_size))


class MVAETask(run_lib.Task):
    """MVAE training (run.Task) on one device: the compiled steps and the training pairs."""

    collapse_check = False
    loss_prefix, loss_name = "mse_", "MVAE loss"

    def validate(self, config):
        self.specs = validate_config(config)
        return {s.name: s for s in self.specs}

    def load(self, config, dataset: Dataset) -> TrajectoryData:
        spec_map = {s.name: s for s in self.specs}
        train_data, _ = input_pipeline.load_trajectories(dataset, config.data.train_split, spec_map)
        pair_ep, pair_t = pair_index(train_data.lengths)
        mask = np.arange(train_data.t.shape[1])[None, :] < np.asarray(train_data.lengths)[:, None]
        self.stats = mvae.compute_stats(self.specs, train_data.arrays, mask)
        self.model = model = build(config)
        self.names = tuple(s.name for s in model.specs)
        self.fused, self.batch_step, self.slots = make_steps(model, config, pair_ep.size)
        self.eval_chunk = make_eval_chunk(model, config)
        self.chunk_episodes = int(config.eval.chunk_episodes)
        self.total = total_steps(config.train, pair_ep.size)
        self.on_device = input_pipeline.fits_on_device(
            train_data,
            str(config.data.get("on_device", "auto")),
            float(config.data.get("device_fraction", 0.5)),
        )
        if self.on_device:
            self.data = jax.device_put(train_data)
            self.pair_ep, self.pair_t = jax.device_put(pair_ep), jax.device_put(pair_t)
        else:
            self.data, self.pair_ep, self.pair_t = train_data, pair_ep, pair_t
        logging.info("training the MVAE on 1 device (%s)", jax.devices()[0].platform)
        return train_data

    def total_steps(self, config) -> int:
        return self.total

    def init(self, config) -> TrainState:
        return initial_state(self.model, config, self.stats)

    def step(self, state, step: int):
        del step  # the batch follows state.step (slots), on the host and on the device
        if self.on_device:
            return self.fused(state, self.data, self.pair_ep, self.pair_t)
        idx = np.asarray(self.slots(state.rng, state.step))
        x_t, x_t1 = gather_steps(self.data, self.pair_ep[idx], self.pair_t[idx], self.names)
        return self.batch_step(state, jax.device_put(x_t), jax.device_put(x_t1))

    def evaluate(self, params, eval_data, cond) -> dict:
        return evaluate(self.eval_chunk, params, eval_data, cond, self.chunk_episodes)
