"""Training and inference speed of DMBN (paper architecture by default, 128x128 images).

Prints two tables:
- train: the fused sample+update step (dataset on device) per device count, compute dtype,
  decoder upsampling (config.model.upsample_conv) and encoder stem (config.model.encoder_stem),
  batch size and targets per trajectory K:
  step time and target samples/s (= batch x K / step time; the batch is the global one,
  split over the devices, the dataset replicated on each), and how many of
  the step's convolutions/dots run in 16 bits (0 means the model ignores config.model.dtype);
- query: whole-trajectory prediction (``--query_steps`` times, both modalities, one observation
  each) through ``inference.predict_batch``: latency for one conditioning set and throughput for
  many sets, with host packing and the transfer of float32 means and stds back to the host;
  "results left on device" is the same call with ``to_host=False`` (host packing, no copy
  back), "compute only" the jitted call on device-resident inputs alone.

Data are random (uint8 images, float joints) of the model's shapes; speed does not depend on
content. Brief CPU run:
python -m experiments.benchmark_train --image_size=64 --batch_sizes=1,8 --steps=5 --num_sets=1,8
Where the step's time goes: add --profile_dir=DIR and open DIR/<setting> in TensorBoard's
profile plugin or its perfetto_trace.json.gz in ui.perfetto.dev.
Device counts on CPU: XLA_FLAGS=--xla_force_host_platform_device_count=4 ... --devices=1,2,4
(simulated devices share the CPU's cores: that checks the code path, not the scaling).
"""

from __future__ import annotations

import statistics

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from absl import flags

from dmbn_jax import inference
from dmbn_jax.analysis.query_benchmark import time_calls
from dmbn_jax.model import count_params, paper_model_config
from dmbn_jax.training import input_pipeline, sharding
from dmbn_jax.training.dmbn.train import build_programs, initial_state
from dmbn_jax.training.types import TrajectoryData
from experiments import entry
from experiments.configs import dmbn, quickstart
from experiments.configs.tiny import tiny_train_config

_MODEL = flags.DEFINE_enum("model", "paper", ["paper", "quickstart", "tiny"], "Model sizes.")
_IMAGE_SIZE = flags.DEFINE_integer("image_size", 128, "Image size (paper model: multiple of 64).")
_BATCH_SIZES = flags.DEFINE_list("batch_sizes", ["1", "8", "32"], "Trajectories per step.")
_NUM_TARGETS = flags.DEFINE_list("num_targets", ["1"], "Target times per trajectory (paper: 1).")
_DTYPES = flags.DEFINE_list("dtypes", ["float32", "bfloat16"], "config.model.dtype values.")
_UPSAMPLE = flags.DEFINE_list(
    "upsample_convs", ["fused"], "config.model.upsample_conv values (fused, direct, s2d)."
)
_STEMS = flags.DEFINE_list(
    "encoder_stems", ["direct"], "config.model.encoder_stem values (direct, s2d)."
)
_DEVICES = flags.DEFINE_list(
    "devices", ["1", "all"], "Device counts to train on (the first k devices; 'all': every one)."
)
_STEPS = flags.DEFINE_integer("steps", 20, "Timed steps per setting (after 2 warm-up steps).")
_EPISODES = flags.DEFINE_integer("episodes", 16, "Episodes in the on-device dataset.")
_TMAX = flags.DEFINE_integer("tmax", 114, "Padded episode length (published data: 114).")
_QUERY_STEPS = flags.DEFINE_integer("query_steps", 100, "Query times per trajectory.")
_NUM_SETS = flags.DEFINE_list("num_sets", ["1", "16"], "Conditioning sets per query call.")
_REPEATS = flags.DEFINE_integer("repeats", 5, "Timed query calls per setting.")
_PROFILE_DIR = flags.DEFINE_string(
    "profile_dir",
    "",
    "If set: a jax.profiler trace (TensorBoard/XProf + perfetto_trace.json.gz) of 3 extra "
    "train steps per setting, in <dir>/<setting>.",
)


