"""One-line errors of the commands (experiments/entry.py): every main goes through the wrapper;
user errors print `error: <message>` and exit 2, --traceback / DMBN_DEBUG=1 show the trace,
bugs keep theirs; the collector's raw-traceback cases (bad MUJOCO_GL, an unwritable or full
filesystem) end in one line with nothing half-written."""

import ast
import errno
import os
import pathlib
import signal
import subprocess
import sys

import pytest
from absl import app

from dmbn_jax.io.locks import WorkdirInUseError
from dmbn_jax.training.checkpoint import CheckpointError
from dmbn_jax.training.loop import NonFiniteLossError, TrainingInterrupted
from experiments import entry

REPO = pathlib.Path(__file__).resolve().parents[1]
STDLIB_ONLY = {"gpu_report.py"}  # runs before anything is installed: no absl, no entry.py
ENV = {**os.environ, "PYTHONPATH": str(REPO), "JAX_PLATFORMS": "cpu", "MUJOCO_GL": "egl"}


def test_every_command_ends_through_the_wrapper():
    commands = []
    for path in sorted([*(REPO / "experiments").glob("*.py"), *(REPO / "benchmarks").glob("*.py")]):
        tree = ast.parse(path.read_text())
        guards = [
            n for n in tree.body if isinstance(n, ast.If) and "__main__" in ast.unparse(n.test)
        ]
        if not guards or path.name in STDLIB_ONLY:
            continue
        commands.append(path.name)
        calls = {ast.unparse(n) for n in ast.walk(guards[0]) if isinstance(n, ast.Call)}
        assert "entry.run(main)" in calls, f"{path.name} does not end with entry.run(main)"
        assert "app.run(main)" not in calls, path.name
    assert {"train.py", "collect.py", "import_reference.py", "exp_long_term.py"} <= set(commands)


def _exit(main, capsys, monkeypatch, debug=""):
    monkeypatch.setenv(entry.ENV_DEBUG, debug)
    with pytest.raises(SystemExit) as info:
        entry.guarded(main)(["prog"])
    return info.value.code, capsys.readouterr().err


@pytest.mark.parametrize(
    "error, line",
    [
        (ValueError("invalid config: train.obs_max must be an int >= 1, got 0"), None),
        (OSError(errno.ENOSPC, "No space left on device"), "[Errno 28] No space left on device"),
        (FileNotFoundError("runs/x does not exist"), "FileNotFoundError: runs/x does not exist"),
        (WorkdirInUseError("workdir runs/x is in use by pid 7"), None),
        (CheckpointError("no readable checkpoint in runs/x: step 10: ..."), None),
        (NonFiniteLossError("non-finite loss at training step 3"), None),
    ],
)
def test_user_errors_are_one_line_and_exit_2(error, line, capsys, monkeypatch):
    def main(argv):
        raise error

    code, err = _exit(main, capsys, monkeypatch)
    assert code == entry.EXIT_ERROR == 2
    assert err.splitlines() == [f"error: {line or error}"]


def test_traceback_on_request_and_for_bugs(capsys, monkeypatch):
    def bad_input(argv):
        raise ValueError("bad")

    def bug(argv):
        raise KeyError("a bug")

    monkeypatch.setenv(entry.ENV_DEBUG, "1")
    with pytest.raises(ValueError, match="bad"):
        entry.guarded(bad_input)(["prog"])
    monkeypatch.setenv(entry.ENV_DEBUG, "0")
    with pytest.raises(KeyError):  # not a user error: the trace stays
        entry.guarded(bug)(["prog"])

    def usage(argv):
        raise app.UsageError("unexpected arguments")

    with pytest.raises(app.UsageError):  # absl prints usage and exits 1 itself
        entry.guarded(usage)(["prog"])


def test_sigterm_stop_exits_143(capsys, monkeypatch):
    def main(argv):
        raise TrainingInterrupted(37, signal.SIGTERM)

    code, err = _exit(main, capsys, monkeypatch)
    assert code == 143
    assert err.strip() == (
        "error: training stopped by SIGTERM after step 37; a checkpoint of step 37 was saved: "
        "run the same command again to resume"
    )


def _run(args, env=ENV, timeout=300):
    return subprocess.run(
        [sys.executable, *args], capture_output=True, text=True, env=env, cwd=REPO, timeout=timeout
    )


def test_a_training_command_error_is_one_line(tmp_path):
    work = tmp_path / "run"
    work.mkdir()
    (work / "config.json").write_text('{"model": {')
    args = ["-m", "experiments.train", "--config=experiments/configs/tiny.py:unused"]
    run = _run([*args, f"--workdir={work}"])
    assert run.returncode == 2, run.stderr
    assert "Traceback" not in run.stderr
    assert (
        run.stderr.strip()
        .splitlines()[-1]
        .startswith(f"error: {work}/config.json is not valid JSON")
    )
    shown = _run([*args, f"--workdir={work}", "--traceback"])
    assert shown.returncode == 1 and "Traceback" in shown.stderr


def test_collector_errors_are_one_line(tmp_path):
    cmd = ["-m", "experiments.collect", "--config.num_episodes=2", "--config.image_size=64"]
    cmd.append("--allow_empty_splits")  # 2 episodes leave val/test empty: meant here
    bogus = _run([*cmd, f"--workdir={tmp_path / 'a'}"], env={**ENV, "MUJOCO_GL": "bogus"})
    assert bogus.returncode == 2 and "Traceback" not in bogus.stderr, bogus.stderr
    assert (
        bogus.stderr.strip()
        .splitlines()[-1]
        .startswith(
            "error: cannot load the simulator (MUJOCO_GL=bogus): invalid value for environment "
            "variable MUJOCO_GL: bogus"
        )
    )
    unwritable = _run([*cmd, "--workdir=/sys/dmbn_collect_test"])
    assert unwritable.returncode == 2 and "Traceback" not in unwritable.stderr
    last = unwritable.stderr.strip().splitlines()[-1]  # sysfs: EACCES or EPERM
    assert last.startswith("error: [Errno ") and last.endswith(
        "] cannot lock workdir /sys/dmbn_collect_test (lock file /sys/.dmbn_collect_test.lock): "
        + os.strerror(int(last.split("[Errno ")[1].split("]")[0]))
    )
    assert not (tmp_path / "a").exists()


FULL_DISK = """
import errno, sys
from absl import app
from dmbn_jax.data import writer

def full(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")

writer.write_json_atomic = full  # the dataset's first write hits a full disk
from experiments import collect, entry
entry.run(collect.main)
"""


def test_collector_on_a_full_disk_is_one_line_and_writes_nothing(tmp_path):
    work = tmp_path / "col"
    cmd = ["-c", FULL_DISK, "--config=experiments/configs/collect.py", f"--workdir={work}"]
    sizes = ["--config.num_episodes=2", "--config.image_size=64", "--allow_empty_splits"]
    run = _run([*cmd, *sizes, "--config.physics=c"])
    assert run.returncode == 2 and "Traceback" not in run.stderr, run.stderr
    assert run.stderr.strip().splitlines()[-1] == "error: [Errno 28] No space left on device"
    assert not (work / "dataset").exists()
