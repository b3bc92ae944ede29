"""Training that survives faults: a second process on the workdir, SIGTERM (a checkpoint, then
exit 143), kill -9 with a partial metrics line (exact resume, every step logged once), damaged
checkpoints (fallback to the newest good step, in training and in `restore`), bounds checked
before compiling (no config.json left), a resume below the saved step, a corrupt config.json.

The command-line runs are subprocesses of `experiments.train` on the tiny config; the
reference runs are in-process `train_and_evaluate` calls with the same settings (programs
compiled once per session)."""

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import jax
import numpy as np
import pytest
from learnable_data import write_learnable_dataset

from dmbn_jax import inference
from dmbn_jax.io import locks
from dmbn_jax.training import checkpoint as ckpt_lib
from dmbn_jax.training.dmbn import memory
from dmbn_jax.training.dmbn.settings import validate_config
from dmbn_jax.training.dmbn.trainer import train_and_evaluate
from dmbn_jax.training.logging import read_jsonl, repair_jsonl
from experiments import trainers
from experiments.configs.tiny import tiny_train_config

REPO = pathlib.Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO), "JAX_PLATFORMS": "cpu"}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "synthetic"
    return write_learnable_dataset(path, num_episodes=4, image_size=32, lengths=(10, 16))


def _config(dataset, steps=20, **train):
    config = tiny_train_config(dataset, image_size=16, steps=steps)
    config.train.eval_every = 1000  # evaluation only at the end: it does not change training
    for k, v in train.items():
        setattr(config.train, k, v)
    return config


def _same(a, b) -> bool:
    return all(
        np.array_equal(np.asarray(x), np.asarray(y))
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
    )


def _train_cmd(dataset, workdir, cache, steps, **train):
    flags = {"steps": steps, "eval_every": 1000, "log_every": 5, **train}
    return [
        sys.executable,
        "-m",
        "experiments.train",
        f"--config={REPO}/experiments/configs/tiny.py:{dataset}",
        f"--workdir={workdir}",
        f"--compilation_cache_dir={cache}",
        *(f"--config.train.{k}={v}" for k, v in flags.items()),
    ]


def _wait(predicate, proc, what: str, timeout: float = 300.0):
    start = time.perf_counter()
    while not predicate():
        if proc.poll() is not None:
            raise AssertionError(f"{what}: the run ended first:\n{proc.stderr.read()}")
        if time.perf_counter() - start > timeout:
            proc.kill()
            raise AssertionError(f"{what}: timed out")
        time.sleep(0.05)


def _logged_step(workdir) -> int:
    try:
        steps = [r["step"] for r in read_jsonl(workdir) if r["split"] == "train"]
    except (FileNotFoundError, ValueError):
        return -1
    return max(steps, default=-1)


def _holds_lock(workdir, pid) -> bool:
    try:
        return locks.lock_file(workdir).read_text().strip() == str(pid)
    except OSError:
        return False


@pytest.fixture(scope="module")
def full_run(dataset, tmp_path_factory):
    """An uninterrupted 20-step run (checkpoints at 10 and 20)."""
    return train_and_evaluate(_config(dataset), tmp_path_factory.mktemp("full"), dataset)


