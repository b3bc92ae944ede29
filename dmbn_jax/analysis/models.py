"""Trained models for the experiments: restore (DMBN or MVAE), predict, encode.

Everything here calls the inference and training code (``dmbn_jax.inference``,
``dmbn_jax.baselines``, ``dmbn_jax.training``); this module only gives the two model families
one interface: ``predict_trajectories(model, data, cond, availability)`` -> whole trajectories in
raw units (images float in [0, 1], vectors in dataset units). Training a model for an
experiment is the entry points' job (experiments/cli.py); analyses receive `Model`s.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import pathlib
from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from dmbn_jax import inference
from dmbn_jax.baselines import mvae, retrieval
from dmbn_jax.model import DMBN, DMBNConfig
from dmbn_jax.model.modalities import (
    ModalitySpec,
    from_model_units,
    modality_specs_from_config,
    to_model_units,
)
from dmbn_jax.training import checkpoint as ckpt_lib
from dmbn_jax.training.mvae import trainer as mvae_train
from dmbn_jax.training.types import TrajectoryData

KINDS = ("dmbn", "mvae")
# Trained models, then the retrieval baselines (dmbn_jax.analysis.comparison), which answer the
# same queries from the training trajectories.
LABELS = {"dmbn": "DMBN", "mvae": "MVAE", "pixel_nn": "pixel-NN", "latent_nn": "latent-NN"}


@dataclasses.dataclass(frozen=True)
class Model:
    """A model ready for queries. config: the run's full config; params: its parameters
    (MVAE: {'net', 'stats'}); workdir: where it was restored from (None if built in memory)."""

    kind: str
    config: ml_collections.ConfigDict
    params: Any
    workdir: pathlib.Path | None = None

    @functools.cached_property
    def specs(self) -> dict[str, ModalitySpec]:
        return modality_specs_from_config(self.config.model)

    @functools.cached_property
    def dmbn_config(self) -> DMBNConfig:
        """The typed model config of a DMBN (built once per Model)."""
        if self.kind != "dmbn":
            raise ValueError(f"{self.label} has no DMBNConfig")
        return DMBNConfig.from_config(self.config.model)

    @property
    def label(self) -> str:
        return LABELS[self.kind]


@dataclasses.dataclass(frozen=True)
class Trainable:
    """What an experiment that trains its own models needs (latent, missing_modality): the run
    configs by kind, ``train(config, workdir) -> Model`` (the entry points' trainer, see
    experiments/cli.py) and the folder its runs go in."""

    configs: Mapping[str, ml_collections.ConfigDict]
    train: Callable[[ml_collections.ConfigDict, pathlib.Path], Model]
    runs_dir: pathlib.Path


def model_kind(config: ml_collections.ConfigDict) -> str:
    kind = str(config.model.get("name", "dmbn"))
    if kind not in KINDS:
        raise ValueError(f"unsupported model {kind!r}; the experiments know {list(KINDS)}")
    return kind


def load_model(workdir: str | os.PathLike, which: str = "best") -> Model:
    """Restore a training workdir (DMBN or MVAE, from its config.json)."""
    workdir = pathlib.Path(workdir)
    kind = model_kind(ckpt_lib.load_config(workdir))
    restore = inference.restore if kind == "dmbn" else mvae_train.restore
    config, params = restore(workdir, which=which)
    return Model(kind, config, jax.device_get(params), workdir)


# ----------------------------------------------------------------------------- predictions


def _available(specs: Mapping[str, ModalitySpec], availability: Mapping[str, float]) -> dict:
    unknown = sorted(set(availability) - set(specs))
    if unknown:
        raise ValueError(f"availability names unknown modalities {unknown}; have {list(specs)}")
    w = {n: float(availability.get(n, 0.0)) for n in specs}
    if any(v < 0 for v in w.values()) or not any(v > 0 for v in w.values()):
        raise ValueError(f"availability must be >= 0 with at least one modality > 0, got {w}")
    return w


def predict_trajectories(
    model: Model,
    data: TrajectoryData,
    cond: np.ndarray,
    availability: Mapping[str, float],
    cond_t: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Whole trajectories conditioned on ONE step per episode.

    data: numpy TrajectoryData [E, Tmax, ...] in stored units at the model's image size; cond:
    int [E] conditioning steps; availability: name -> w (missing names 0). DMBN observes the
    modalities with w > 0 at their step and decodes every step of data.t in one call (p = 1/M);
    the MVAE rolls out forward and backward from that step, modalities with w = 0 missing; a
    retrieval baseline returns its nearest training trajectory (dmbn_jax.baselines.retrieval).
    Returns name -> mean [E, Tmax, *shape] in raw units (images float in [0, 1]).
    cond_t [E] (DMBN only): the times the observations are given at instead of data.t at cond
    (a control of the time cue; the times it decodes at stay data.t).
    """
    w = _available(model.specs, availability)
    cond = np.asarray(cond, np.int32)
    if cond.shape != (data.t.shape[0],):
        raise ValueError(f"cond must be [{data.t.shape[0]}], got {cond.shape}")
    if cond_t is not None and model.kind != "dmbn":
        raise ValueError(f"cond_t is only for DMBN models, not {model.kind!r}")
    if model.kind == "dmbn":
        return _dmbn_predict(model, data, cond, w, cond_t)
    if model.kind == "mvae":
        return _mvae_predict(model, data, cond, w)
    kinds = {n: s.kind for n, s in model.specs.items()}
    return retrieval.retrieval_predict(model.params, kinds, data, cond, w)


