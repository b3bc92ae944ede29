"""Training and inference speed of DMBN (paper architecture by default, 128x128 images).

Prints two tables:
- train: the fused sample+update step (dataset on device) per device count, compute dtype,
  decoder upsampling (config.model.upsample_conv) and encoder stem (config.model.encoder_stem),
  conv op (config.model.conv_op, named when not 'xla'), seeds in one program (``--seeds``: S
  seeds' states stacked and one vmapped step of them all, as a seed study runs them), batch
  size and targets per trajectory K:
  step time (``--steps`` steps back to back, as the training loop runs them; the median of 3
  such runs) and target samples/s (= batch x K / step time; the batch is the global one,
  split over the devices, the dataset replicated on each); GFLOP per target sample from XLA's
  cost analysis of the lowered step (``lowered.cost_analysis()["flops"]``; '-' on a GPU where
  jax has no lowered figure, since the compiled one counts no cuDNN convolution; per-device
  program x devices / (B K)), the achieved TFLOP/s and, on a GPU in ``BF16_PEAK_TFLOPS``,
  the fraction of the cards' dense bf16 peak; MB read and written per target sample
  (``step_bytes``: 'bytes accessed' of the compiled step's cost analysis, per-device program
  x devices / (B K)); the kernels the compiled step launches
  (``kernel_count``: HLO instructions that run, while bodies times their trip count); and
  how many of the step's convolutions/dots run in 16 bits (0 means the model ignores
  config.model.dtype);
- query: whole-trajectory prediction (``--query_steps`` times, both modalities, one observation
  each) through ``inference.predict_batch``: latency for one conditioning set and throughput for
  many sets, with host packing and the transfer of float32 means and stds back to the host
  (and the MB moved); "uint8 image means only" the same call with ``image_uint8=True,
  stds=False`` (what a caller that shows the predicted frames needs: 8x fewer bytes);
  "results left on device" is the same call with ``to_host=False`` (host packing, no copy
  back), "compute only" the jitted call on device-resident inputs alone.

Data are random (uint8 images, float joints) of the model's shapes; speed does not depend on
content. Brief CPU run:
python -m benchmarks.train_speed --image_size=64 --batch_sizes=1,8 --steps=5 --num_sets=1,8
Where the step's time goes: add --profile_dir=DIR and open DIR/<setting> in TensorBoard's
profile plugin or its perfetto_trace.json.gz in ui.perfetto.dev.
Device counts on CPU: XLA_FLAGS=--xla_force_host_platform_device_count=4 ... --devices=1,2,4
(simulated devices share the CPU's cores: that checks the code path, not the scaling).
"""

from __future__ import annotations

import math
import os
import pathlib
import re
import statistics
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from absl import flags

from benchmarks.query_timing import host_bytes, time_calls
from dmbn_jax import inference
from dmbn_jax.model import count_params, paper_model_config
from dmbn_jax.model.conv import CONV_OPS
from dmbn_jax.training import input_pipeline, sharding
from dmbn_jax.training.dmbn import multi_seed
from dmbn_jax.training.dmbn.sampler import packed_size
from dmbn_jax.training.dmbn.train_step import make_sample_and_step_fn
from dmbn_jax.training.dmbn.trainer import build_programs, initial_state
from dmbn_jax.training.types import TrajectoryData
from experiments import entry, runtime_flags
from experiments.configs import dmbn, quickstart
from experiments.configs.tiny import tiny_train_config

