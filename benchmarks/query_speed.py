"""Benchmark: DMBN's one-shot whole-trajectory query vs the MVAE's rollout of the same horizon.

python -m benchmarks.query_speed                                   # small models, CPU-friendly
python -m benchmarks.query_speed --size=paper --horizon=100 --batch_sizes=1,16,64   # GPU
python -m benchmarks.query_speed --size=tiny --horizon=20 --batch_sizes=1,4 --repeats=2

Prints a Markdown table: latency per call (median of --repeats after one compile call) and
trajectories per second; 'vs_dmbn_query' is each row's latency over DMBN's query at that batch;
'host_mb' the MB a predict_batch row brings to the host (float32 means + stds, or uint8 image
means without stds).
Parameters are randomly initialised (speed does not depend on them). --out=<file.csv> also
writes the rows as CSV. See benchmarks/query_timing.py.
"""

import pathlib

import jax
from absl import app, flags

from benchmarks import query_timing
from dmbn_jax.analysis.results import csv_text, markdown_table
from dmbn_jax.io.atomic import write_text_atomic
from experiments import entry, runtime_flags
from experiments.configs import experiments as experiments_config

_SIZE = flags.DEFINE_enum("size", "small", list(experiments_config.VARIANTS), "Model sizes.")
_HORIZON = flags.DEFINE_integer("horizon", 100, "Trajectory length T (steps predicted).")
_BATCHES = runtime_flags.define_int_list("batch_sizes", ["1", "16"], "Trajectories per call.")
_REPEATS = flags.DEFINE_integer("repeats", 5, "Timed calls per row (after one compile call).")
_PARAM_SEED = flags.DEFINE_integer("param_seed", 0, "Seed of the random parameters and inputs.")
_OUT = flags.DEFINE_string("out", None, "Optional CSV file for the rows (not overwritten).")

COLUMNS = (
    "model",
    "method",
    "batch",
    "horizon",
    "first_call_s",
    "latency_ms",
    "trajectories_per_s",
    "vs_dmbn_query",
    "host_mb",
)


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    out = pathlib.Path(_OUT.value) if _OUT.value else None
    if out is not None and out.exists():
        raise FileExistsError(f"--out={out} exists; choose another file")
    config = experiments_config.get_config(_SIZE.value)
    rows = query_timing.benchmark(
        config, _HORIZON.value, [int(b) for b in _BATCHES.value], _REPEATS.value, _PARAM_SEED.value
    )
    print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}), size={_SIZE.value}")
    print(markdown_table(rows, COLUMNS))
    if out is not None:
        write_text_atomic(out, csv_text(rows, COLUMNS))


if __name__ == "__main__":
    entry.run(main)
