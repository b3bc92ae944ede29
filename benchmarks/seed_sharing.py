"""Seeds sharing one device: P training processes of the paper model at once against one alone,
and S seeds in one program (one vmapped step of their stacked states) per conv op.

    python -m benchmarks.seed_sharing [--procs=1,2,3,4] [--setting=32x4] [--steps=200]
        [--dtype=bfloat16] [--image_size=128] [--model=paper] [--seeds=10]
        [--program_seeds=1,2,4,10] [--conv_ops=xla,gemm]

For each P of --procs, starts P processes of benchmarks/train_speed.py (one setting, one
device) that compile and warm up on their own, then time their steps together (its --barrier),
and prints one table: per-process step ms, steps/s per process and in all, the aggregate's
speed-up over one process, and the wall time of --seeds seeds of equal length run P at a time,
relative to one seed alone (the target: 10 paper-model seeds in <= 3x one seed's wall time),
with GFLOP per target sample (XLA's cost analysis of the lowered step) beside.

The second table (``--program_seeds``, '' for none) comes from one train_speed process
(``--seeds``): per conv op (config.model.conv_op: 'xla' vmapped is a grouped convolution,
'gemm' a batched matmul) and S, the vmapped step's ms, seed-steps/s, the speed-up over one
'xla' seed alone and the wall time of --seeds seeds run S at a time relative to one seed alone.

Processes share the device's memory on demand (XLA_PYTHON_CLIENT_PREALLOCATE=false). On a CPU
the processes share its cores: the code path is checked, not the GPU's scaling. CPU smoke:
python -m benchmarks.seed_sharing --model=tiny --image_size=16 --procs=1,2 --steps=3 \
    --program_seeds=1,2
"""

from __future__ import annotations

import os
import pathlib
import statistics
import subprocess
import sys
import tempfile

from absl import app, flags

from benchmarks.seed_tables import program_table, table, train_rows
from dmbn_jax.model.conv import CONV_OPS
from experiments import entry, runtime_flags

REPO = pathlib.Path(__file__).resolve().parents[1]


_PROCS = runtime_flags.define_int_list("procs", ["1", "2", "3", "4"], "Process counts.")
_SETTING = flags.DEFINE_string("setting", "32x4", "BxK of the train step.")
_STEPS = flags.DEFINE_integer("steps", 200, "Steps per timed run.")
_DTYPE = flags.DEFINE_string("dtype", "bfloat16", "config.model.dtype.")
_IMAGE_SIZE = flags.DEFINE_integer("image_size", 128, "Image size.")
_MODEL = flags.DEFINE_string("model", "paper", "train_speed --model (paper, quickstart, tiny).")
_SEEDS = flags.DEFINE_integer("seeds", 10, "Seeds of the wall-time column.")
_TIMEOUT = flags.DEFINE_float("timeout_s", 400.0, "Seconds per process count.")
_PROGRAM_SEEDS = runtime_flags.define_int_list(
    "program_seeds",
    ["1", "2", "4"],
    "Seeds in one program ('': no such table; 10 'gemm' "
    "seeds of the paper model at 32x4 do not fit an H100).",
)
_CONV_OPS = flags.DEFINE_list("conv_ops", ["xla", "gemm"], "config.model.conv_op values.")


def check_flags() -> None:
    counts = [int(p) for p in (*_PROCS.value, *_PROGRAM_SEEDS.value)]
    if min(counts) < 1 or _STEPS.value < 1 or _SEEDS.value < 1:
        raise ValueError("--procs, --program_seeds, --steps and --seeds must be >= 1")
    if bad := [o for o in _CONV_OPS.value if o not in CONV_OPS]:
        raise ValueError(f"--conv_ops: {bad} not in {CONV_OPS}")


def train_cells(out: str) -> list[str]:
    """The cells of the last train row train_speed printed."""
    rows = train_rows(out)
    if not rows:
        raise RuntimeError("train_speed printed no train row")
    return rows[-1]


def train_speed_cmd(*extra: str) -> list[str]:
    return [sys.executable, "-m", "benchmarks.train_speed", f"--model={_MODEL.value}",
            f"--image_size={_IMAGE_SIZE.value}", f"--dtypes={_DTYPE.value}", "--devices=1",
            f"--settings={_SETTING.value}", "--num_sets=", f"--steps={_STEPS.value}",
            *extra]  # fmt: skip


def child_env() -> dict:
    env = {**os.environ, "XLA_PYTHON_CLIENT_PREALLOCATE": "false"}
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH")) if p)
    return env


def run_together(procs: int) -> list[list[str]]:
    """P train_speed processes at once, released together after their warm-up."""
    barrier = tempfile.mkdtemp(prefix="dmbn_barrier_")
    cmd = train_speed_cmd(f"--barrier={barrier}:{procs}")
    env = child_env()
    running = [
        subprocess.Popen(
            cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )  # fmt: skip
        for _ in range(procs)
    ]
    cells = []
    for p in running:
        out, err = p.communicate(timeout=_TIMEOUT.value)
        if p.returncode:
            raise RuntimeError(f"train_speed failed ({p.returncode}): {err.strip()[-400:]}")
        cells.append(train_cells(out))
    return cells


def run_program_seeds() -> list[list[str]]:
    """One train_speed process: every conv op x seeds-in-one-program count; its train rows."""
    counts = sorted({int(n) for n in _PROGRAM_SEEDS.value})
    cmd = train_speed_cmd(f"--seeds={','.join(map(str, counts))}",
                          f"--conv_ops={','.join(_CONV_OPS.value)}")  # fmt: skip
    limit = _TIMEOUT.value * len(_CONV_OPS.value)
    done = subprocess.run(cmd, cwd=REPO, env=child_env(), capture_output=True, text=True,
                          timeout=limit)  # fmt: skip
    if done.returncode:  # e.g. out of device memory at the largest S: keep the rows before it
        tail = (done.stderr or done.stdout).strip().splitlines()[-1:] or ["?"]
        print(f"  train_speed stopped ({done.returncode}) after its last row: {tail[0][:300]}")
    return train_rows(done.stdout)


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    check_flags()
    procs = sorted({int(p) for p in _PROCS.value} | {1})  # one process alone: the baseline
    results = {}
    for p in procs:
        results[p] = run_together(p)
        print(f"  {p} processes: {[c[5] for c in results[p]]} ms per step", flush=True)
    print(f"\nsetting {_SETTING.value}, {_DTYPE.value}, {_MODEL.value} model, "
          f"image {_IMAGE_SIZE.value}")  # fmt: skip
    print(table(results, _SEEDS.value))
    if _PROGRAM_SEEDS.value:
        print("\nseeds in one program (one vmapped step), against one 'xla' seed alone:")
        single_ms = statistics.median(float(c[5]) for c in results[1])
        print(program_table(run_program_seeds(), _SEEDS.value, single_ms))


if __name__ == "__main__":
    entry.run(main)