_MODEL = flags.DEFINE_enum("model", "paper", ["paper", "quickstart", "tiny"], "Model sizes.")
_IMAGE_SIZE = flags.DEFINE_integer("image_size", 128, "Image size (paper model: multiple of 64).")
_BATCH_SIZES = runtime_flags.define_int_list(
    "batch_sizes", ["1", "8", "32"], "Trajectories per step."
)
_NUM_TARGETS = runtime_flags.define_int_list(
    "num_targets", ["1"], "Target times per trajectory (paper: 1)."
)
_SETTINGS = flags.DEFINE_list(
    "settings",
    None,
    "BxK pairs (e.g. 128x32,1x1) instead of --batch_sizes x --num_targets ('' : no train step).",
)
_DTYPES = flags.DEFINE_list("dtypes", ["float32", "bfloat16"], "config.model.dtype values.")
_UPSAMPLE = flags.DEFINE_list(
    "upsample_convs", ["s2d"], "config.model.upsample_conv values (fused, s2d)."
)
_STEMS = flags.DEFINE_list(
    "encoder_stems", ["s2d"], "config.model.encoder_stem values (direct, s2d)."
)
_CONV_OPS = flags.DEFINE_list(
    "conv_ops", ["xla"], "config.model.conv_op values (xla, gemm: dmbn_jax/model/conv.py)."
)
_SEEDS = runtime_flags.define_int_list(
    "seeds",
    ["1"],
    "Seeds in one program: S > 1 stacks S seeds' states and times one vmapped step of all "
    "(training/dmbn/multi_seed.py); samples/s and GFLOP/target then count every seed's.",
)
_DEVICES = flags.DEFINE_list(
    "devices", ["1", "all"], "Device counts to train on (the first k devices; 'all': every one)."
)
_FLOPS_ONLY = flags.DEFINE_bool(
    "flops_only",
    False,
    "Only lower the train steps (no compile, no timing): GFLOP per target sample with the "
    "packed encoder beside every observation slot encoded.",
)
_STEPS = flags.DEFINE_integer(
    "steps", 20, "Train steps per timed run (3 runs per setting, after a warm-up step)."
)
_EPISODES = flags.DEFINE_integer("episodes", 16, "Episodes in the on-device dataset.")
_TMAX = flags.DEFINE_integer("tmax", 114, "Padded episode length (published data: 114).")
_QUERY_STEPS = flags.DEFINE_integer("query_steps", 100, "Query times per trajectory.")
_NUM_SETS = runtime_flags.define_int_list(
    "num_sets", ["1", "16"], "Conditioning sets per query call."
)
_REPEATS = flags.DEFINE_integer("repeats", 5, "Timed query calls per setting.")
_FLAT = flags.DEFINE_bool(
    "flat_optimizer", False, "config.train.flat_optimizer: Adam on one raveled vector."
)
_BARRIER = flags.DEFINE_string(
    "barrier",
    "",
    "DIR:N - after each setting's compile and warm-up step, wait until N processes have reached "
    "it (a file each in DIR), so that processes sharing one device time their steps together "
    "(benchmarks/seed_sharing.py).",
)
_PROFILE_DIR = flags.DEFINE_string(
    "profile_dir",
    "",
    "If set: a jax.profiler trace (TensorBoard/XProf + perfetto_trace.json.gz) of 3 extra "
    "train steps per setting, in <dir>/<setting>.",
)


def model_config(
    dtype: str, upsample_conv: str, stem: str = "direct", conv_op: str = "xla"
) -> ml_collections.ConfigDict:
    if _MODEL.value == "paper":
        config = dmbn.get_config()
        config.model = paper_model_config(_IMAGE_SIZE.value)
        config.model.name = "dmbn"
    elif _MODEL.value == "quickstart":
        config = quickstart.get_config()
        config.model.modalities.image.shape = (_IMAGE_SIZE.value, _IMAGE_SIZE.value, 3)
    else:
        config = tiny_train_config("unused", image_size=_IMAGE_SIZE.value)
    config.train.flat_optimizer = _FLAT.value
    config.model.dtype = dtype
    config.model.upsample_conv = upsample_conv
    config.model.encoder_stem = stem
    config.model.conv_op = conv_op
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


def train_settings() -> list[tuple[int, int]]:
    """(B, K) pairs: --settings, else every --num_targets x --batch_sizes."""
    if _SETTINGS.value is not None:
        pairs = [tuple(int(x) for x in s.lower().split("x")) for s in _SETTINGS.value]
        if any(len(p) != 2 or min(p) < 1 for p in pairs):
            raise ValueError(f"--settings must be BxK pairs of ints >= 1, got {_SETTINGS.value}")
        return pairs
    return [(int(b), int(k)) for k in _NUM_TARGETS.value for b in _BATCH_SIZES.value]


