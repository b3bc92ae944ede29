"""Data parallelism and multi-process runs on simulated CPU devices.

XLA_FLAGS=--xla_force_host_platform_device_count must be set before JAX starts, so the runs
happen in fresh processes (this file run as a script: ``python tests/test_parallel.py <worker>
<dir>``), which write a JSON of what they saw; the tests compare. Workers:

- 'devices4': one process, 4 devices. The same config (global batch 8) trained on a 1-device
  and a 4-device mesh; checkpoints of each resumed on the other; a seed study on a
  (seed 2 x data 2) mesh.
- 'process' x 2: two processes of 2 devices each (jax.distributed over localhost): a run with
  the dataset sharded by episode (each process loads its episodes only), then resumed with the
  dataset on the host (each process gathers its rows of the batch).
All three start at once (the dataset is written first) and compare against 'devices4' after.
"""

import json
import os
import pathlib
import shutil
import socket
import subprocess
import sys
import types

import numpy as np
import pytest

from dmbn_jax.training import distributed, input_pipeline, sharding

REPO = pathlib.Path(__file__).resolve().parents[1]
slow = pytest.mark.slow  # the tests that need the workers
STEPS, MORE = 6, 8  # a run, and its resumption
TOL = 1e-5  # 4 devices sum the gradient in another order than 1


# --- workers (run in fresh processes) ----------------------------------------------------------


def _config(dataset, steps=STEPS, **data):
    from experiments.configs.tiny import tiny_train_config

    config = tiny_train_config(dataset, image_size=16, steps=steps)
    config.train.batch_size = 8
    config.train.checkpoint_every = STEPS
    config.train.eval_every = STEPS
    config.eval.at_start = False
    for k, v in data.items():
        setattr(config.data, k, v)
    return config


def _dump(path: pathlib.Path, tree) -> None:
    import jax
    from flax import serialization

    # msgpack, not pickle: results cross the process boundary as plain arrays.
    path.write_bytes(serialization.msgpack_serialize(jax.device_get(tree)))


def _worker_devices4(out: pathlib.Path) -> None:
    import jax

    from dmbn_jax.training.dmbn.multi_seed import seed_config, train_seeds
    from dmbn_jax.training.dmbn.trainer import train_and_evaluate

    dataset = str(out / "data")
    mesh4 = sharding.make_mesh()
    mesh1 = sharding.make_mesh(devices=jax.devices()[:1])
    seen = {"devices": len(jax.devices())}
    runs = {
        "d1": (_config(dataset), mesh1),
        "d4": (_config(dataset), mesh4),
        "d1_seed1": (seed_config(_config(dataset), 1), mesh1),
    }
    for name, (config, mesh) in runs.items():
        result = train_and_evaluate(config, out / name, dataset, mesh=mesh)
        _dump(out / f"{name}.msgpack", result.state.params)
        seen[f"{name}_sharding"] = str(jax.tree.leaves(result.state.params)[0].sharding.spec)
    # Checkpoints written on 4 devices resume on 1 and vice versa.
    for src, dst, mesh in (("d4", "d4_to_d1", mesh1), ("d1", "d1_to_d4", mesh4)):
        shutil.copytree(out / src, out / dst)
        result = train_and_evaluate(_config(dataset, steps=MORE), out / dst, dataset, mesh=mesh)
        _dump(out / f"{dst}.msgpack", result.state.params)
    result = train_and_evaluate(_config(dataset, steps=MORE), out / "d1_full", dataset, mesh=mesh1)
    _dump(out / "d1_full.msgpack", result.state.params)
    # Seeds over a 'seed' mesh axis, each seed's batch over 'data'.
    study = train_seeds(_config(dataset), out / "seeds", dataset, "0,1", seed_devices=2)
    for i, s in enumerate(study.seeds):
        _dump(out / f"seed{s}.msgpack", jax.tree.map(lambda x, i=i: x[i], study.states.params))
    seen["seed_sharding"] = str(jax.tree.leaves(study.states.params)[0].sharding.spec)
    # A global batch that does not split over the devices is refused before any work.
    config = _config(dataset)
    config.train.batch_size = 6
    try:
        train_and_evaluate(config, out / "bad", dataset, mesh=mesh4)
    except ValueError as e:
        seen["bad_batch_error"] = str(e)
    seen["bad_workdir_exists"] = (out / "bad").exists()
    (out / "devices4.json").write_text(json.dumps(seen))