def _dmbn_predict(
    model: Model, data: TrajectoryData, cond: np.ndarray, w: dict, cond_t=None
) -> dict:
    rows = np.arange(cond.shape[0])
    t = np.asarray(data.t, np.float32)
    seen = t[rows, cond] if cond_t is None else np.asarray(cond_t, np.float32)
    observations = {
        n: (seen[:, None], np.asarray(data.arrays[n])[rows, cond][:, None])
        for n, v in w.items()
        if v > 0
    }
    out = inference.predict_batch(model.params, model.dmbn_config, observations, w, t)
    return {n: mean for n, (mean, _) in out.items()}


def _rollout_options(config: ml_collections.ConfigDict) -> tuple[float, float, bool]:
    """(mask_value, drop_value, clip) of an MVAE run's config.model."""
    m = config.model
    return float(m.mask_value), float(m.drop_value), bool(m.clip)


@functools.lru_cache(maxsize=8)
def _mvae_rollout_fn(net: mvae.MVAE, options: tuple[float, float, bool], length: int):
    """jit(vmap(rollout)) for one MVAE module (hashable), rollout options and trajectory
    length (cached)."""
    kwargs = dict(zip(("mask_value", "drop_value", "clip"), options, strict=True))

    def one(params, obs, c, avail):
        return mvae.rollout(net, params["net"], params["stats"], obs, c, length, avail, **kwargs)

    return jax.jit(jax.vmap(one, in_axes=(None, 0, 0, 0)))


def _mvae_predict(model: Model, data: TrajectoryData, cond: np.ndarray, w: dict) -> dict:
    specs = model.specs
    e, tmax = data.t.shape
    rows = np.arange(e)
    obs = {n: jnp.asarray(np.asarray(data.arrays[n])[rows, cond]) for n in specs}
    avail = {n: jnp.full((e,), w[n] > 0) for n in specs}
    net = mvae_train.build(model.config)
    fn = _mvae_rollout_fn(net, _rollout_options(model.config), int(tmax))
    out = jax.device_get(fn(model.params, obs, jnp.asarray(cond), avail))
    return {
        n: np.asarray(x) if specs[n].kind == "image" else np.asarray(from_model_units(n, specs, x))
        for n, x in out.items()
    }


# ----------------------------------------------------------------------------- encodings


@functools.lru_cache(maxsize=8)
def _encode_fn(model_config: DMBNConfig):
    """Jitted (params, obs, t) -> (per-modality encodings, blended R) of single states."""
    net = DMBN(model_config)
    m = len(model_config.modalities)

    def fn(params, obs, t):
        b = t.shape[0]
        obs = {n: x[:, None] for n, x in obs.items()}
        obs_t = t[:, None]
        mask = {n: jnp.ones((b, 1), bool) for n in obs}
        per = net.apply({"params": params}, obs, obs_t, mask, method=DMBN.encode)
        w = jnp.ones((b, m), jnp.float32)
        p = jnp.full((b, m), 1.0 / m, jnp.float32)
        blended = net.apply({"params": params}, obs, obs_t, mask, w, p, method=DMBN.represent)
        return {n: z[:, 0] for n, z in per.items()}, blended

    return jax.jit(fn)


@dataclasses.dataclass(frozen=True)
class Encodings:
    """Encodings of single states. per_modality: name -> [S, L] (R^m_i of that state alone);
    blended: [S, L] (R of all modalities of the state, w = 1, p = 1/M); episode, step: int [S]
    (position of the episode in the data, step within it); t: float [S]."""

    per_modality: dict[str, np.ndarray]
    blended: np.ndarray
    episode: np.ndarray
    step: np.ndarray
    t: np.ndarray


def encode_states(
    model: Model, data: TrajectoryData, steps: np.ndarray | None = None, chunk: int = 256
) -> Encodings:
    """DMBN encodings of every valid state (or of the boolean [N, Tmax] `steps` selection).

    States are processed in fixed-size chunks (the last padded) so one compile serves all.
    """
    if model.kind != "dmbn":
        raise ValueError(f"encodings are defined for DMBN models, not {model.kind!r}")
    lengths = np.asarray(data.lengths)
    mask = np.arange(data.t.shape[1])[None, :] < lengths[:, None]
    if steps is not None:
        steps = np.asarray(steps, bool)
        if steps.shape != mask.shape:
            raise ValueError(f"steps must be [N, Tmax] = {mask.shape}, got {steps.shape}")
        mask = mask & steps
    episode, step = np.nonzero(mask)
    if episode.size == 0:
        raise ValueError("no states selected to encode")
    specs = model.specs
    fn = _encode_fn(model.dmbn_config)
    t_all = np.asarray(data.t, np.float32)[episode, step]
    per: dict[str, list[np.ndarray]] = {n: [] for n in specs}
    blended = []
    size = min(chunk, episode.size)
    for start in range(0, episode.size, size):
        idx = np.arange(start, start + size)
        idx = np.where(idx < episode.size, idx, episode.size - 1)
        raw = {n: np.asarray(data.arrays[n])[episode[idx], step[idx]] for n in specs}
        obs = {n: to_model_units(n, specs, x) for n, x in raw.items()}
        z, r = jax.device_get(fn(model.params, obs, jnp.asarray(t_all[idx])))
        valid = min(size, episode.size - start)
        for n in specs:
            per[n].append(np.asarray(z[n])[:valid])
        blended.append(np.asarray(r)[:valid])
    return Encodings(
        per_modality={n: np.concatenate(v) for n, v in per.items()},
        blended=np.concatenate(blended),
        episode=episode.astype(np.int64),
        step=step.astype(np.int64),
        t=t_all,
    )