def device_counts() -> list[int]:
    """--devices as sorted distinct counts (those above the devices present are dropped)."""
    n = jax.device_count()
    counts = {n if d == "all" else int(d) for d in _DEVICES.value}
    return sorted(k for k in counts if 1 <= k <= n)


# Dense bf16 peak of one card, TFLOP/s (vendor data sheets; H100 SXM and H200 share the
# H100's tensor cores; a large bf16 matmul reached ~790 on an H200 in our runs). Longest
# matching key of ``device_kind`` wins.
BF16_PEAK_TFLOPS = {"H100": 989.0, "H100 PCIe": 756.0, "H200": 989.0, "A100": 312.0}
# HLO instructions that launch no work of their own.
_NO_KERNEL = {"parameter", "constant", "get-tuple-element", "tuple", "bitcast", "after-all"}
_COMPUTATION = re.compile(r"^(ENTRY )?%(\S+) ")
_INSTRUCTION = re.compile(r"^\s+(?:ROOT )?%\S+ = .*?\s([a-z][\w-]*)\(")


def bf16_peak_tflops(device_kind: str) -> float | None:
    """Dense bf16 TFLOP/s of one card of ``device_kind`` (None: not in the table)."""
    keys = [k for k in BF16_PEAK_TFLOPS if k in device_kind]
    return BF16_PEAK_TFLOPS[max(keys, key=len)] if keys else None


def kernel_count(hlo_text: str) -> int:
    """Instructions of a compiled HLO module that run (fusions, convolutions, copies, sorts,
    ...: on a GPU about one kernel each), from its entry computation down through while
    loops (body x trip count, when XLA knows it), conditionals and calls. The CPU compiler's
    small calls (threefry's rolled rounds, which GPUs unroll and fuse) count as one."""
    comps: dict[str, list[str]] = {}
    entry, current = None, None
    for line in hlo_text.splitlines():
        head = _COMPUTATION.match(line)
        if head:
            current = comps.setdefault(head.group(2), [])
            entry = head.group(2) if head.group(1) else entry
        elif current is not None and line.startswith("}"):
            current = None
        elif current is not None:
            current.append(line)

    def count(name: str) -> int:
        total = 0
        for line in comps.get(name, []):
            op = _INSTRUCTION.match(line)
            if not op or op.group(1) in _NO_KERNEL:
                continue
            if op.group(1) == "while":
                trips = re.search(r'"known_trip_count":\{"n":"(\d+)"', line)
                body = re.search(r"body=%([\w.-]+)", line).group(1)
                cond = re.search(r"condition=%([\w.-]+)", line).group(1)
                n = int(trips.group(1)) if trips else 1
                total += n * count(body) + (n + 1) * count(cond)
            elif "xla_cpu_small_call" in line:
                total += 1  # a small loop (threefry's rounds) run as one call on CPU
            elif op.group(1) in ("conditional", "call"):
                called = re.findall(r"(?:branch_computations=\{|to_apply=|, )%([\w.-]+)", line)
                total += max((count(c) for c in called), default=0)
            else:
                total += 1
        return total

    if entry is None:
        raise ValueError("no ENTRY computation in the HLO text")
    return count(entry)


def low_precision_ops(lowered) -> str:
    """How many convolutions/dots of the lowered train step have 16-bit float operands
    (dtype check)."""
    text = lowered.as_text()
    ops = [ln for ln in text.splitlines() if "stablehlo.convolution" in ln or "dot_general" in ln]
    # The operand types follow the last ':' (conv dim_numbers also contain '->').
    operand_types = [ln.rsplit(":", 1)[-1].split("->")[0] for ln in ops]
    low = [t for t in operand_types if "bf16" in t or "f16" in t]
    return f"{len(low)}/{len(ops)}"


def median_seconds(fn, repeats: int) -> float:
    """Median seconds of ``repeats`` calls of ``fn`` after one warm-up call (compile)."""
    return statistics.median(time_calls(fn, repeats)[1])