def model_config(dtype: str, upsample_conv: str, stem: str = "direct") -> ml_collections.ConfigDict:
    if _MODEL.value == "paper":
        config = dmbn.get_config()
        config.model = paper_model_config(_IMAGE_SIZE.value)
        config.model.name = "dmbn"
    elif _MODEL.value == "quickstart":
        config = quickstart.get_config()
        config.model.modalities.image.shape = (_IMAGE_SIZE.value, _IMAGE_SIZE.value, 3)
    else:
        config = tiny_train_config("unused", image_size=_IMAGE_SIZE.value)
    config.model.dtype = dtype
    config.model.upsample_conv = upsample_conv
    config.model.encoder_stem = stem
    return config


def random_data(config, episodes: int, tmax: int) -> TrajectoryData:
    rng = np.random.default_rng(0)
    h, w, c = config.model.modalities.image.shape
    lengths = rng.integers(tmax // 2, tmax + 1, episodes).astype(np.int32)
    lengths[0] = tmax
    t = np.zeros((episodes, tmax), np.float32)
    for i, n in enumerate(lengths):
        t[i, :n] = np.linspace(0, 1, n)
    return TrajectoryData(
        arrays={
            "image": rng.integers(0, 256, (episodes, tmax, h, w, c), dtype=np.uint8),
            "joint": rng.normal(size=(episodes, tmax, 7)).astype(np.float32),
        },
        t=t,
        lengths=lengths,
    )


def device_counts() -> list[int]:
    """--devices as sorted distinct counts (those above the devices present are dropped)."""
    n = jax.device_count()
    counts = {n if d == "all" else int(d) for d in _DEVICES.value}
    return sorted(k for k in counts if 1 <= k <= n)


def low_precision_ops(programs, state, data) -> str:
    """How many convolutions/dots of the train step have 16-bit float operands (dtype check)."""
    text = programs.fused_step.lower(state, data).as_text()
    ops = [ln for ln in text.splitlines() if "stablehlo.convolution" in ln or "dot_general" in ln]
    # The operand types follow the last ':' (conv dim_numbers also contain '->').
    operand_types = [ln.rsplit(":", 1)[-1].split("->")[0] for ln in ops]
    low = [t for t in operand_types if "bf16" in t or "f16" in t]
    return f"{len(low)}/{len(ops)}"


def median_seconds(fn, repeats: int) -> float:
    """Median seconds of ``repeats`` calls of ``fn`` after one warm-up call (compile)."""
    return statistics.median(time_calls(fn, repeats)[1])


def time_train(config, batch_size: int, k: int, host_data: TrajectoryData, devices: int):
    """(median step seconds, 16-bit op count) on the first ``devices`` devices, K = k."""
    config.train.batch_size = batch_size
    config.train.num_targets = k
    mesh = sharding.make_mesh(devices=jax.devices()[:devices])
    programs = build_programs(config, mesh)
    state = sharding.replicate(initial_state(config, programs), mesh)
    data = input_pipeline.place_dataset(host_data, host_data.lengths, mesh, "replicated")
    lp = low_precision_ops(programs, state, data)
    state, metrics = programs.fused_step(state, data)  # a warm-up step before time_calls' own

    def step():
        nonlocal state, metrics
        state, metrics = programs.fused_step(state, data)
        return metrics

    seconds = median_seconds(step, _STEPS.value)
    if _PROFILE_DIR.value:
        conv = f"{config.model.upsample_conv}_{config.model.encoder_stem}"
        name = f"{config.model.dtype}_{conv}_B{batch_size}_K{k}_dev{devices}"
        with jax.profiler.trace(f"{_PROFILE_DIR.value}/{name}", create_perfetto_trace=True):
            for _ in range(3):
                jax.block_until_ready(step())
    return seconds, lp


def time_query(config, params, num_sets: int) -> tuple[float, float, float]:
    """Median seconds of predict_batch incl. host transfers, of predict_batch(to_host=False)
    (results left on the device), and of the jitted call alone."""
    rng = np.random.default_rng(1)
    h, w, c = config.model.modalities.image.shape
    obs = {
        "image": (
            rng.uniform(size=(num_sets, 1)).astype(np.float32),
            rng.integers(0, 256, (num_sets, 1, h, w, c), dtype=np.uint8),
        ),
        "joint": (
            rng.uniform(size=(num_sets, 1)).astype(np.float32),
            rng.normal(size=(num_sets, 1, 7)).astype(np.float32),
        ),
    }
    q = np.linspace(0, 1, _QUERY_STEPS.value, dtype=np.float32)
    host = median_seconds(
        lambda: inference.predict_batch(params, config, obs, [1.0, 1.0], q), _REPEATS.value
    )
    on_device = median_seconds(
        lambda: inference.predict_batch(params, config, obs, [1.0, 1.0], q, to_host=False),
        _REPEATS.value,
    )
    # The same call on device-resident inputs, results left on the device: compute alone.
    model_config = inference.model_config_of(config)
    specs = model_config.specs
    packed = jax.device_put(inference.pack_observations(specs, obs))
    args = (
        params,
        *packed,
        jnp.ones((num_sets, 2), jnp.float32),
        jnp.full((num_sets, 2), 0.5, jnp.float32),
        jnp.broadcast_to(jnp.asarray(q), (num_sets, q.size)),
    )
    fn = inference.predict_fn(model_config)
    compute = median_seconds(lambda: fn(*args), _REPEATS.value)
    return host, on_device, compute


def main(argv) -> None:
    del argv
    device = jax.devices()[0]
    print(
        f"device: {device.platform} {device.device_kind}, model: {_MODEL.value}, "
        f"image {_IMAGE_SIZE.value}, obs_max 5"
    )
    data = None
    train_rows, query_rows = [], []
    for dtype in _DTYPES.value:
        for impl, stem in ((i, s) for i in _UPSAMPLE.value for s in _STEMS.value):
            config = model_config(dtype, impl, stem)
            conv = f"{impl}/{stem}"
            if data is None:
                data = random_data(config, _EPISODES.value, _TMAX.value)
            for k in device_counts():
                for nt in (int(x) for x in _NUM_TARGETS.value):
                    for b in (int(x) for x in _BATCH_SIZES.value):
                        label = f"{dtype} {conv} B={b} K={nt} on {k} devices"
                        if b % k:
                            print(f"  train {label}: skipped (B % {k} != 0)")
                            continue
                        step, lp = time_train(config, b, nt, data, k)
                        sps = b * nt / step
                        train_rows.append((k, dtype, conv, b, nt, step * 1e3, sps, sps / k, lp))
                        print(f"  train {label}: {step * 1e3:.2f} ms", flush=True)
            params = initial_state(config, build_programs(config)).params
            for s in (int(x) for x in _NUM_SETS.value):
                latency, on_device, compute = time_query(config, params, s)
                frames = s * _QUERY_STEPS.value / latency
                ms = (latency * 1e3, on_device * 1e3, compute * 1e3)
                query_rows.append((dtype, conv, s, *ms, s / latency, frames))
                print(f"  query {dtype} {conv} sets={s}: {latency * 1e3:.2f} ms", flush=True)
    print(f"\nparameters: {count_params(params):,}")
    print(
        "\n| devices | dtype | upsample conv / encoder stem | batch | K | step (ms) "
        "| target samples/s | per device | 16-bit conv+dot ops |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for k, dtype, impl, b, nt, ms, sps, per, lp in train_rows:
        print(f"| {k} | {dtype} | {impl} | {b} | {nt} | {ms:.2f} | {sps:.0f} | {per:.0f} | {lp} |")
    q = _QUERY_STEPS.value
    print(
        f"\n| dtype | upsample conv / encoder stem | sets | {q}-step query (ms) "
        "| results left on device (ms) | compute only (ms) | sets/s | frames/s |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for dtype, impl, s, ms, dev_ms, compute_ms, sets, frames in query_rows:
        print(
            f"| {dtype} | {impl} | {s} | {ms:.2f} | {dev_ms:.2f} | {compute_ms:.2f} | {sets:.2f} "
            f"| {frames:.0f} |"
        )


if __name__ == "__main__":
    entry.run(main)
