"""Inference with a trained DMBN: restore a workdir, predict whole trajectories.

Observations are given per modality as ``(t [N], values [N, *shape])`` or, padded,
``(t [N], values [N, *shape], mask [N] bool)``; modalities may differ in N and times, and
may be left out. Values are raw: images uint8 (or float in [0, 1]), vectors in dataset units.
Outputs are raw too: images float in [0, 1] (mean and std; ``image_uint8=True`` gives uint8
means), vectors in dataset units (the model's scale undone).

Inputs are checked before anything is compiled, each error naming the argument (and, for
`predict`, in its unbatched shapes): modality names, shapes, observed times and query times
finite and in [0, 1], observed values finite, images uint8 or float in [0, 1] (a float image
in 0-255 is an error, not a silent blow-up), at least one query time. Padded (masked-out)
slots may hold anything: they are zeroed.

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

Prediction = dict[str, tuple[np.ndarray, np.ndarray | None]]  # std None with stds=False
# Query frames (sets x times) per jitted call: 256 sets x 100 steps at 128x128 exhausted an 80 GB
# H100 in one call; 4096 frames need a few GB.
MAX_FRAMES_PER_CALL = 4096
RESTORE_TRIES = 3  # reads of a workdir in which another process trains (steps come and go)


def restore(
    workdir: str | os.PathLike, which: str = "best"
) -> tuple[ml_collections.ConfigDict, Any]:
    """(config, params) of a training workdir; which: 'best' (latest if none) or 'latest'."""
    config = ckpt_lib.load_config(workdir)
    template = params_template(DMBNConfig.from_config(config.model))
    for attempt in range(RESTORE_TRIES):  # again if a training there rotated steps away
        try:
            with ckpt_lib.quiet_orbax():
                checkpointer = ckpt_lib.Checkpointer(workdir, int(config.train.keep_checkpoints))
            try:
                return config, checkpointer.restore_params(template, which=which)[1]
            finally:
                checkpointer.close()
        except (ckpt_lib.CheckpointError, FileNotFoundError):  # e.g. a step gone mid-listing
            if attempt == RESTORE_TRIES - 1 or not ckpt_lib.has_checkpoint(workdir):
                raise
    raise AssertionError("unreachable")


@functools.lru_cache(maxsize=16)
def params_template(model_config: DMBNConfig):
    """The shapes and dtypes of the parameters of ``model_config`` (jax.ShapeDtypeStruct)."""
    return jax.eval_shape(
        lambda: DMBN(model_config).init(jax.random.PRNGKey(0), *dummy_inputs(model_config))
    )["params"]


def check_params(params, model_config: DMBNConfig) -> None:
    """ValueError naming the first parameter that ``model_config``'s model does not have, lacks,
    or has with another shape (params of another model or config), before anything compiles."""
    want = {jax.tree_util.keystr(k): v for k, v in _leaves(params_template(model_config))}
    try:
        have = {jax.tree_util.keystr(k): v for k, v in _leaves(params)}
    except TypeError as err:
        raise ValueError(f"params must be a tree of arrays ({err})") from None
    for name in sorted(set(want) | set(have)):
        if name not in have:
            problem = "is missing"
        elif name not in want:
            problem = "is not a parameter of this model"
        elif tuple(np.shape(have[name])) != tuple(want[name].shape):
            problem = f"has shape {tuple(np.shape(have[name]))}, this model's is {want[name].shape}"
        else:
            continue
        raise ValueError(
            f"params do not fit the config's model: params{name} {problem} (params of "
            "another run or config? restore(workdir) gives both of one run)"
        )


def _leaves(tree) -> list:
    return jax.tree_util.tree_flatten_with_path(tree)[0]


def model_config_of(config) -> DMBNConfig:
    """The DMBNConfig of a run's config, of its ``model`` section, or a DMBNConfig itself."""
    if isinstance(config, DMBNConfig):
        return config
    return DMBNConfig.from_config(config.model if "model" in config else config)