def step_flops(lowered, compiled: Callable[[], Any]) -> float:
    """FLOPs of one step from XLA's cost analysis: of the lowered HLO where jax gives it (jax
    0.10), else of the compiled program on a CPU; NaN on a GPU without the lowered figure,
    whose compiled analysis counts every cuDNN convolution as 0 (take --flops_only on a CPU).
    """
    cost = lowered.cost_analysis()
    if cost is None and jax.devices()[0].platform == "cpu":
        cost = compiled().cost_analysis()
    return cost_value(cost, "flops")


def cost_value(cost, key: str) -> float:
    """One figure of an XLA cost analysis (a dict, or a list of one per program); NaN if absent."""
    cost = cost[0] if isinstance(cost, list | tuple) else cost
    return float(cost.get(key, float("nan"))) if cost else float("nan")


def step_bytes(compiled) -> float:
    """Bytes the compiled step reads and writes, from XLA's cost analysis of the optimized
    program ('bytes accessed': every kernel's operands and results, so it falls when fewer
    or narrower intermediates are materialised); NaN where the backend gives none. On a GPU
    a cuDNN convolution counts its operands and result like any kernel."""
    return cost_value(compiled.cost_analysis(), "bytes accessed")


def flops_rows(config, settings, host_data: TrajectoryData) -> list[str]:
    """GFLOP per target sample of the lowered fused step (one device), packed vs every slot."""
    rows = []
    for b, nt in settings:
        config.train.batch_size, config.train.num_targets = b, nt
        programs = build_programs(config)
        state = initial_state(config, programs)
        mesh = sharding.make_mesh(devices=jax.devices()[:1])
        data = input_pipeline.place_dataset(host_data, host_data.lengths, mesh, "replicated")
        sampler = programs.settings.sampler
        gflop = []
        for packed in (True, False):
            step = make_sample_and_step_fn(programs.model, programs.specs, sampler, packed=packed)
            lowered = jax.jit(step).lower(state, data)
            flops = step_flops(lowered, lowered.compile)  # compiled only if needed
            gflop.append(flops / (b * nt) / 1e9)
        cut = 100 * (1 - gflop[0] / gflop[1])
        conv = f"{config.model.upsample_conv}/{config.model.encoder_stem}"
        rows.append(
            f"| {config.model.dtype} | {conv} | {b} | {nt} | {packed_size(sampler)} "
            f"| {b * sampler.obs_max} | {gflop[0]:.3f} | {gflop[1]:.3f} | {cut:.1f} % |"
        )
        print(f"  flops {rows[-1]}", flush=True)
    return rows


FLOPS_HEADER = (
    "| dtype | upsample conv / encoder stem | batch | K | encoded (packed) | slots "
    "| GFLOP/target packed | GFLOP/target every slot | cut |\n|---|---|---|---|---|---|---|---|---|"
)


def wait_at_barrier(name: str, timeout_s: float = 600.0) -> None:
    """--barrier=DIR:N: mark this process as ready for setting `name`, then wait until N are."""
    if not _BARRIER.value:
        return
    folder, _, count = _BARRIER.value.rpartition(":")
    if not folder or not count.isdigit() or int(count) < 1:
        raise ValueError(f"--barrier must be DIR:N (N >= 1), got {_BARRIER.value!r}")
    root = pathlib.Path(folder) / name
    root.mkdir(parents=True, exist_ok=True)
    (root / str(os.getpid())).touch()
    deadline = time.monotonic() + timeout_s
    while len(list(root.iterdir())) < int(count):
        if time.monotonic() > deadline:
            raise TimeoutError(f"--barrier: fewer than {count} processes reached {root}")
        time.sleep(0.05)


def train_program(config, programs, mesh, seeds: int):
    """(state, step): one seed's replicated state and the fused step, or ``seeds`` seeds'
    stacked states and their vmapped step (the seed study's, multi_seed.py)."""
    if seeds == 1:
        return sharding.replicate(initial_state(config, programs), mesh), programs.fused_step
    states = [initial_state(multi_seed.seed_config(config, s), programs) for s in range(seeds)]
    step = multi_seed.make_seed_step(programs.fused_step_fn, mesh)
    return multi_seed.stack_states(states, mesh), step


