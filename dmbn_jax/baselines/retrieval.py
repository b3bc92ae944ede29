"""Nearest-neighbour retrieval: the baseline a lookup table sets for whole-trajectory prediction.

Given ONE query state of an episode of length L at step c, find the training trajectory whose
state at the same normalised time, c / (L - 1), is closest to the query, and return that whole
training trajectory resampled to L steps. What "closest" means is the features passed in:
- pixel-NN: the frames themselves (squared distance summed over all pixel values);
- latent-NN: DMBN encodings of the frames (paper 5.6: does the latent space find the right
  neighbour better than pixels do? The paper searched every training frame; here, as for
  pixel-NN, only the frames at the query's normalised time), or any other per-state features.

Pure functions over arrays, jitted; per-query functions are vmapped over a batch of queries.
Time is in steps: the training state compared with query step c of a length-L episode is step
round(c (n - 1) / (L - 1)) of a length-n training trajectory, and output step j of L is read at
j (n - 1) / (L - 1) (numerators are integers, so equal lengths map every step onto itself
exactly). Resampling is 'nearest' (images: every output frame is a real training frame) or
'linear' (vectors).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np

Array = jax.Array
RESAMPLE_MODES = ("nearest", "linear")


def _ratio(num: Array, den: Array) -> Array:
    """num / den as float32, den <= 0 (a one-step episode) giving 0."""
    return jnp.where(den > 0, num.astype(jnp.float32) / jnp.maximum(den, 1), 0.0)


def same_time_steps(query_step: Array, query_length: Array, lengths: Array) -> Array:
    """Step of every training trajectory at the query's normalised time.

    query_step, query_length: int scalars (c, L); lengths: int [N]. Returns int32 [N] in
    0..lengths-1: round(c (n - 1) / (L - 1)).
    """
    pos = _ratio(query_step * (lengths - 1), query_length - 1)
    return jnp.clip(jnp.round(pos).astype(jnp.int32), 0, lengths - 1)


def frame_distances(
    query: Array, features: Array, lengths: Array, query_step: Array, query_length: Array
) -> Array:
    """Squared distance [N] between a query's features and each trajectory's at the same time.

    query: [*F]; features: [N, Tmax, *F] (any dtype, compared as float32); lengths: int [N].
    """
    steps = same_time_steps(query_step, query_length, lengths)
    frames = features[jnp.arange(features.shape[0]), steps].astype(jnp.float32)
    diff = frames - query.astype(jnp.float32)[None]
    return jnp.sum(jnp.square(diff.reshape(diff.shape[0], -1)), axis=1)


def resample(traj: Array, length: Array, out_steps: int, out_length: Array, mode: str) -> Array:
    """A trajectory of ``length`` valid steps resampled to ``out_length`` steps.

    traj: [Tmax, *shape]; length, out_length: int scalars; out_steps: static size of the output
    (>= out_length; steps past out_length repeat the last). Returns [out_steps, *shape]:
    'nearest' in traj's dtype, 'linear' in float32.
    """
    if mode not in RESAMPLE_MODES:
        raise ValueError(f"resample mode must be one of {RESAMPLE_MODES}, got {mode!r}")
    j = jnp.minimum(jnp.arange(out_steps), jnp.maximum(out_length - 1, 0))
    pos = _ratio(j * (length - 1), out_length - 1)
    if mode == "nearest":
        return traj[jnp.clip(jnp.round(pos).astype(jnp.int32), 0, length - 1)]
    lo = jnp.clip(jnp.floor(pos).astype(jnp.int32), 0, length - 1)
    hi = jnp.minimum(lo + 1, length - 1)
    frac = (pos - lo.astype(jnp.float32)).reshape(-1, *([1] * (traj.ndim - 1)))
    a, b = traj[lo].astype(jnp.float32), traj[hi].astype(jnp.float32)
    return jnp.where(frac > 0, a + frac * (b - a), a)


def nearest_trajectory(
    query: Array, features: Array, lengths: Array, query_step: Array, query_length: Array
) -> tuple[Array, Array]:
    """(index int32, squared distance) of the training trajectory closest at the query's time."""
    d = frame_distances(query, features, lengths, query_step, query_length)
    best = jnp.argmin(d).astype(jnp.int32)
    return best, d[best]


@jax.jit
def nearest_frame(query: Array, features: Array, lengths: Array) -> tuple[Array, Array, Array]:
    """(episode int32, step int32, squared distance) of the training state closest to the query
    over EVERY valid step of every trajectory: the paper's 5.6 search (template matching),
    which ignores time.

    query: [*F]; features: [N, Tmax, *F] (any dtype, compared as float32; padding steps are
    never chosen, whatever they hold); lengths: int [N].
    """
    n, tmax = features.shape[:2]
    diff = features.astype(jnp.float32) - query.astype(jnp.float32)
    d = jnp.sum(jnp.square(diff.reshape(n, tmax, -1)), axis=-1)
    d = jnp.where(jnp.arange(tmax)[None, :] < lengths[:, None], d, jnp.inf)
    episode, step = jnp.divmod(jnp.argmin(d).astype(jnp.int32), tmax)
    return episode, step, d[episode, step]


