"""Training-batch sampler: a pure function of a PRNG key over the padded dataset.

The sampler is split in two so the same code serves a device-resident dataset (both parts inside
one jitted step) and a host-resident one (indices on device, gather in numpy):

- `sample_indices(key, lengths, tmax, cfg)` draws which episodes, observation steps, target
  steps, blending weights p and availability w to use (small integer/float arrays).
- `gather_batch(data, idx)` picks those steps out of the padded arrays; the indexing syntax is
  shared by numpy and jax, so it runs on either.

Values stay in their stored dtype (images uint8); conversion to model units happens in the
train step.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from dmbn_jax.training.config_checks import check_int
from dmbn_jax.training.types import TrajectoryData

AVAILABILITY_MODES = ("ones", "drop")
# 'all': targets from every valid step (observed ones included); 'unobserved': only from steps
# that are not among the trajectory's observations (the authors), unless every step is observed.
TARGET_SAMPLING = ("all", "unobserved")


@dataclasses.dataclass(frozen=True)
class SamplerConfig:
    """Static sampler settings (hashable, so jit can treat them as constants); checked when
    built (a ValueError naming the field), so a bad config.train stops before any work.

    batch_size: B trajectories per step (global batch).
    obs_max: n is uniform in 1..obs_max per trajectory (1..length for shorter ones), drawn
        balanced so a batch holds at most ``packed_size(cfg)`` observations (see
        ``sample_counts``).
    num_targets: K target steps per trajectory, drawn uniformly (with replacement) from its valid
        steps ('all') or from its valid steps that are not observed ('unobserved').
    modalities: modality names in config order (the order of p and w).
    availability: 'ones' (w = 1, the paper's training) or 'drop' (each modality dropped with
        probability drop_prob, at least one kept).
    dirichlet_alpha: concentration of the symmetric Dirichlet for p (1.0 and M = 2: p ~ U(0, 1)).
    time_jitter: the observations' times are shifted by U(-j, j) (clipped to [0, 1]; targets keep
        theirs), so that the model cannot read the action from the time an image was seen at;
        0 (default, the paper's training): exact times.
    """

    batch_size: int
    obs_max: int
    num_targets: int
    modalities: tuple[str, ...]
    availability: str = "ones"
    drop_prob: float = 0.5
    dirichlet_alpha: float = 1.0
    target_sampling: str = "all"
    time_jitter: float = 0.0

    def __post_init__(self):
        for name in ("batch_size", "obs_max", "num_targets"):
            check_int(name, getattr(self, name))
        if not self.modalities:
            raise ValueError("at least one modality is needed")
        if len(set(self.modalities)) != len(self.modalities):
            raise ValueError(f"duplicate modality names: {self.modalities}")
        if self.availability not in AVAILABILITY_MODES:
            raise ValueError(
                f"availability must be one of {AVAILABILITY_MODES}, got {self.availability!r}"
            )
        if not 0.0 <= float(self.drop_prob) < 1.0:
            raise ValueError(f"drop_prob must be in [0, 1), got {self.drop_prob}")
        if not 0.0 <= float(self.time_jitter) <= 1.0:
            raise ValueError(f"time_jitter must be in [0, 1], got {self.time_jitter}")
        if float(self.dirichlet_alpha) <= 0.0:
            raise ValueError(f"dirichlet_alpha must be > 0, got {self.dirichlet_alpha}")
        if self.target_sampling not in TARGET_SAMPLING:
            raise ValueError(
                f"target_sampling must be one of {TARGET_SAMPLING}, got {self.target_sampling!r}"
            )


@struct.dataclass
class BatchIndices:
    """What one batch draws. episode [B]; obs_idx [B, obs_max]; obs_valid [B, obs_max] bool;
    target_idx [B, K]; w, p [B, M] float32; obs_dt [B, obs_max]: the observations' time shifts
    (zeros without time_jitter)."""

    episode: jax.Array
    obs_idx: jax.Array
    obs_valid: jax.Array
    target_idx: jax.Array
    w: jax.Array
    p: jax.Array
    obs_dt: jax.Array


@struct.dataclass
class Batch:
    """A training batch in stored units.

    obs: name -> [B, obs_max, *shape]; obs_t [B, obs_max]; obs_mask: name -> [B, obs_max] bool;
    w, p [B, M]; targets: name -> [B, K, *shape]; target_t [B, K].
    """

    obs: dict
    obs_t: jax.Array
    obs_mask: dict
    w: jax.Array
    p: jax.Array
    targets: dict
    target_t: jax.Array


def sample_availability(key: jax.Array, cfg: SamplerConfig) -> jax.Array:
    """w [B, M] float32: all ones, or a random drop that always keeps at least one modality."""
    shape = (cfg.batch_size, len(cfg.modalities))
    if cfg.availability == "ones":
        return jnp.ones(shape, jnp.float32)
    k_keep, k_forced = jax.random.split(key)
    keep = jax.random.bernoulli(k_keep, 1.0 - cfg.drop_prob, shape)
    forced = jax.nn.one_hot(
        jax.random.randint(k_forced, (cfg.batch_size,), 0, shape[1]), shape[1], dtype=bool
    )
    keep = jnp.where(keep.any(axis=1, keepdims=True), keep, forced)
    return keep.astype(jnp.float32)


def sample_blend(key: jax.Array, cfg: SamplerConfig) -> jax.Array:
    """p [B, M] from a symmetric Dirichlet(alpha); rows sum to one."""
    m = len(cfg.modalities)
    if m == 1:
        return jnp.ones((cfg.batch_size, 1), jnp.float32)
    if cfg.dirichlet_alpha == 1.0:
        # Dirichlet(1, ..., 1) = normalised Exp(1) draws; avoids the gamma sampler's rejection
        # loop, which is slow to compile on CPU.
        e = jax.random.exponential(key, (cfg.batch_size, m), jnp.float32)
        return e / jnp.sum(e, axis=1, keepdims=True)
    alpha = jnp.full((m,), cfg.dirichlet_alpha, jnp.float32)
    return jax.random.dirichlet(key, alpha, (cfg.batch_size,)).astype(jnp.float32)


def packed_size(cfg: SamplerConfig) -> int:
    """Most observations a batch of ``sample_counts`` holds (static): B = q obs_max + r gives
    q obs_max (obs_max + 1) / 2 plus the r largest counts; obs_max (obs_max + 1) / 2 per
    obs_max trajectories, against B obs_max slots."""
    q, r = divmod(cfg.batch_size, cfg.obs_max)
    full = cfg.obs_max * (cfg.obs_max + 1) // 2
    return q * full + sum(range(cfg.obs_max - r + 1, cfg.obs_max + 1))


def sample_counts(key: jax.Array, length: jax.Array, cfg: SamplerConfig) -> jax.Array:
    """n [B] int32: observations per trajectory, each uniform in 1..min(obs_max, length).

    Balanced, not independent: each block of obs_max consecutive trajectories takes a random
    permutation of the counts 1..obs_max (a last block of r < obs_max takes the first r of
    one), so every trajectory's n is still U{1..obs_max} while a batch holds at most
    ``packed_size(cfg)`` observations (about (obs_max + 1) / 2 per trajectory instead of
    obs_max), the bound that lets the train step encode only those. A trajectory shorter
    than its count c draws n ~ U{1..length} instead: P(n = j) = 1/obs_max +
    (obs_max - length)/obs_max * 1/length = 1/length, and n <= c keeps the bound.
    """
    b, m = cfg.batch_size, cfg.obs_max
    blocks = -(-b // m)
    u = jax.random.uniform(key, (blocks, m))
    counts = (jnp.argsort(u, axis=1) + 1).reshape(blocks * m)[:b]
    cap = jnp.minimum(m, length)
    short = jax.random.randint(jax.random.fold_in(key, 1), (b,), 1, cap + 1)
    return jnp.where(counts <= cap, counts, short).astype(jnp.int32)


def sample_indices(
    key: jax.Array, lengths: jax.Array, tmax: int, cfg: SamplerConfig
) -> BatchIndices:
    """Draw one batch's indices. lengths [N] int32 (each >= 1); tmax: padded length (static).

    Episodes are drawn uniformly with replacement. Observation steps are n distinct valid steps
    (without replacement, n ~ U{1..min(obs_max, length)}, balanced over the batch:
    ``sample_counts``); slots past n are masked out (obs_valid False, index 0). Targets are
    drawn with replacement from the valid steps, or (cfg.target_sampling 'unobserved') from the
    valid steps not observed, all of them only where n = length.
    """
    k_ep, k_n, k_perm, k_tgt, k_w, k_p = jax.random.split(key, 6)
    lengths = jnp.asarray(lengths, jnp.int32)
    b = cfg.batch_size
    episode = jax.random.randint(k_ep, (b,), 0, lengths.shape[0])
    length = lengths[episode]  # [B]
    n = sample_counts(k_n, length, cfg)
    # A random permutation of each row's valid steps: argsort of uniforms, padding last.
    steps = jnp.arange(max(int(tmax), cfg.obs_max))
    u = jax.random.uniform(k_perm, (b, steps.shape[0]))
    u = jnp.where(steps[None, :] < length[:, None], u, 2.0)
    order = jnp.argsort(u, axis=1)[:, : cfg.obs_max]
    obs_valid = jnp.arange(cfg.obs_max)[None, :] < n[:, None]
    obs_idx = jnp.where(obs_valid, order, 0)
    if cfg.target_sampling == "unobserved":
        target_idx = _unobserved_targets(k_tgt, length, n, obs_idx, obs_valid, cfg.num_targets)
    else:
        target_idx = jax.random.randint(k_tgt, (b, cfg.num_targets), 0, length[:, None])
    return BatchIndices(
        episode=episode.astype(jnp.int32),
        obs_idx=obs_idx.astype(jnp.int32),
        obs_valid=obs_valid,
        target_idx=target_idx.astype(jnp.int32),
        w=sample_availability(k_w, cfg),
        p=sample_blend(k_p, cfg),
        obs_dt=_time_shifts(key, (b, cfg.obs_max), float(cfg.time_jitter)),
    )


def _time_shifts(key: jax.Array, shape: tuple[int, int], jitter: float) -> jax.Array:
    """U(-jitter, jitter) [B, obs_max] from a key of its own (the other draws stay as they are
    without jitter), or zeros."""
    if jitter <= 0.0:
        return jnp.zeros(shape, jnp.float32)
    return jax.random.uniform(jax.random.fold_in(key, 7), shape, jnp.float32, -jitter, jitter)


def _unobserved_targets(key, length, n, obs_idx, obs_valid, k: int) -> jax.Array:
    """[B, K] steps drawn uniformly from 0..length-1 minus the observed ones.

    The r-th free step (r ~ U{0..length-n-1}) is r shifted past every observed step at or before
    it: walking the observed steps in ascending order, each one <= the running value adds 1.
    Where every step is observed (length == n) the draw is from all steps.
    """
    free = length - n  # [B]
    all_seen = free <= 0
    r = jax.random.randint(key, (length.shape[0], k), 0, jnp.where(all_seen, length, free)[:, None])
    big = jnp.iinfo(jnp.int32).max
    ascending = jnp.sort(jnp.where(obs_valid, obs_idx, big), axis=1)  # invalid slots last
    step = r
    for j in range(ascending.shape[1]):
        step = step + (ascending[:, j : j + 1] <= step).astype(step.dtype)
    return jnp.where(all_seen[:, None], r, step)


# sample_indices as one compiled program (eager calls would compile every op separately).
sample_indices_jit = jax.jit(sample_indices, static_argnames=("tmax", "cfg"))


def gather_batch(data: TrajectoryData, idx: BatchIndices, names: tuple[str, ...]) -> Batch:
    """Pick the drawn steps out of the padded arrays (numpy or jax; same indexing)."""
    ep = idx.episode[:, None]
    return Batch(
        obs={n: data.arrays[n][ep, idx.obs_idx] for n in names},
        obs_t=_shifted(data.t[ep, idx.obs_idx], idx.obs_dt),
        obs_mask={n: idx.obs_valid for n in names},
        w=idx.w,
        p=idx.p,
        targets={n: data.arrays[n][ep, idx.target_idx] for n in names},
        target_t=data.t[ep, idx.target_idx],
    )


def _shifted(t, dt):
    """Observation times t shifted by dt, clipped to [0, 1] (numpy or jax)."""
    if isinstance(t, np.ndarray):
        return np.clip(t + np.asarray(dt, t.dtype), 0.0, 1.0)
    return jnp.clip(t + dt.astype(t.dtype), 0.0, 1.0)


def sample_batch(key: jax.Array, data: TrajectoryData, cfg: SamplerConfig) -> Batch:
    """One batch from a dataset already on device (call inside jit). data.arrays [N, Tmax, ...]."""
    idx = sample_indices(key, data.lengths, data.t.shape[1], cfg)
    return gather_batch(data, idx, cfg.modalities)
