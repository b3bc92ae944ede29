"""One-line errors of the commands (experiments/entry.py): every main goes through the wrapper;
user errors print `error: <message>` and exit 2, --traceback / DMBN_DEBUG=1 show the trace,
bugs keep theirs; the collector's raw-traceback cases (bad MUJOCO_GL, an unwritable or full
filesystem) end in one line with nothing half-written."""

import ast
import errno
import json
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


# --------------------------------------------------------------------------- what a user trips over

# (id, command and flags, text the one error line holds); {w}: the workdir given (absent, or
# as the row prepares it, and unchanged after), {tmp}: the test's folder. All run at once.
USER_ERRORS = [
    ("config typo in a field", "train --config=experiments/configs/quickstart.py "
     "--config.train.stpes=10 --workdir={w}", "did you mean --config.train.steps?"),
    ("config typo in a section", "train --config=experiments/configs/quickstart.py "
     "--config.trian.steps=5 --workdir={w}", "no field 'trian' in the config; did you mean "
     "--config.train.steps?"),
    ("config typo, default config", "collect --config.num_epsiodes=3 --workdir={w}",
     "did you mean --config.num_episodes?"),
    ("config typo, experiments' config", "exp_latent --config.dmbn.trian.steps=3 --workdir={w}",
     "no field 'trian' in dmbn; did you mean --config.dmbn.train.steps?"),
    ("config argument it does not take", "train --config=experiments/configs/quickstart.py:foo "
     "--workdir={w}", "get_config() takes 0 positional arguments but 1 was given"),
    ("config file missing", "train --config=nope.py --workdir={w}", "no config file 'nope.py'"),
    ("required flag missing", "train --config=experiments/configs/tiny.py:{tmp}/data",
     "--workdir is required"),
    ("unknown flag", "train --config=experiments/configs/tiny.py:{tmp}/data --workdir={w} "
     "--stpes=1", "Unknown command line flag 'stpes'"),
    ("steps=0", "train --config=experiments/configs/tiny.py:{tmp}/data --workdir={w} "
     "--config.train.steps=0", "train.steps must be an int >= 1, got 0"),
    ("tiny.py without its dataset", "train --config=experiments/configs/tiny.py --workdir={w}",
     "tiny.py needs a dataset directory after its name: "
     "--config=experiments/configs/tiny.py:<dataset dir>"),
    ("config.json = {}", "train --config=experiments/configs/tiny.py:{tmp}/data --workdir={w}",
     "config.json holds no run config (no model or train section)"),
    ("importer onto a dataset", "import_reference --src={tmp}/src --out={w}",
     "already exists; pass --overwrite to replace it"),
    ("explore on a folder that is no run", "explore --workdir={w}", "is not a training workdir"),
]  # fmt: skip
PREPARED = {"config.json = {}": {"config.json": "{}"}, "importer onto a dataset": {"x": "keep"}}


def _tree(path: pathlib.Path) -> dict[str, bytes] | None:
    if not path.exists():
        return None
    return {str(p.relative_to(path)): p.read_bytes() for p in path.rglob("*") if p.is_file()}


# One process imports the heavy libraries once and forks a child per row, which runs
# `python -m experiments.<name> <args>` as runpy does (a fresh interpreter per row would spend
# most of the time importing JAX); the children run at once.
FORKS = r"""
import json, os, runpy, sys
import absl.app, flax, jax, ml_collections, numpy, optax, orbax.checkpoint  # noqa
rows, children = json.loads(sys.argv[1]), {}
for name, (module, args) in rows.items():
    out_r, out_w = os.pipe()
    err_r, err_w = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.dup2(out_w, 1)
        os.dup2(err_w, 2)
        sys.argv = [f"experiments/{module}.py", *args]
        code = 0
        try:
            runpy.run_module(f"experiments.{module}", run_name="__main__", alter_sys=True)
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else 1
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    os.close(out_w)
    os.close(err_w)
    children[name] = (pid, out_r, err_r)
result = {}
for name, (pid, out_r, err_r) in children.items():
    with os.fdopen(out_r) as out, os.fdopen(err_r) as err:
        texts = out.read(), err.read()
    result[name] = [os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1]), *texts]
print(json.dumps(result))
"""


@pytest.fixture(scope="module")
def user_errors(tmp_path_factory):
    """Every USER_ERRORS row as a command: id -> (status, stdout, stderr, workdir, before)."""
    tmp = tmp_path_factory.mktemp("user_errors")
    rows, before = {}, {}
    for i, (name, command, _) in enumerate(USER_ERRORS):
        work = tmp / f"w{i}"
        for file, text in PREPARED.get(name, {}).items():
            (work / file).parent.mkdir(parents=True, exist_ok=True)
            (work / file).write_text(text)
        module, *args = command.format(w=work, tmp=tmp).split()
        rows[name], before[name] = (module, args), (work, _tree(work))
    run = _run(["-c", FORKS, json.dumps(rows)])
    assert run.returncode == 0, run.stderr[-3000:]
    out = json.loads(run.stdout.strip().splitlines()[-1])
    return {name: (*out[name], *before[name]) for name in rows}


@pytest.mark.parametrize(
    "name, text", [(n, t) for n, _, t in USER_ERRORS], ids=[n for n, _, _ in USER_ERRORS]
)
def test_a_user_error_is_one_line_status_2_and_writes_nothing(user_errors, name, text):
    code, stdout, stderr, work, before = user_errors[name]
    assert code == 2, stderr[-3000:]
    assert stderr.splitlines() == [stderr.strip()], stderr[-3000:]  # one line, nothing else
    assert stderr.startswith("error: ") and text in stderr, stderr
    assert "config_config" not in stderr and "Traceback" not in stderr
    assert _tree(work) == before  # nothing written (absent stays absent)


def test_flag_errors_show_the_trace_on_request(tmp_path):
    args = ["-m", "experiments.train", "--config=experiments/configs/quickstart.py"]
    run = _run([*args, "--config.train.stpes=1", f"--workdir={tmp_path}/w", "--traceback"])
    assert run.returncode == 1 and "Traceback" in run.stderr and "stpes" in run.stderr
    bad = _run(["-m", "experiments.explore", f"--workdir={tmp_path}/w", "--traceback"])
    assert bad.returncode == 1 and "Traceback" in bad.stderr and "FileNotFoundError" in bad.stderr
    assert not (tmp_path / "w").exists()


def test_nearest_field_of_an_override():
    import ml_collections

    config = ml_collections.ConfigDict({"train": {"steps": 1, "seed": 0}, "data": {"source": ""}})
    assert entry.unknown_field(config, "train.steps") is None
    assert "did you mean --config.train.steps?" in entry.unknown_field(config, "train.stpes")
    assert "did you mean --config.data.source?" in entry.unknown_field(config, "dta.source")
    assert "its fields: seed, steps" in entry.unknown_field(config, "train.zzzzz")
    assert "train.steps is a value (int)" in entry.unknown_field(config, "train.steps.x")


def test_ctrl_c_outside_training_is_one_line_and_130(capsys, monkeypatch):
    def main(argv):
        raise KeyboardInterrupt

    code, err = _exit(main, capsys, monkeypatch)
    assert code == 130 and err.splitlines() == ["error: interrupted (Ctrl-C)"]
    monkeypatch.setenv(entry.ENV_DEBUG, "1")
    with pytest.raises(KeyboardInterrupt):
        entry.guarded(main)(["prog"])
