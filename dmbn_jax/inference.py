"""Inference with a trained DMBN: restore a workdir, predict whole trajectories.

Observations are given per modality as ``(t [N], values [N, *shape])`` or, padded,
``(t [N], values [N, *shape], mask [N] bool)``; modalities may differ in N and times, and
may be left out. Values are raw: images uint8 (or float in [0, 1]), vectors in dataset units.
Outputs are raw too: images float in [0, 1] (mean and std; ``image_uint8=True`` gives uint8
means), vectors in dataset units (the model's scale undone).

All query times of a chunk of observation sets go through ONE jitted call (`predict_fn`,
cached per ``DMBNConfig``); ``predict_batch`` splits many sets into chunks of at most
``max_frames`` query frames (sets x query times), padding the last chunk so every chunk reuses
one compiled program.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from dmbn_jax.model import (
    DMBN,
    DMBNConfig,
    ModalitySpec,
    dummy_inputs,
    from_model_units,
    std_from_model_units,
    to_model_units,
)
from dmbn_jax.training import checkpoint as ckpt_lib

Prediction = dict[str, tuple[np.ndarray, np.ndarray]]
# Query frames (sets x times) per jitted call: 256 sets x 100 steps at 128x128 exhausted an 80 GB
# H100 in one call; 4096 frames need a few GB.
MAX_FRAMES_PER_CALL = 4096


def restore(
    workdir: str | os.PathLike, which: str = "best"
) -> tuple[ml_collections.ConfigDict, Any]:
    """(config, params) of a training workdir; which: 'best' (latest if none) or 'latest'."""
    config = ckpt_lib.load_config(workdir)
    model_config = DMBNConfig.from_config(config.model)
    template = jax.eval_shape(
        lambda: DMBN(model_config).init(jax.random.PRNGKey(0), *dummy_inputs(model_config))
    )["params"]
    checkpointer = ckpt_lib.Checkpointer(workdir, keep=int(config.train.keep_checkpoints))
    try:
        _, params = checkpointer.restore_params(template, which=which)
    finally:
        checkpointer.close()
    return config, params


def model_config_of(config) -> DMBNConfig:
    """The DMBNConfig of a run's config, of its ``model`` section, or a DMBNConfig itself."""
    if isinstance(config, DMBNConfig):
        return config
    return DMBNConfig.from_config(config.model if "model" in config else config)


@functools.lru_cache(maxsize=16)
def predict_fn(model_config: DMBNConfig, image_uint8: bool = False):
    """The jitted model call of one model config: (params, obs, obs_t, obs_mask, w, p, t_query)
    in model units -> name -> (mean, std) in raw units (images: float in [0, 1], or uint8
    means with ``image_uint8``). Units are converted on the device (uint8 image means cut the
    transfer to the host 4x)."""
    model = DMBN(model_config)
    specs = model_config.specs

    def fn(params, obs, obs_t, obs_mask, w, p, t_query):
        out = model.apply({"params": params}, obs, obs_t, obs_mask, w, p, t_query)
        out = jax.tree.map(lambda x: x.astype(jnp.float32), out)
        raw = {}
        for name, (mean, std) in out.items():
            if specs[name].kind == "image":
                raw[name] = (from_model_units(name, specs, mean) if image_uint8 else mean, std)
            else:
                raw[name] = (
                    from_model_units(name, specs, mean),
                    std_from_model_units(name, specs, std),
                )
        return raw

    return jax.jit(fn)


def _obs_model_units(spec: ModalitySpec, values: np.ndarray) -> np.ndarray:
    """Raw observation values -> model units (float32): ``to_model_units``, except that float
    images are taken as already in [0, 1]."""
    values = np.asarray(values)
    if spec.kind == "image" and values.dtype != np.uint8:
        return values.astype(np.float32)
    return np.asarray(to_model_units(spec.name, spec, values))


def _availability(specs: Mapping[str, ModalitySpec], availability, batch: int) -> np.ndarray:
    """w [S, M] from an [M] / [S, M] array or a dict name -> weight (missing names: 0)."""
    names = list(specs)
    if isinstance(availability, Mapping):
        unknown = sorted(set(availability) - set(names))
        if unknown:
            raise ValueError(f"availability names unknown modalities {unknown}; model has {names}")
        availability = [float(availability.get(n, 0.0)) for n in names]
    w = np.asarray(availability, np.float32)
    if w.ndim == 1:
        w = np.broadcast_to(w, (batch, len(names)))
    if w.shape != (batch, len(names)):
        raise ValueError(
            f"availability must be [M] or [S, M] = [{batch}, {len(names)}], got {w.shape}"
        )
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError("availability must be finite and >= 0")
    return np.ascontiguousarray(w)