@functools.lru_cache(maxsize=16)
def predict_fn(model_config: DMBNConfig, image_uint8: bool = False, stds: bool = True):
    """The jitted model call of one model config: (params, obs, obs_t, obs_mask, w, p, t_query)
    in model units -> name -> (mean, std) in raw units (images: float in [0, 1], or uint8
    means with ``image_uint8``; std None for every modality without ``stds``). Units are
    converted on the device (uint8 image means cut the transfer to the host 4x, leaving the
    stds out another 2x)."""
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
            raw[name] = raw[name] if stds else (raw[name][0], None)
        return raw

    return jax.jit(fn)


def _obs_model_units(spec: ModalitySpec, values: np.ndarray) -> np.ndarray:
    """Raw observation values -> model units (float32): ``to_model_units``, except that float
    images are taken as already in [0, 1]."""
    values = np.asarray(values)
    if spec.kind == "image" and values.dtype != np.uint8:
        return values.astype(np.float32)
    return np.asarray(to_model_units(spec.name, spec, values))


def _numeric(x, what: str) -> np.ndarray:
    arr = np.asarray(x)
    if arr.dtype == object or not (
        np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.bool_)
    ):
        raise ValueError(f"{what} must be numbers, got dtype {arr.dtype}")
    return arr


def _check_times(t: np.ndarray, what: str) -> None:
    """Times (already selected where observed) must be finite and in [0, 1]."""
    if t.size and not np.all(np.isfinite(t)):
        raise ValueError(f"{what} contain NaN or inf")
    if t.size and (t.min() < 0.0 or t.max() > 1.0):
        raise ValueError(
            f"{what} must be in [0, 1] (normalised time: step / (episode length - 1)), got "
            f"{float(t.min()):.4g} .. {float(t.max()):.4g}"
        )


def _check_item(name: str, item, spec: ModalitySpec, batched: bool):
    """(t float32 [S, N], values [S, N, *shape], mask bool [S, N]) of one modality's
    observations, checked; padded slots zeroed. ``batched``: shapes as predict_batch takes
    them ([S, N, ...]), else as predict does ([N, ...], S = 1 added here)."""
    where = f"observations[{name!r}]"
    lead = "S, N" if batched else "N"
    if not isinstance(item, Sequence) or isinstance(item, str) or len(item) not in (2, 3):
        raise ValueError(f"{where} must be (t, values) or (t, values, mask)")
    t = _numeric(item[0], f"{where} times").astype(np.float32)
    values = _numeric(item[1], f"{where} values")
    mask = np.ones(t.shape, bool) if len(item) == 2 else np.asarray(item[2], bool)
    want = t.ndim == (2 if batched else 1)
    if not want or values.shape != (*t.shape, *spec.shape) or mask.shape != t.shape:
        raise ValueError(
            f"{where}: t [{lead}], values [{lead}, *{spec.shape}], mask [{lead}] expected, got "
            f"{t.shape}, {values.shape}, {mask.shape}"
        )
    if not batched:
        t, values, mask = t[None], values[None], mask[None]
    _check_times(t[mask], f"{where} times")
    seen = values[mask]
    if spec.kind == "image" and values.dtype != np.uint8:
        if not np.issubdtype(values.dtype, np.floating):
            raise ValueError(
                f"{where} images must be uint8 (0-255) or float in [0, 1], got {values.dtype}"
            )
        if seen.size and not np.all(np.isfinite(seen)):
            raise ValueError(f"{where} images contain NaN or inf")
        if seen.size and (seen.min() < 0.0 or seen.max() > 1.0):
            raise ValueError(
                f"{where} float images must be in [0, 1], got {float(seen.min()):.4g} .. "
                f"{float(seen.max()):.4g} (0-255 images: pass them as uint8)"
            )
    elif seen.size and not np.all(np.isfinite(seen)):
        raise ValueError(f"{where} values contain NaN or inf")
    if not mask.all():  # padding may hold anything: it must not reach the model
        t = np.where(mask, t, 0.0).astype(np.float32)
        keep = mask.reshape(*mask.shape, *([1] * len(spec.shape)))
        values = np.where(keep, values, np.zeros((), values.dtype))
    return t, values, mask


