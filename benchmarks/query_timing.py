"""Speed of whole-trajectory prediction: DMBN's one-shot query vs the MVAE's rollout.

DMBN decodes all T target times of a trajectory in one batched call (no dependence between
steps); the MVAE must run T - 1 model calls one after the other (each step's input is the
previous step's output). Both are timed as jitted functions on random parameters
(``random_params``: speed does not depend on the values), after a compile call, with
``block_until_ready``:
- 'dmbn query': ``DMBN.apply`` on one observation per trajectory and T target times;
- 'dmbn predict_batch': ``dmbn_jax.inference.predict_batch`` end to end (host inputs and
  outputs included), the call the experiments use: float32 means and stds, and uint8 image
  means without stds (``image_uint8=True, stds=False``), each with the MB brought to the host
  (``host_mb``);
- 'mvae rollout': ``jit(vmap(mvae.rollout_normalized))`` from the middle step, forward and back.
"""

from __future__ import annotations

import functools
import statistics
import time
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from dmbn_jax.baselines import mvae
from dmbn_jax.inference import predict_batch
from dmbn_jax.model import DMBN, DMBNConfig, dummy_inputs


def random_params(init, seed: int):
    """Parameters shaped like ``init()``'s (traced with eval_shape, never compiled): kernels
    normal / sqrt(fan in), 1-D leaves (biases) zero."""
    rng = np.random.default_rng(seed)

    def leaf(x):
        if len(x.shape) < 2:
            return jnp.zeros(x.shape, x.dtype)
        fan_in = int(np.prod(x.shape[:-1]))
        return jnp.asarray(rng.normal(size=x.shape) / np.sqrt(fan_in), x.dtype)

    return jax.tree.map(leaf, jax.eval_shape(init))


def time_calls(fn: Callable[[], object], repeats: int) -> tuple[float, list[float]]:
    """(seconds of the first call (compile + run), seconds of each of `repeats` further calls)."""
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    start = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - start
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - start)
    return first, times


def _dmbn_inputs(model_config: DMBNConfig, batch: int, horizon: int, rng: np.random.Generator):
    specs = model_config.specs
    obs = {
        n: jnp.asarray(rng.uniform(size=(batch, 1, *s.shape)), jnp.float32)
        for n, s in specs.items()
    }
    obs_t = jnp.full((batch, 1), 0.5, jnp.float32)
    mask = {n: jnp.ones((batch, 1), bool) for n in specs}
    m = len(specs)
    w = jnp.ones((batch, m), jnp.float32)
    p = jnp.full((batch, m), 1.0 / m, jnp.float32)
    t = jnp.broadcast_to(jnp.linspace(0.0, 1.0, horizon, dtype=jnp.float32), (batch, horizon))
    return obs, obs_t, mask, w, p, t


def host_bytes(prediction) -> int:
    """Bytes of the arrays a prediction brought to the host (stds left out count 0)."""
    return sum(x.nbytes for x in jax.tree.leaves(prediction))


def dmbn_rows(config: ml_collections.ConfigDict, batches, horizon, repeats, seed) -> list[dict]:
    model_config = DMBNConfig.from_config(config.model)
    model = DMBN(model_config)
    params = random_params(
        lambda: model.init(jax.random.key(0), *dummy_inputs(model_config))["params"], seed
    )
    apply = jax.jit(lambda prm, *a: model.apply({"params": prm}, *a))
    specs = model_config.specs
    queries = np.linspace(0.0, 1.0, horizon, dtype=np.float32)
    ones = np.ones(len(specs), np.float32)  # w: every modality available
    rows = []
    for b in batches:
        rng = np.random.default_rng(seed)
        inputs = _dmbn_inputs(model_config, b, horizon, rng)
        rows.append(
            _row(
                "DMBN",
                "query (DMBN.apply)",
                b,
                horizon,
                *time_calls(lambda inputs=inputs: apply(params, *inputs), repeats),
            )
        )
        raw = {
            n: (
                np.full((b, 1), 0.5, np.float32),
                rng.integers(0, 256, (b, 1, *s.shape), dtype=np.uint8)
                if s.kind == "image"
                else rng.normal(size=(b, 1, *s.shape)).astype(np.float32),
            )
            for n, s in specs.items()
        }
        for method, kwargs in (
            ("predict_batch (host in/out)", {}),
            ("predict_batch (uint8 image means only)", dict(image_uint8=True, stds=False)),
        ):
            call = functools.partial(predict_batch, params, config, raw, ones, queries, **kwargs)
            rows.append(_row("DMBN", method, b, horizon, *time_calls(call, repeats)))
            rows[-1]["host_mb"] = host_bytes(call()) / 1e6
    return rows


def mvae_rows(config: ml_collections.ConfigDict, batches, horizon, repeats, seed) -> list[dict]:
    model = mvae.build_model(config.model)
    x = {s.name: jnp.zeros((1, *mvae.pair_shape(s)), jnp.float32) for s in model.specs}
    params = random_params(lambda: model.init(jax.random.key(0), x)["params"], seed)
    kwargs = dict(
        mask_value=float(config.model.mask_value),
        drop_value=float(config.model.drop_value),
        clip=bool(config.model.clip),
    )

    def one(cond, step):
        avail = {s.name: jnp.bool_(True) for s in model.specs}
        return mvae.rollout_normalized(model, params, cond, avail, step, horizon, **kwargs)

    fn = jax.jit(jax.vmap(one))
    rows = []
    for b in batches:
        rng = np.random.default_rng(seed)
        cond = {
            s.name: jnp.asarray(rng.uniform(-1, 1, (b, *s.shape)), jnp.float32) for s in model.specs
        }
        steps = jnp.full((b,), horizon // 2, jnp.int32)
        rows.append(
            _row(
                "MVAE",
                f"rollout ({horizon - 1} sequential steps)",
                b,
                horizon,
                *time_calls(lambda cond=cond, steps=steps: fn(cond, steps), repeats),
            )
        )
    return rows


def _row(model: str, method: str, batch: int, horizon: int, first: float, times) -> dict:
    latency = statistics.median(times)
    return {
        "model": model,
        "method": method,
        "batch": batch,
        "horizon": horizon,
        "first_call_s": first,
        "latency_ms": 1e3 * latency,
        "latency_min_ms": 1e3 * min(times),
        "trajectories_per_s": batch / latency,
    }


def benchmark(
    config: ml_collections.ConfigDict,
    horizon: int,
    batches: Sequence[int],
    repeats: int = 5,
    seed: int = 0,
) -> list[dict]:
    """Rows of timings (see module doc) plus, per batch, the MVAE / DMBN-query latency ratio.

    config: an experiments config (``config.dmbn`` and ``config.mvae``, e.g. configs/
    experiments.py). Image sizes are the configs' own.
    """
    if horizon < 2:
        raise ValueError(f"horizon must be >= 2, got {horizon}")
    if not batches or any(b < 1 for b in batches):
        raise ValueError(f"batch sizes must be >= 1, got {list(batches)}")
    rows = dmbn_rows(config.dmbn, batches, horizon, repeats, seed)
    rows += mvae_rows(config.mvae, batches, horizon, repeats, seed)
    query = {r["batch"]: r["latency_ms"] for r in rows if r["method"].startswith("query")}
    for r in rows:
        r["vs_dmbn_query"] = r["latency_ms"] / query[r["batch"]]
    return rows