@functools.partial(jax.jit, static_argnames=("out_steps", "modes"))
def retrieve(
    queries: Array,
    features: Array,
    lengths: Array,
    trajectories: dict[str, Array],
    query_steps: Array,
    query_lengths: Array,
    out_steps: int,
    modes: tuple[tuple[str, str], ...],
) -> tuple[dict[str, Array], Array, Array]:
    """Retrieve and resample one training trajectory per query.

    queries: [Q, *F]; features: [N, Tmax, *F] (the training states in the same feature space);
    lengths: int [N]; trajectories: name -> [N, Tmax, *shape] (what is returned); query_steps,
    query_lengths: int [Q]; out_steps: static output length (>= every query length); modes:
    ((name, 'nearest' | 'linear'), ...) for every entry of ``trajectories``.
    Returns (name -> [Q, out_steps, *shape], index int32 [Q], squared distance [Q]).
    """
    how = dict(modes)
    if set(how) != set(trajectories):
        raise ValueError(f"modes name {sorted(how)}, trajectories {sorted(trajectories)}")

    def one(query, step, length):
        best, dist = nearest_trajectory(query, features, lengths, step, length)
        out = {
            name: resample(traj[best], lengths[best], out_steps, length, how[name])
            for name, traj in trajectories.items()
        }
        return out, best, dist

    return jax.vmap(one)(queries, query_steps, query_lengths)


# ----------------------------------------------------------------------------- experiment models


@dataclasses.dataclass(frozen=True)
class RetrievalIndex:
    """What a retrieval baseline searches, on the device (put there once, not per query).

    kind: 'pixel_nn' or 'latent_nn'; arrays: name -> [N, Tmax, *shape] training trajectories
    (stored units, model image size); lengths: int32 [N]; latents: condition key -> [N, Tmax, L]
    encodings of every training state; encode: (data, steps [E, Tmax] bool) -> encodings of the
    selected states (``episode`` [S], ``per_modality`` name -> [S, L], ``blended`` [S, L]), the
    DMBN's encoder (latent-NN only).
    """

    kind: str
    arrays: Mapping[str, Array]
    lengths: Array
    latents: Mapping[str, Array] = dataclasses.field(default_factory=dict)
    encode: Callable | None = None


def condition_key(w: Mapping[str, float]) -> str:
    """The observed modalities of availability ``w``, sorted and joined by '+'."""
    return "+".join(sorted(n for n, v in w.items() if v > 0))


def _query_features(index: RetrievalIndex, names, data, cond: np.ndarray, w: dict):
    """(queries [E, *F], training features [N, Tmax, *F]) for the observed modalities.

    pixel-NN compares stored values (uint8 images: the same order of distances as in [0, 1]
    units, a constant factor apart)."""
    seen = [n for n in names if w.get(n, 0.0) > 0]
    rows = np.arange(cond.shape[0])
    if index.kind == "pixel_nn":
        name = "image" if "image" in seen else seen[0]
        return np.asarray(data.arrays[name])[rows, cond], index.arrays[name]
    steps = np.zeros(np.asarray(data.t).shape, bool)
    steps[rows, cond] = True
    enc = index.encode(data, steps)
    order = np.argsort(enc.episode)  # one state per episode, in episode order
    query = enc.per_modality[seen[0]] if len(seen) == 1 else enc.blended
    return query[order], index.latents[condition_key(w)]


def retrieval_predict(
    index: RetrievalIndex,
    kinds: Mapping[str, str],
    data,
    cond: np.ndarray,
    w: Mapping[str, float],
) -> dict[str, np.ndarray]:
    """The retrieved trajectory of each episode of ``data`` (``arrays``, ``t`` [E, Tmax],
    ``lengths`` [E]) queried at its step ``cond`` [E] with availability ``w``.

    kinds: modality name -> 'image' | 'vector'. Returns name -> [E, Tmax, *shape] in raw units
    (images float [0, 1])."""
    queries, features = _query_features(index, list(kinds), data, np.asarray(cond), dict(w))
    modes = tuple((n, "nearest" if k == "image" else "linear") for n, k in sorted(kinds.items()))
    out, _, _ = retrieve(
        jnp.asarray(queries),
        features,
        index.lengths,
        {n: index.arrays[n] for n in kinds},
        jnp.asarray(cond, jnp.int32),
        jnp.asarray(data.lengths, jnp.int32),
        out_steps=int(np.asarray(data.t).shape[1]),
        modes=modes,
    )
    out = jax.device_get(out)
    return {
        n: np.asarray(x, np.float32) / 255.0 if kinds[n] == "image" else np.asarray(x)
        for n, x in out.items()
    }
