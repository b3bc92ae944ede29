"""Seeds sharing a device: training processes run at once on one device give each seed the run
it gets alone, bit for bit.

benchmarks/gpu_mirror_shards.sh (DMBN_MIRROR_PROCS), gpu_sweep_shards.sh (DMBN_SWEEP_PROCS) and
benchmarks/seed_sharing.py run several processes on one GPU; the shard processes
(experiments.mirror_shard, experiments.exp_<sweep>) train each of their runs with the trainer
that experiments.train runs (experiments/trainers.py, training/run.py). Here experiments.train
itself, in the scripts' environment (XLA_PYTHON_CLIENT_PREALLOCATE=false, one
JAX_COMPILATION_CACHE_DIR for all): seed 0 alone, then seeds 0 and 1 at once, the tiny config
on the CPU. The processes share the CPU's cores, the compilation cache and the dataset; the
GPU's own sources of difference under contention (autotuning, atomics) are not covered here.
"""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys

import jax
import numpy as np
import pytest
from learnable_data import write_learnable_dataset

import dmbn_jax
from dmbn_jax.training.logging import read_jsonl

REPO = pathlib.Path(__file__).resolve().parents[1]
STEPS = 200  # a few seconds of steps per process, so that the two step at the same time


def _start(data: pathlib.Path, workdir: pathlib.Path, seed: int, cache: pathlib.Path):
    env = {
        **os.environ,
        "PYTHONPATH": str(REPO),
        "JAX_PLATFORMS": "cpu",
        "MUJOCO_GL": "egl",
        "XLA_PYTHON_CLIENT_PREALLOCATE": "false",
        "JAX_COMPILATION_CACHE_DIR": str(cache),
    }
    cmd = [sys.executable, "-m", "experiments.train",
           f"--config=experiments/configs/tiny.py:{data}", f"--workdir={workdir}",
           f"--config.train.seed={seed}", f"--config.train.steps={STEPS}",
           "--config.train.eval_every=100", "--config.train.checkpoint_every=100"]  # fmt: skip
    return subprocess.Popen(
        cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )


def _wait(*procs) -> None:
    for p in procs:
        out, _ = p.communicate(timeout=600)
        assert p.returncode == 0, out[-3000:]


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> pathlib.Path:
    root = tmp_path_factory.mktemp("shared")
    data = write_learnable_dataset(root / "data", num_episodes=5, image_size=16, lengths=(8, 10))
    cache = root / "cache"
    _wait(_start(data, root / "alone_0", 0, cache))
    _wait(*(_start(data, root / f"shared_{s}", s, cache) for s in (0, 1)))
    return root


def _params(workdir: pathlib.Path) -> list[np.ndarray]:
    return [np.asarray(x) for x in jax.tree.leaves(dmbn_jax.restore(workdir, "latest")[1])]


def test_a_seed_sharing_the_device_trains_as_it_does_alone(runs):
    alone, shared, other = (_params(runs / n) for n in ("alone_0", "shared_0", "shared_1"))
    assert all(np.array_equal(a, b) for a, b in zip(alone, shared, strict=True))
    assert not any(np.array_equal(a, b) for a, b in zip(alone, other, strict=True))
    val = [_validation(runs / n) for n in ("alone_0", "shared_0")]
    assert val[0] == val[1] and [r["step"] for r in val[0]] == [0, 100, 200]


def _validation(workdir: pathlib.Path) -> list[dict]:
    """The validation records of metrics.jsonl, without their wall-clock times."""
    records = read_jsonl(workdir)
    return [{k: v for k, v in r.items() if k != "time"} for r in records if r["split"] == "val"]


def test_the_seeds_in_one_program_table_reads_train_speed_rows():
    """benchmarks/seed_sharing second table from train_speed rows (label, step ms at 5,
    GFLOP/target at 8): seed-steps/s, the speed-up over one 'xla' seed alone, the wall time."""
    from benchmarks import seed_tables

    assert seed_tables.program_label("s2d/s2d") == ("xla", 1)
    assert seed_tables.program_label("s2d/s2d/gemm x4 seeds") == ("gemm", 4)
    row = ["1", "bfloat16", "", "32", "4", "", "", "", "-"]
    cells = [row[:2] + ["s2d/s2d/gemm x2 seeds"] + row[3:5] + ["20.0"] + row[6:]]
    table = seed_tables.program_table(cells, seeds=10, single_ms=5.0).splitlines()
    # 2 seeds per 20 ms = 100 seed-steps/s, 0.5x of 200 alone; 5 rounds of 20 ms = 20x of 5 ms
    assert table[-1] == "| gemm | 2 | 20.00 | 100.0 | 0.50 | 20.00 | - |"