def _damage(step_dir: pathlib.Path, how: str) -> None:
    files = sorted(step_dir.rglob("ocdbt.process_0/d/*"), key=lambda p: p.stat().st_size)
    target = files[-1]
    if how == "delete":
        target.unlink()
    else:  # same size, 16 bytes inverted: orbax alone restores this silently
        data = bytearray(target.read_bytes())
        for i in range(len(data) // 2, len(data) // 2 + 16):
            data[i] ^= 0xFF
        target.write_bytes(bytes(data))


@pytest.mark.parametrize("how", ["flip", "delete"])
def test_damaged_latest_checkpoint_falls_back(dataset, full_run, tmp_path, how, caplog):
    work = tmp_path / "run"
    train_and_evaluate(_config(dataset), work, dataset)
    _damage(work / "checkpoints" / "20", how)
    _damage(work / "best" / "20", how)
    with caplog.at_level("WARNING"):
        _, params = inference.restore(work)  # best damaged -> latest damaged -> step 10
    assert "step 20" in caplog.text and "cannot be read" in caplog.text
    ckpt = ckpt_lib.Checkpointer(work)
    step, at_10 = ckpt.restore_params(params, which="latest")
    ckpt.close()
    assert step == 10 and _same(params, at_10)
    # Resuming sets the damaged steps aside and retrains 10 -> 20: the uninterrupted model.
    resumed = train_and_evaluate(_config(dataset), work, dataset)
    assert _same(resumed.state.params, full_run.state.params)
    assert sorted(p.name.rsplit("-", 1)[0] for p in (work / "damaged_checkpoints").iterdir()) == [
        "best-20",
        "checkpoints-20",
    ]
    assert ckpt_lib.verify_step(ckpt_lib.Checkpointer(work)._last, 20) is None  # saved anew


def test_no_readable_checkpoint_is_one_error(dataset, tmp_path):
    work = tmp_path / "run"
    train_and_evaluate(_config(dataset, steps=10), work, dataset)
    _damage(work / "checkpoints" / "10", "flip")
    _damage(work / "best" / "10", "flip")
    with pytest.raises(ckpt_lib.CheckpointError, match=r"no readable checkpoint .*step 10: .*sha"):
        inference.restore(work)


def test_repair_jsonl_keeps_complete_lines_up_to_the_resumed_step(tmp_path):
    path = tmp_path / "metrics.jsonl"
    lines = [json.dumps({"step": s, "split": "train", "loss": 1.0}) for s in range(0, 31, 5)]
    path.write_text("\n".join(lines) + '\n{"step": 35, "spl')
    assert repair_jsonl(path, 10) == 5  # 15, 20, 25, 30 and the partial line
    assert [r["step"] for r in read_jsonl(path)] == [0, 5, 10]
    assert repair_jsonl(path, 10) == 0  # nothing more to drop: the file is left alone
    assert repair_jsonl(path, 0) == 3  # a fresh start logs step 0 again
    assert path.read_text() == ""


def _expect_refused(config, workdir, match):
    with pytest.raises(ValueError, match=match):
        trainers.train(config, workdir)
    assert not (workdir / ckpt_lib.CONFIG_NAME).exists()
    assert not workdir.exists() or not any(workdir.iterdir())


def test_bounds_checked_before_compiling_leave_no_config(dataset, tmp_path, monkeypatch):
    _expect_refused(_config(dataset, learning_rate=float("inf")), tmp_path / "a", "finite")
    _expect_refused(_config(dataset, learning_rate=-1e-3), tmp_path / "b", "finite and > 0")
    _expect_refused(
        _config(dataset, obs_max=5000), tmp_path / "c", r"obs_max 5000 is more than the shortest"
    )
    # batch x targets x image size against a device of 1 GiB
    monkeypatch.setattr(memory, "host_memory_bytes", lambda: 2**30)
    _expect_refused(
        _config(dataset, batch_size=4096, num_targets=64, obs_max=10),
        tmp_path / "d",
        r"needs about \d+\.\d GiB .* more than the 1\.0 GiB of one device",
    )


def test_memory_estimate_is_near_xlas(dataset):
    """The estimate against XLA's own figure for one step (the calibration memory.py states)."""
    from dmbn_jax.training.dmbn.trainer import build_programs, initial_state

    config = _config(dataset, batch_size=8, obs_max=10, num_targets=8)
    settings = validate_config(config)
    programs = build_programs(config)
    state = jax.eval_shape(lambda: initial_state(config, programs))
    xla = memory.xla_step_bytes(programs.batch_step, state, settings)
    params = sum(x.size for x in jax.tree.leaves(state.params))
    estimate = memory.step_bytes(settings, num_params=params)
    assert 0.75 < estimate / xla < 1.33, (estimate, xla)


def test_resume_below_the_saved_step(dataset, full_run, caplog):
    with pytest.raises(ckpt_lib.ResumeError, match="trained to step 20, past .*train.steps=10"):
        trainers.train(_config(dataset, steps=10), full_run.workdir)
    config = _config(dataset, steps=10, allow_finished=True)
    with caplog.at_level("WARNING"):
        result = trainers.train(config, full_run.workdir)
    assert int(result.state.step) == 20 and "using it as it is" in caplog.text


def test_config_json_problems(dataset, full_run, tmp_path):
    work = tmp_path / "run"
    work.mkdir()
    (work / "config.json").write_text('{"model": ')  # a crash, a bad edit
    with pytest.raises(ValueError, match=r"config.json is not valid JSON"):
        trainers.train(_config(dataset), work)
    with pytest.raises(ValueError, match=r"config.json is not valid JSON"):
        inference.restore(work)
    # A config.json without any checkpoint (a run that failed before its first save) binds
    # nothing: the corrected run starts afresh.
    stale = _config(dataset, learning_rate=1.0)
    ckpt_lib.save_config(work, stale)
    result = train_and_evaluate(_config(dataset), work, dataset)
    assert _same(result.state.params, full_run.state.params)
    assert ckpt_lib.load_config(work).train.learning_rate == _config(dataset).train.learning_rate
    # Checkpoints whose config.json is gone cannot be resumed.
    (work / "config.json").unlink()
    with pytest.raises(ckpt_lib.ResumeError, match="holds checkpoints but no config.json"):
        train_and_evaluate(_config(dataset), work, dataset)


def test_second_run_sigterm_kill9_and_exact_resume(dataset, tmp_path):
    """Last in the module: its in-process runs reuse the programs compiled above."""
    work, cache = tmp_path / "run", tmp_path / "cache"
    first = subprocess.Popen(
        _train_cmd(dataset, work, cache, 100_000, checkpoint_every=100_000),
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
        cwd=REPO,
    )
    _wait(lambda: _holds_lock(work, first.pid), first, "first run locks its workdir")
    # A second training on the same workdir fails at once (the command's one-line form of this
    # error: test_entry.py; two processes of the importer: test_locks.py).
    with pytest.raises(
        locks.WorkdirInUseError, match=f"workdir {work} is in use by pid {first.pid}"
    ):
        trainers.train(_config(dataset, steps=100_000), work)
    # SIGTERM mid-run: a checkpoint of the step it was at, then exit 128 + 15.
    _wait(lambda: _logged_step(work) >= 10, first, "first run trains")
    first.send_signal(signal.SIGTERM)
    assert first.wait(timeout=120) == 143
    stopped = ckpt_lib.saved_step(work)
    assert stopped >= 10
    assert f"error: training stopped by SIGTERM after step {stopped}" in first.stderr.read()

    # Resumed by another process, then killed with -9 after its next checkpoint.
    again = subprocess.Popen(
        _train_cmd(dataset, work, cache, 100_000, checkpoint_every=10),
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
        cwd=REPO,
    )
    target = (stopped // 10 + 2) * 10
    _wait(lambda: (ckpt_lib.saved_step(work) or 0) >= target, again, "resumed run saves")
    _wait(lambda: _logged_step(work) > target + 5, again, "resumed run logs past it")
    again.send_signal(signal.SIGKILL)
    again.wait(timeout=60)
    with open(work / "metrics.jsonl", "a") as f:
        f.write('{"step": 99999, "split": "tr')  # as if killed mid-line
    saved = ckpt_lib.saved_step(work)

    # The last resume finishes a few steps later; it equals one uninterrupted run.
    total = saved + 7
    resumed = train_and_evaluate(_config(dataset, steps=total), work, dataset)
    reference = train_and_evaluate(_config(dataset, steps=total), tmp_path / "ref", dataset)
    assert int(resumed.state.step) == total
    assert _same(resumed.state.params, reference.state.params)
    lines = (work / "metrics.jsonl").read_text().splitlines()
    records = [json.loads(line) for line in lines]  # every line parses
    steps = [r["step"] for r in records if r["split"] == "train"]
    assert steps == list(range(5, total + 1, 5))  # each step once