def time_train(
    config, batch_size: int, k: int, host_data: TrajectoryData, devices: int, seeds: int = 1
):
    """Train-step numbers on the first ``devices`` devices, K = k, ``seeds`` seeds in one
    program: dict with step seconds, flops and bytes (whole step, all devices and seeds),
    kernels and the 16-bit op count."""
    config.train.batch_size = batch_size
    config.train.num_targets = k
    mesh = sharding.make_mesh(devices=jax.devices()[:devices])
    programs = build_programs(config, mesh)
    state, step = train_program(config, programs, mesh, seeds)
    data = input_pipeline.place_dataset(host_data, host_data.lengths, mesh, "replicated")
    lowered = step.lower(state, data)
    compiled = lowered.compile()  # the one compile, timed below
    # FLOPs of the lowered (unoptimised) HLO: the same on every backend. The compiled program's
    # cost analysis misses the convolutions on a GPU (cuDNN custom calls count 0 FLOPs there).
    flops = step_flops(lowered, lambda: compiled)
    state, metrics = compiled(state, data)  # a warm-up step
    jax.block_until_ready(metrics)
    wait_at_barrier(f"B{batch_size}_K{k}_{config.model.dtype}_dev{devices}_S{seeds}")

    def steps():
        nonlocal state, metrics
        for _ in range(_STEPS.value):
            state, metrics = compiled(state, data)
        return metrics

    seconds = median_seconds(steps, 3) / _STEPS.value
    if _PROFILE_DIR.value:
        conv = f"{config.model.upsample_conv}_{config.model.encoder_stem}"
        name = f"{config.model.dtype}_{conv}_B{batch_size}_K{k}_dev{devices}"
        with jax.profiler.trace(f"{_PROFILE_DIR.value}/{name}", create_perfetto_trace=True):
            for _ in range(3):
                state, metrics = compiled(state, data)
            jax.block_until_ready(metrics)
    return dict(
        seconds=seconds,
        flops=flops * devices,
        bytes=step_bytes(compiled) * devices,
        kernels=kernel_count(compiled.as_text()),
        low_precision=low_precision_ops(lowered),
    )


def time_query(config, params, num_sets: int) -> dict:
    """Median seconds of predict_batch incl. host transfers (float32 means and stds:
    'host'), of the same with uint8 image means and no stds ('means'), of
    predict_batch(to_host=False) (results left on the device) and of the jitted call alone;
    with the bytes each host variant moved ('host_mb', 'means_mb')."""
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

    def call(**kwargs):
        return inference.predict_batch(params, config, obs, [1.0, 1.0], q, **kwargs)

    host = median_seconds(call, _REPEATS.value)
    means = median_seconds(lambda: call(image_uint8=True, stds=False), _REPEATS.value)
    host_mb = host_bytes(call()) / 1e6
    means_mb = host_bytes(call(image_uint8=True, stds=False)) / 1e6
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
    return dict(
        host=host,
        means=means,
        on_device=on_device,
        compute=compute,
        host_mb=host_mb,
        means_mb=means_mb,
    )


TRAIN_HEADER = (
    "| devices | dtype | upsample conv / encoder stem | batch | K | step (ms) | target samples/s "
    "| per device | GFLOP/target | MB accessed/target | TFLOP/s | % bf16 peak | kernels "
    "| 16-bit conv+dot ops |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
)


def train_row(
    k: int, dtype: str, conv: str, b: int, nt: int, r: dict, peak: float | None, seeds: int = 1
) -> str:
    """One Markdown row of the train table (``peak``: one card's bf16 TFLOP/s, or None;
    ``seeds`` in one program: samples, FLOPs and bytes count all of theirs)."""
    n = b * nt * seeds
    sps = n / r["seconds"]
    tflops = r["flops"] / r["seconds"] / 1e12
    share = f"{100 * tflops / (peak * k):.1f}" if peak and math.isfinite(tflops) else "-"
    gflop = f"{r['flops'] / n / 1e9:.3f}" if math.isfinite(tflops) else "-"
    tf = f"{tflops:.2f}" if math.isfinite(tflops) else "-"
    mb = f"{r['bytes'] / n / 1e6:.2f}" if math.isfinite(r["bytes"]) else "-"
    return (
        f"| {k} | {dtype} | {conv} | {b} | {nt} | {r['seconds'] * 1e3:.2f} | {sps:.0f} "
        f"| {sps / k:.0f} | {gflop} | {mb} | {tf} | {share} "
        f"| {r['kernels']} | {r['low_precision']} |"
    )