def check_query_times(query_times, batched: bool = True) -> np.ndarray:
    """float32 query times ([Q] or, batched, [S, Q]): finite, in [0, 1], Q >= 1."""
    q = _numeric(query_times, "query_times").astype(np.float32)
    shape = "[Q] or [S, Q]" if batched else "[Q]"
    if q.ndim not in ((1, 2) if batched else (1,)):
        raise ValueError(f"query_times must be {shape}, got shape {q.shape}")
    if q.shape[-1] == 0:
        raise ValueError("query_times is empty: give at least one time in [0, 1] to predict at")
    _check_times(q, "query_times")
    return q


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


def _blend(blend, s: int, m: int) -> np.ndarray:
    """p [S, M] from an [M] / [S, M] blend: finite, >= 0."""
    p = _numeric(blend, "blend").astype(np.float32)
    if p.shape not in ((m,), (s, m)):
        raise ValueError(f"blend must be [M] or [S, M] = [{s}, {m}], got {p.shape}")
    if not np.all(np.isfinite(p)) or np.any(p < 0):
        raise ValueError("blend must be finite and >= 0")
    return np.ascontiguousarray(np.broadcast_to(p, (s, m)))


def pack_observations(
    specs: Mapping[str, ModalitySpec], observations: Mapping[str, Sequence]
) -> tuple[dict, np.ndarray, dict]:
    """Per-modality observation sets -> the model's shared-slot form.

    observations: name -> (t, values[, mask]) with t [S, N_m], values [S, N_m, *shape],
    mask [S, N_m] bool. Modality m gets its own N_m slots; other
    modalities' masks are False there. Returns (obs name -> [S, N, *shape] model units,
    obs_t [S, N], obs_mask name -> [S, N] bool), N = sum_m N_m.
    """
    return _pack(specs, _checked(specs, observations, batched=True))


def _checked(specs, observations: Mapping[str, Sequence], batched: bool) -> list:
    """[(name, t, values, mask)] of checked observations (see `_check_item`)."""
    if not isinstance(observations, Mapping):
        raise ValueError("observations must be a dict name -> (t, values[, mask])")
    unknown = sorted(set(observations) - set(specs))
    if unknown:
        raise ValueError(f"observations name unknown modalities {unknown}; model has {list(specs)}")
    if not observations:
        raise ValueError("no observations given")
    return [
        (name, *_check_item(name, item, specs[name], batched))
        for name, item in observations.items()
    ]


def _pack(specs, checked: list) -> tuple[dict, np.ndarray, dict]:
    parts = [
        (name, t, _obs_model_units(specs[name], values), mask) for name, t, values, mask in checked
    ]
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
    stds: bool = True,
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
    prediction on a GPU). What a caller that only shows images needs is less:
    ``image_uint8=True`` (uint8 image means, 4.9 MB) and ``stds=False`` (std None for every
    modality, not computed or copied), together 8x fewer bytes.
    """
    model_config = model_config_of(config)
    specs = model_config.specs
    check_params(params, model_config)
    obs, obs_t, obs_mask = pack_observations(specs, observations)
    s, m = obs_t.shape[0], len(specs)
    w = _availability(specs, availability, s)
    p = np.full((s, m), 1.0 / m, np.float32) if blend is None else _blend(blend, s, m)
    q = check_query_times(query_times)
    q = np.broadcast_to(q, (s, q.shape[-1])) if q.ndim == 1 else q
    if q.shape[0] != s:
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
    fn = predict_fn(model_config, bool(image_uint8), bool(stds))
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
    specs = model_config_of(config).specs
    checked = _checked(specs, observations, batched=False)  # errors in the shapes given here
    batched = {name: (t, values, mask) for name, t, values, mask in checked}
    q = check_query_times(query_times, batched=False)[None]
    if not isinstance(availability, Mapping):
        w = _numeric(availability, "availability")
        if w.shape != (len(specs),):
            raise ValueError(f"availability must be [M] = [{len(specs)}], got {w.shape}")
        availability = w[None]
    if blend is not None:
        p = _numeric(blend, "blend")
        if p.shape != (len(specs),):
            raise ValueError(f"blend must be [M] = [{len(specs)}], got {p.shape}")
        blend = p[None]
    out = predict_batch(
        params, config, batched, availability, q, blend=blend, image_uint8=image_uint8
    )
    return {n: (mean[0], std[0]) for n, (mean, std) in out.items()}
