"""DMBN's whole-trajectory evaluation program (the protocol: training/evaluate.py).

Conditioned on ONE observation per episode (its conditioning step), with each modality alone
and with all (w one-hot or 1, p = 1/M), DMBN decodes every step of the trajectory in one call;
per episode: '<cond>/<modality>_mse' (images per pixel value in [0, 1], vectors per value in
raw units) and '<cond>/nll', the loss-weighted whole-trajectory NLL in model units.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import jax
import jax.numpy as jnp

from dmbn_jax.model import gaussian_nll, to_model_units
from dmbn_jax.model.modalities import ModalitySpec
from dmbn_jax.training.evaluate import condition_sets, squared_error
from dmbn_jax.training.types import TrajectoryData

LOSS_KEY = "nll"  # evaluate_trajectories(..., loss_key=LOSS_KEY) averages '<cond>/nll'


def make_eval_chunk(model, specs: Mapping[str, ModalitySpec]) -> Callable:
    """Jitted (params, data chunk, cond [E]) -> name -> per-episode values [E].

    Keys: '<cond>/<modality>_mse' and '<cond>/nll' for every conditioning set.
    """
    names = tuple(specs)
    sets = condition_sets(names)
    m = len(names)

    def chunk(params, data: TrajectoryData, cond: jax.Array) -> dict:
        e, tmax = data.t.shape
        rows = jnp.arange(e)
        mask = jnp.arange(tmax)[None, :] < data.lengths[:, None]
        count = jnp.maximum(jnp.sum(mask, axis=1), 1)
        obs = {n: to_model_units(n, specs, data.arrays[n][rows, cond])[:, None] for n in names}
        obs_t = data.t[rows, cond][:, None]
        obs_mask = {n: jnp.ones((e, 1), bool) for n in names}
        targets = {n: to_model_units(n, specs, data.arrays[n]) for n in names}
        p = jnp.full((e, m), 1.0 / m, jnp.float32)
        out = {}
        for cname, w in sets.items():
            w_b = jnp.broadcast_to(jnp.asarray(w), (e, m))
            pred = model.apply({"params": params}, obs, obs_t, obs_mask, w_b, p, data.t)
            pred = jax.tree.map(lambda x: x.astype(jnp.float32), pred)
            nll = 0.0
            for n in names:
                mean, std = pred[n]
                mse = squared_error(specs[n], n, mean, data.arrays[n])
                out[f"{cname}/{n}_mse"] = jnp.sum(jnp.where(mask, mse, 0.0), axis=1) / count
                per = gaussian_nll(mean, std, targets[n], mask, specs[n].loss_positions)
                nll = nll + specs[n].loss_weight * per
            out[f"{cname}/nll"] = nll
        return out

    return jax.jit(chunk)