def check_flags() -> None:
    """--seeds and --conv_ops, before any work (the model checks the other settings)."""
    if min(int(n) for n in _SEEDS.value or ["1"]) < 1:
        raise ValueError(f"--seeds must be counts >= 1, got {_SEEDS.value}")
    if bad := [o for o in _CONV_OPS.value if o not in CONV_OPS]:
        raise ValueError(f"--conv_ops: {bad} not in {CONV_OPS}")


def main(argv) -> None:
    del argv
    check_flags()
    device = jax.devices()[0]
    peak = bf16_peak_tflops(device.device_kind) if device.platform == "gpu" else None
    print(
        f"device: {device.platform} {device.device_kind}, model: {_MODEL.value}, "
        f"image {_IMAGE_SIZE.value}, obs_max 5; bf16 dense peak per card: "
        f"{f'{peak:.0f} TFLOP/s' if peak else 'not in the table'}",
        flush=True,
    )
    data, params = None, None
    train_rows, query_rows = [], []
    settings = train_settings()
    for dtype in _DTYPES.value:
        variants = [
            (i, s, o) for i in _UPSAMPLE.value for s in _STEMS.value for o in _CONV_OPS.value
        ]
        for impl, stem, op in variants:
            config = model_config(dtype, impl, stem, op)
            conv = f"{impl}/{stem}" + ("" if op == "xla" else f"/{op}")
            if data is None:
                data = random_data(config, _EPISODES.value, _TMAX.value)
            if _FLOPS_ONLY.value:
                train_rows += flops_rows(config, settings, data)
                continue
            for k in device_counts():
                for (b, nt), seeds in ((x, int(n)) for x in settings for n in _SEEDS.value):
                    if b % k:
                        print(f"  train {dtype} {conv} B={b} K={nt}: skipped (B % {k} != 0)")
                        continue
                    label = conv if seeds == 1 else f"{conv} x{seeds} seeds"
                    r = time_train(config, b, nt, data, k, seeds)
                    row = train_row(k, dtype, label, b, nt, r, peak, seeds)
                    train_rows.append(row)
                    print(f"  train {row}", flush=True)  # partial results survive a timeout
            if not _NUM_SETS.value:
                continue
            params = initial_state(config, build_programs(config)).params
            for s in (int(x) for x in _NUM_SETS.value):
                r = time_query(config, params, s)
                latency = r["host"]
                frames = s * _QUERY_STEPS.value / latency
                ms = {x: f"{r[x] * 1e3:.2f}" for x in ("host", "means", "on_device", "compute")}
                row = (
                    f"| {dtype} | {conv} | {s} | {ms['host']} | {r['host_mb']:.3f} "
                    f"| {ms['means']} | {r['means_mb']:.3f} | {ms['on_device']} "
                    f"| {ms['compute']} | {s / latency:.2f} | {frames:.0f} |"
                )
                query_rows.append(row)
                print(f"  query {row}", flush=True)
    if params is not None:
        print(f"\nparameters: {count_params(params):,}")
    if train_rows and _FLOPS_ONLY.value:
        print("\n" + FLOPS_HEADER + "\n" + "\n".join(train_rows))
    elif train_rows:
        print("\n" + TRAIN_HEADER + "\n" + "\n".join(train_rows))
    if query_rows:
        q = _QUERY_STEPS.value
        print(
            f"\n| dtype | upsample conv / encoder stem | sets | {q}-step query (ms) "
            "| MB to host | uint8 image means only (ms) | MB to host "
            "| results left on device (ms) | compute only (ms) | sets/s | frames/s |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|---|\n" + "\n".join(query_rows))


if __name__ == "__main__":
    entry.run(main)
