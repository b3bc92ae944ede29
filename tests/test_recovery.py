"""Training that survives faults: a second process on the workdir, SIGTERM (a checkpoint, then
exit 143), kill -9 with a partial metrics line (exact resume, every step logged once), damaged
checkpoints (fallback to the newest good step, in training and in `restore`), bounds checked
before compiling (no config.json left), a resume below the saved step, a corrupt config.json.

The command-line runs are subprocesses of `experiments.train` on the tiny config; the
reference runs are in-process `train_and_evaluate` calls with the same settings (programs
compiled once per session)."""

import errno
import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time

import jax
import ml_collections
import numpy as np
import orbax.checkpoint as ocp
import pytest
from learnable_data import write_learnable_dataset

from dmbn_jax import inference
from dmbn_jax.io import locks
from dmbn_jax.training import checkpoint as ckpt_lib
from dmbn_jax.training.dmbn import memory
from dmbn_jax.training.dmbn.settings import validate_config
from dmbn_jax.training.dmbn.trainer import train_and_evaluate
from dmbn_jax.training.logging import MetricLogger, read_jsonl, repair_events, repair_jsonl
from dmbn_jax.training.loop import TrainingInterrupted
from experiments import entry, trainers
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


def _tensorboard(directory: pathlib.Path) -> list[tuple[int, str]]:
    """(step, tag) of every summary value in a TensorBoard directory's event files."""
    from tensorboardX.proto import event_pb2

    from dmbn_jax.training.logging import _records

    out = []
    for path in sorted(directory.glob("events.out.tfevents.*")):
        for record in _records(path.read_bytes()):
            event = event_pb2.Event.FromString(record[12:-4])
            out += [(event.step, v.tag) for v in event.summary.value]
    return out


def test_tensorboard_resumes_without_duplicate_steps_or_hparams(tmp_path):
    """Killed after logging step 30 (a torn last event), resumed from the step-10 checkpoint:
    steps 15-30 are cut back, each step is logged once, the hyper-parameters once."""
    config = {"model": {"name": "dmbn"}, "train": {"steps": 40}}
    with MetricLogger(tmp_path) as logger:
        logger.write_hparams(config, ["val/loss"])
        for step in range(0, 31, 5):
            logger.write(step, {"loss": float(step)})
    newest = sorted((tmp_path / "tensorboard").glob("events.out.tfevents.*"))[-1]
    with open(newest, "ab") as f:
        f.write(b"\x10\x00\x00")  # a torn record: killed mid-write
    with MetricLogger(tmp_path, start_step=10) as logger:
        logger.write_hparams(config, ["val/loss"])  # a resumed run: none again
        for step in range(15, 41, 5):
            logger.write(step, {"loss": float(step)})
    seen = _tensorboard(tmp_path / "tensorboard")
    scalars = [step for step, tag in seen if tag == "train/loss"]
    assert scalars == list(range(0, 41, 5))  # each step once
    assert sum(tag == "_hparams_/session_start_info" for _, tag in seen) == 1
    assert repair_events(tmp_path / "tensorboard", 0) > 0  # a fresh start: every summary goes
    assert _tensorboard(tmp_path / "tensorboard") == []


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
    (work / "config.json").write_text("{}")  # no sections: one error, not a diff of every key
    for call in (lambda: trainers.train(_config(dataset), work), lambda: inference.restore(work)):
        with pytest.raises(ValueError, match=r"config.json holds no run config \(no model or"):
            call()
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


def _one_line(call, capsys, monkeypatch) -> tuple[int, str]:
    """(status, last stderr line) of ``call`` as a command ends (experiments/entry.py)."""
    monkeypatch.setenv(entry.ENV_DEBUG, "")
    with pytest.raises(SystemExit) as info:
        entry.guarded(lambda argv: call())(["prog"])
    err = capsys.readouterr().err
    assert "Traceback" not in err and sum(x.startswith("error:") for x in err.splitlines()) == 1
    return info.value.code, err.strip().splitlines()[-1]