def _worker_process(out: pathlib.Path) -> None:
    assert distributed.initialize_distributed()  # from the JAX_* env vars set by the test
    import jax

    from dmbn_jax.training.dmbn.trainer import train_and_evaluate

    pid = jax.process_index()
    mesh = sharding.make_mesh()
    dataset = str(out / "data")
    lo, hi = sharding.process_episode_range(5, mesh, "episode")
    seen = {
        "pid": pid,
        "main": sharding.is_main_process(),
        "devices": len(jax.devices()),
        "local": len(jax.local_devices()),
        "episodes": [lo, hi],
    }
    fresh = train_and_evaluate(
        _config(dataset, on_device="sharded"), out / "mp", dataset, mesh=mesh
    )
    if sharding.is_main_process():
        _dump(out / "mp.msgpack", fresh.state.params)
    resumed = train_and_evaluate(
        _config(dataset, steps=MORE, on_device="never"), out / "mp", dataset, mesh=mesh
    )
    if sharding.is_main_process():
        _dump(out / "mp_resumed.msgpack", resumed.state.params)
    (out / f"process{pid}.json").write_text(json.dumps(seen))


# --- the tests ---------------------------------------------------------------------------------


def _launch(worker: str, out: pathlib.Path, devices: int, env: dict | None = None):
    full_env = {
        **os.environ,
        # LLVM optimisation off: compiles about twice as fast; these tiny runs need no speed.
        "XLA_FLAGS": f"--xla_force_host_platform_device_count={devices} "
        "--xla_backend_optimization_level=0",
        "JAX_PLATFORMS": "cpu",
        "PYTHONPATH": str(REPO),
        **(env or {}),
    }
    return subprocess.Popen(
        [sys.executable, __file__, worker, str(out)],
        env=full_env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def _wait(procs, timeout=600) -> None:
    for p in procs:
        output, _ = p.communicate(timeout=timeout)
        assert p.returncode == 0, output[-4000:]


def _load(path: pathlib.Path):
    from flax import serialization

    return serialization.msgpack_restore(path.read_bytes())


def _max_diff(a, b) -> float:
    import jax

    return max(
        float(np.max(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64))))
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
    )


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Write the dataset, run the workers ('devices4' and two 'process') at once."""
    from learnable_data import write_learnable_dataset

    out = tmp_path_factory.mktemp("parallel")
    # 5 training episodes: sharded by episode over 4 devices they are padded to 8.
    write_learnable_dataset(out / "data", num_episodes=6, image_size=32, lengths=(10, 16))
    with socket.socket() as s:
        s.bind(("localhost", 0))
        port = s.getsockname()[1]
    env = {"JAX_COORDINATOR_ADDRESS": f"localhost:{port}", "JAX_NUM_PROCESSES": "2"}
    procs = [_launch("devices4", out, 4)]
    procs += [_launch("process", out, 2, {**env, "JAX_PROCESS_ID": str(i)}) for i in range(2)]
    _wait(procs)
    return out


@slow
def test_four_devices_train_the_same_model_as_one(runs):
    seen = json.loads((runs / "devices4.json").read_text())
    assert seen["devices"] == 4
    assert seen["d4_sharding"] == "P()"  # params replicated
    one = _load(runs / "d1.msgpack")
    assert _max_diff(_load(runs / "d4.msgpack"), one) < TOL
    # ... and training moved the parameters far more than that.
    assert _max_diff(_load(runs / "d1_full.msgpack"), one) > 1e-3


@slow
def test_checkpoints_move_between_device_counts(runs):
    from dmbn_jax import inference

    full = _load(runs / "d1_full.msgpack")  # uninterrupted MORE steps on one device
    assert _max_diff(_load(runs / "d4_to_d1.msgpack"), full) < TOL  # written on 4, resumed on 1
    assert _max_diff(_load(runs / "d1_to_d4.msgpack"), full) < TOL  # written on 1, resumed on 4
    # Written on 4 devices, read in this process (1 device).
    _, params = inference.restore(runs / "d4", which="latest")
    assert _max_diff(params, _load(runs / "d4.msgpack")) == 0.0


@slow
def test_seed_axis_over_devices_equals_separate_runs(runs):
    seen = json.loads((runs / "devices4.json").read_text())
    assert seen["seed_sharding"] == "P('seed',)"
    assert _max_diff(_load(runs / "seed0.msgpack"), _load(runs / "d1.msgpack")) < TOL
    assert _max_diff(_load(runs / "seed1.msgpack"), _load(runs / "d1_seed1.msgpack")) < TOL


@slow
def test_indivisible_batch_is_refused(runs):
    seen = json.loads((runs / "devices4.json").read_text())
    assert "batch_size=6" in seen["bad_batch_error"]
    assert "not divisible by the 4 devices" in seen["bad_batch_error"]
    assert not seen["bad_workdir_exists"]


@slow
def test_two_processes_train_save_and_restore(runs):
    from dmbn_jax import inference
    from dmbn_jax.training import checkpoint as ckpt_lib
    from dmbn_jax.training.logging import read_jsonl

    seen = [json.loads((runs / f"process{i}.json").read_text()) for i in range(2)]
    assert [s["main"] for s in seen] == [True, False]
    assert all(s["devices"] == 4 and s["local"] == 2 for s in seen)
    # 5 episodes padded to 8 over 4 devices: each process loads its half only.
    assert [s["episodes"] for s in seen] == [[0, 4], [4, 8]]
    # Dataset sharded by episode over the 4 devices of 2 processes: the 1-device run.
    assert _max_diff(_load(runs / "mp.msgpack"), _load(runs / "d1.msgpack")) < TOL
    # Resumed by the two processes from their checkpoint, gathering on the host: the same run.
    assert _max_diff(_load(runs / "mp_resumed.msgpack"), _load(runs / "d1_full.msgpack")) < TOL
    # Written by two processes, read back in this one (one device).
    _, params = inference.restore(runs / "mp", which="latest")
    assert _max_diff(params, _load(runs / "mp_resumed.msgpack")) == 0.0
    assert ckpt_lib.Checkpointer(runs / "mp").all_steps() == [STEPS, MORE]
    # Only process 0 logged: one record per logged step.
    steps = [r["step"] for r in read_jsonl(runs / "mp") if r["split"] == "train"]
    assert steps == [5]


# --- in-process: settings that need no devices -------------------------------------------------


def test_distributed_spec_from_arguments_and_env():
    env = {"JAX_COORDINATOR_ADDRESS": "h0:1234", "JAX_NUM_PROCESSES": "4", "JAX_PROCESS_ID": "2"}
    assert distributed.distributed_spec(environ={}) is None
    assert distributed.distributed_spec(environ={"JAX_NUM_PROCESSES": "1"}) is None
    spec = distributed.distributed_spec(environ=env)
    assert spec == distributed.DistributedSpec("h0:1234", 4, 2)
    spec = distributed.distributed_spec("h1:99", 2, 1, environ=env)  # arguments win
    assert spec == distributed.DistributedSpec("h1:99", 2, 1)
    assert distributed.distributed_spec(environ={"SLURM_STEP_NUM_TASKS": "8"}) == (
        distributed.DistributedSpec()
    )
    assert distributed.distributed_spec(environ={"SLURM_STEP_NUM_TASKS": "1"}) is None
    with pytest.raises(ValueError, match="needs all of"):
        distributed.distributed_spec(environ={"JAX_COORDINATOR_ADDRESS": "h0:1"})
    with pytest.raises(ValueError, match="process_id must be in"):
        distributed.distributed_spec("h0:1", 2, 2, environ={})
    with pytest.raises(ValueError, match="JAX_NUM_PROCESSES must be an integer"):
        distributed.distributed_spec(environ={"JAX_NUM_PROCESSES": "two"})


def test_single_process_never_initialises_distributed(monkeypatch):
    for var in ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID",
                *distributed.CLUSTER_TASK_VARS):  # fmt: skip
        monkeypatch.delenv(var, raising=False)
    assert distributed.initialize_distributed() is False
    assert sharding.is_main_process()


def test_placement_choice_and_batch_check():
    mesh = types.SimpleNamespace(shape={sharding.SEED_AXIS: 1, sharding.DATA_AXIS: 4})
    choose = input_pipeline.choose_placement
    assert choose("auto", 10**9, mesh, None) == "replicated"  # CPU: no device limit
    assert choose("auto", 10**9, mesh, 4 * 10**9) == "replicated"
    assert choose("auto", 10**9, mesh, 10**9) == "episode"  # a quarter fits
    assert choose("auto", 10**10, mesh, 10**9) == "host"
    assert choose("never", 1, mesh, None) == "host"
    assert choose("sharded", 1, mesh, None) == "episode"
    with pytest.raises(ValueError, match="on_device must be one of"):
        choose("sometimes", 1, mesh, None)
    sharding.check_batch_size(8, mesh)
    with pytest.raises(ValueError, match="batch_size=6 .* not divisible by the 4 devices"):
        sharding.check_batch_size(6, mesh)


if __name__ == "__main__":
    {"devices4": _worker_devices4, "process": _worker_process}[sys.argv[1]](
        pathlib.Path(sys.argv[2])
    )
