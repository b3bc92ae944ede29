"""Benchmark: the train step's memory estimate (dmbn_jax/training/dmbn/memory.py, checked before
compiling) against XLA's own figure for the compiled step, on this machine's first device.

python -m benchmarks.memory                                   # paper model, CPU-sized
python -m benchmarks.memory --batch_sizes=32,128 --obs_max=5,20 --num_targets=4,16 \
    --dtypes=float32,bfloat16                                            # on a GPU

Prints a Markdown table: estimate and XLA (temp + arguments + outputs of the float32 or bfloat16
train step) in GiB, their ratio, and the device's memory (what the check compares with). Each
row compiles one step (on CPU the paper model takes about a minute a row).
"""

import itertools

import jax
from absl import app, flags

from dmbn_jax.analysis.results import markdown_table
from dmbn_jax.model import paper_model_config
from dmbn_jax.training import input_pipeline, sharding
from dmbn_jax.training.dmbn import memory
from dmbn_jax.training.dmbn.settings import validate_config
from dmbn_jax.training.dmbn.trainer import build_programs, initial_state
from experiments import entry, runtime_flags
from experiments.configs import dmbn

_BATCHES = runtime_flags.define_int_list("batch_sizes", ["4"], "train.batch_size values.")
_OBS_MAX = runtime_flags.define_int_list("obs_max", ["5"], "train.obs_max values.")
_TARGETS = runtime_flags.define_int_list("num_targets", ["4"], "train.num_targets values.")
_DTYPES = flags.DEFINE_list("dtypes", ["float32"], "config.model.dtype values.")
_IMAGE = flags.DEFINE_integer("image_size", 128, "Image size of the paper model.")

GIB = 2**30


def row(batch: int, obs_max: int, targets: int, dtype: str) -> dict:
    config = dmbn.get_config()  # the paper model ('direct' upsampling convs)
    if _IMAGE.value != 128:
        config.model = paper_model_config(image_size=_IMAGE.value)
        config.model.name, config.model.upsample_conv = "dmbn", "direct"
    config.model.dtype = dtype
    config.train.batch_size, config.train.obs_max, config.train.num_targets = (
        batch,
        obs_max,
        targets,
    )
    settings = validate_config(config)
    programs = build_programs(config)
    state = jax.eval_shape(lambda: initial_state(config, programs))
    params = sum(x.size for x in jax.tree.leaves(state.params))
    estimate = memory.step_bytes(settings, num_params=params)
    xla = memory.xla_step_bytes(programs.batch_step, state, settings)
    limit = input_pipeline.device_bytes_limit(sharding.make_mesh())
    limit = memory.host_memory_bytes() if limit is None else limit
    return {
        "dtype": dtype,
        "batch": batch,
        "obs_max": obs_max,
        "targets": targets,
        "estimate_gib": estimate / GIB,
        "xla_gib": xla / GIB,
        "estimate/xla": estimate / xla,
        "device_gib": (limit or 0) / GIB,
    }


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    grid = itertools.product(
        [int(b) for b in _BATCHES.value],
        [int(n) for n in _OBS_MAX.value],
        [int(k) for k in _TARGETS.value],
        _DTYPES.value,
    )
    rows = [row(*args) for args in grid]
    print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()})")
    print(markdown_table(rows))


if __name__ == "__main__":
    entry.run(main)