def pack_observations(
    specs: Mapping[str, ModalitySpec], observations: Mapping[str, Sequence]
) -> tuple[dict, np.ndarray, dict]:
    """Per-modality observation sets -> the model's shared-slot form.

    observations: name -> (t, values[, mask]) with t [S, N_m], values [S, N_m, *shape],
    mask [S, N_m] bool. Modality m gets its own N_m slots; other
    modalities' masks are False there. Returns (obs name -> [S, N, *shape] model units,
    obs_t [S, N], obs_mask name -> [S, N] bool), N = sum_m N_m.
    """
    unknown = sorted(set(observations) - set(specs))
    if unknown:
        raise ValueError(f"observations name unknown modalities {unknown}; model has {list(specs)}")
    if not observations:
        raise ValueError("no observations given")
    parts = []
    for name, item in observations.items():
        if len(item) not in (2, 3):
            raise ValueError(f"observations[{name!r}] must be (t, values) or (t, values, mask)")
        t, values = np.asarray(item[0], np.float32), np.asarray(item[1])
        mask = np.ones(t.shape, bool) if len(item) == 2 else np.asarray(item[2], bool)
        spec = specs[name]
        if t.ndim != 2 or values.shape != (*t.shape, *spec.shape) or mask.shape != t.shape:
            raise ValueError(
                f"observations[{name!r}]: t [S, N], values [S, N, *{spec.shape}], mask [S, N] "
                f"expected, got {t.shape}, {values.shape}, {mask.shape}"
            )
        parts.append((name, t, _obs_model_units(spec, values), mask))
    s = parts[0][1].shape[0]
    if any(p[1].shape[0] != s for p in parts):
        raise ValueError("observation sets of different modalities differ in S")
    n_total = sum(p[1].shape[1] for p in parts)
    obs_t = np.concatenate([p[1] for p in parts], axis=1)
    obs, obs_mask, start = {}, {}, 0
    for name, spec in specs.items():
        obs[name] = np.zeros((s, n_total, *spec.shape), np.float32)
        obs_mask[name] = np.zeros((s, n_total), bool)
    for name, t, values, mask in parts:
        n = t.shape[1]
        obs[name][:, start : start + n] = values
        obs_mask[name][:, start : start + n] = mask
        start += n
    return obs, obs_t, obs_mask


def _take(tree, index):
    """Rows ``index`` (an index array or slice) of every array in ``tree``."""
    return jax.tree.map(lambda x: np.asarray(x)[index], tree)


def predict_batch(
    params,
    config: ml_collections.ConfigDict | DMBNConfig,
    observations: Mapping[str, Sequence],
    availability,
    query_times,
    *,
    blend=None,
    image_uint8: bool = False,
    max_frames: int = MAX_FRAMES_PER_CALL,
    to_host: bool = True,
) -> Prediction:
    """Predict S observation sets at once (in chunks of max(1, max_frames // Q) sets per call).

    observations: name -> (t [S, N_m], values [S, N_m, *shape][, mask [S, N_m]]);
    availability: [M], [S, M] or dict name -> w; query_times: [Q] (shared) or [S, Q] in [0, 1];
    blend: p [M] or [S, M] (default 1/M, the paper's test setting).
    Returns name -> (mean [S, Q, *shape], std [S, Q, *shape]) in raw units: numpy arrays, or
    with ``to_host=False`` device arrays (returned as soon as they are dispatched; 100 frames of
    128x128 float32 means and stds are 39 MB, whose copy to the host takes longer than the
    prediction on a GPU).
    """
    model_config = model_config_of(config)
    specs = model_config.specs
    obs, obs_t, obs_mask = pack_observations(specs, observations)
    s, m = obs_t.shape[0], len(specs)
    w = _availability(specs, availability, s)
    p = np.full((s, m), 1.0 / m, np.float32) if blend is None else np.asarray(blend, np.float32)
    p = np.broadcast_to(p, (s, m))
    q = np.asarray(query_times, np.float32)
    q = np.broadcast_to(q, (s, q.shape[-1])) if q.ndim == 1 else q
    if q.shape[0] != s or q.ndim != 2:
        raise ValueError(f"query_times must be [Q] or [S, Q] with S = {s}, got {q.shape}")
    seen = np.stack([obs_mask[n].any(axis=1) for n in specs], axis=1)
    dead = ~np.any(w * p * seen > 0, axis=1)
    if dead.any():
        raise ValueError(
            f"observation sets {np.flatnonzero(dead)[:10].tolist()} have no available modality "
            "with observations (availability * blend is 0 wherever there are observations)"
        )
    if max_frames < 1:
        raise ValueError(f"max_frames must be >= 1, got {max_frames}")
    fn = predict_fn(model_config, bool(image_uint8))
    args = (obs, obs_t, obs_mask, w, p, q)
    chunk = min(s, max(1, max_frames // q.shape[1]))
    parts, pending = [], None
    for start in range(0, s, chunk):
        # The last chunk is padded with copies of its last set (one compiled shape), then cut.
        idx = np.minimum(np.arange(start, start + chunk), s - 1)
        out = fn(params, *(args if chunk == s else _take(args, idx)))  # dispatched, not awaited
        valid = slice(min(chunk, s - start))
        if not to_host:
            parts.append(out if chunk == s else jax.tree.map(lambda x, v=valid: x[v], out))
            continue
        if pending is not None:  # copy the previous chunk while this one computes
            parts.append(_take(jax.device_get(pending[0]), pending[1]))
        pending = (out, valid)
    if to_host:
        parts.append(_take(jax.device_get(pending[0]), pending[1]))
    concat = np.concatenate if to_host else jnp.concatenate
    out = parts[0] if len(parts) == 1 else jax.tree.map(lambda *xs: concat(xs), *parts)
    return {n: (mean, std) for n, (mean, std) in out.items()}


def predict(
    params,
    config: ml_collections.ConfigDict | DMBNConfig,
    observations: Mapping[str, Sequence],
    availability,
    query_times,
    *,
    blend=None,
    image_uint8: bool = False,
) -> Prediction:
    """One observation set: name -> (t [N_m], values [N_m, *shape][, mask [N_m]]).

    availability: [M] or dict name -> w (model order = sorted names); query_times [Q] in [0, 1].
    Returns name -> (mean [Q, *shape], std [Q, *shape]) in raw units.
    """
    batched = {n: tuple(np.asarray(a)[None] for a in item) for n, item in observations.items()}
    w = availability if isinstance(availability, Mapping) else np.asarray(availability)[None]
    p = None if blend is None else np.asarray(blend)[None]
    q = np.asarray(query_times, np.float32)[None]
    out = predict_batch(params, config, batched, w, q, blend=p, image_uint8=image_uint8)
    return {n: (mean[0], std[0]) for n, (mean, std) in out.items()}