def test_a_full_disk_is_one_line_naming_the_path(dataset, tmp_path, monkeypatch, capsys):
    from etils import epath

    def full(self, *args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    kind = type(epath.Path(tmp_path))  # orbax's writer of a checkpoint's metadata
    monkeypatch.setattr(kind, "write_text", full)
    monkeypatch.setattr(kind, "write_bytes", full)
    work = tmp_path / "run"
    code, line = _one_line(
        lambda: train_and_evaluate(_config(dataset, steps=10), work, dataset), capsys, monkeypatch
    )
    assert code == 2
    assert line == (
        f"error: [Errno 28] cannot save step 10 in {work}/best: No space left on device (no "
        "earlier step was saved; free space and run again to resume)"
    )


def test_a_full_disk_names_the_file_it_could_not_write(tmp_path, monkeypatch):
    def full(self, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(pathlib.Path, "write_bytes", full)
    config = ml_collections.ConfigDict({"model": {"name": "dmbn"}, "train": {"steps": 1}})
    message = rf"\[Errno 28\] cannot write {tmp_path}/config.json: No space left on device"
    with pytest.raises(OSError, match=message):
        ckpt_lib.save_config(tmp_path, config)
    assert list(tmp_path.iterdir()) == []  # nothing half-written


def test_orbax_thread_traces_only_with_traceback(monkeypatch):
    import logging

    from experiments import console

    orbax = "/site-packages/orbax/checkpoint/_src/futures/future.py"
    try:
        raise ValueError("RESOURCE_EXHAUSTED: ... [os_error_code='28']")
    except ValueError:
        record = logging.LogRecord("absl", logging.ERROR, orbax, 1, "thread", (), sys.exc_info())
    monkeypatch.setenv(entry.ENV_DEBUG, "")
    assert not console.ProjectInfoOnly().filter(record)
    monkeypatch.setenv(entry.ENV_DEBUG, "1")
    assert console.ProjectInfoOnly().filter(record)


def test_a_step_without_its_manifest_is_never_loaded(dataset, full_run, tmp_path, caplog):
    work = tmp_path / "run"
    shutil.copytree(full_run.workdir, work)
    for what in ("checkpoints", "best"):  # step 20 unverifiable, and damaged besides
        (work / what / "20" / ckpt_lib.MANIFEST_NAME).unlink()
        _damage(work / what / "20", "flip")
    _, params = inference.restore(work)  # best and latest unverified: step 10
    ckpt = ckpt_lib.Checkpointer(work)
    assert ckpt.restore_params(params, which="best")[0] == 10
    ckpt.close()
    # Training sets the unverified step aside (with a warning) and trains 10 -> 20 again.
    with caplog.at_level("WARNING"):
        resumed = train_and_evaluate(_config(dataset), work, dataset)
    assert f"no {ckpt_lib.MANIFEST_NAME} to verify its files against" in caplog.text
    assert _same(resumed.state.params, full_run.state.params)
    for step_dir in (work / "checkpoints").iterdir():  # none verifies: refused, saying why
        (step_dir / ckpt_lib.MANIFEST_NAME).unlink()
    shutil.rmtree(work / "best")
    with pytest.raises(ckpt_lib.CheckpointError, match=f"step 10: no {ckpt_lib.MANIFEST_NAME}"):
        inference.restore(work)


def test_restore_while_training_rotates_steps_is_consistent_and_quiet(
    full_run, tmp_path, monkeypatch, caplog
):
    """The best step vanishes while it is read (a training saved a better one and rotated it
    away): restore takes the next good step, without a warning."""
    work = tmp_path / "run"
    shutil.copytree(full_run.workdir, work)
    restore = ocp.CheckpointManager.restore

    def rotated_mid_read(self, step, *args, **kwargs):
        if pathlib.Path(self.directory).name == ckpt_lib.BEST_DIR:
            shutil.rmtree(pathlib.Path(self.directory) / str(step))
        return restore(self, step, *args, **kwargs)

    monkeypatch.setattr(ocp.CheckpointManager, "restore", rotated_mid_read)
    with caplog.at_level("WARNING"):
        _, params = inference.restore(work)
    assert _same(params, full_run.state.params)  # checkpoints/20: the same step's parameters
    assert caplog.records == [], caplog.text


def test_sigint_saves_and_resumes_bit_identically(dataset, full_run, tmp_path, monkeypatch):
    """Ctrl-C in the middle of training (SIGINT, here after the step-5 log line): a checkpoint
    of the next step, TrainingInterrupted; the resumed run equals the uninterrupted one."""
    from dmbn_jax.training import logging as train_logging

    write = train_logging.MetricLogger.write

    def write_then_ctrl_c(self, step, metrics, split="train"):
        write(self, step, metrics, split)
        if split == "train" and step == 5:
            os.kill(os.getpid(), signal.SIGINT)  # handled in this (the main) thread

    work = tmp_path / "run"
    monkeypatch.setattr(train_logging.MetricLogger, "write", write_then_ctrl_c)
    with pytest.raises(TrainingInterrupted) as stop:
        train_and_evaluate(_config(dataset), work, dataset)
    monkeypatch.undo()
    assert stop.value.signum == signal.SIGINT and stop.value.step == 6
    assert str(stop.value).startswith("training stopped by SIGINT after step 6; a checkpoint")
    assert ckpt_lib.saved_step(work) == 6
    resumed = train_and_evaluate(_config(dataset), work, dataset)
    assert _same(resumed.state.params, full_run.state.params)
