"""What the commands show a user: --help texts, the log lines and end summary of a training run
(no orbax INFO, no carriage returns in a log file), its TensorBoard logs, the empty-split check
of a collection, and config paths that resolve from the repository."""

from __future__ import annotations

import io
import json
import logging
import os
import pathlib
import struct
import subprocess
import sys

import pytest

from dmbn_jax.training.reporting import LineProgress
from experiments import console, runtime_flags

REPO = pathlib.Path(__file__).resolve().parents[1]

# Entry point (experiments.<name>, or a benchmarks module) -> flags its --help must list (its
# own required ones and the shared ones).
HELP_FLAGS = {
    "train": ["--config", "--workdir", "--compilation_cache_dir", "--coordinator_address",
              "--num_processes", "--process_id"],
    "seed_study": ["--config", "--workdir", "--seeds", "--coordinator_address", "--process_id"],
    "collect": ["--config", "--workdir", "--resume", "--overwrite", "--allow_empty_splits",
                "--compilation_cache_dir"],
    "import_reference": ["--src", "--out", "--overwrite"],
    "quickstart_figure": ["--workdir", "--out", "--split", "--episode"],
    "convert_checkpoint": ["--workdir", "--flat_optimizer", "--out", "--overwrite"],
    "benchmarks.train_speed": ["--batch_sizes", "--devices"],
    "benchmarks.query_speed": ["--size", "--batch_sizes"],
    "benchmarks.collect_speed": ["--image_size", "--dataset_episodes"],
    "benchmarks.profile_summary": ["--trace"],
    "learning_curve": ["--config", "--workdir", "--sources", "--points", "--cores", "--overwrite"],
}  # fmt: skip
EXPERIMENT_FLAGS = ["--workdir", "--config", "--dmbn_workdir", "--mvae_workdir", "--data",
                    "--split", "--train_steps", "--checkpoint", "--overwrite"]  # fmt: skip
for _name in ("exp_long_term", "exp_missing_modality", "exp_horizon", "exp_latent", "exp_tsne_all"):
    HELP_FLAGS[_name] = EXPERIMENT_FLAGS
HELP_FLAGS["explore"] = ["--workdir", "--data", "--split", "--episodes", "--out", "--fps"]
SHARED_FLAGS = ["--traceback"]  # experiments/entry.py: every command's
REQUIRED = {
    "train": ["--config", "--workdir"],
    "learning_curve": ["--config", "--workdir"],
    "seed_study": ["--config", "--workdir"],
    "collect": ["--workdir"],
    "import_reference": ["--src"],
    "quickstart_figure": ["--workdir"],
    "convert_checkpoint": ["--workdir"],
    **{n: ["--workdir"] for n in HELP_FLAGS if n.startswith("exp_")},
}


def _env(**extra) -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(REPO), "MUJOCO_GL": "egl", **extra}


def _fake_mujoco(root: pathlib.Path) -> pathlib.Path:
    """A folder whose ``mujoco`` package raises ImportError: first on the path, it makes mujoco
    unimportable (a GPU machine without the simulator)."""
    fake = root / "no_simulator" / "mujoco"
    fake.mkdir(parents=True, exist_ok=True)
    (fake / "__init__.py").write_text("raise ImportError('mujoco is not installed here')\n")
    return fake.parent


def _env_without_simulator(root: pathlib.Path) -> dict[str, str]:
    return _env(PYTHONPATH=os.pathsep.join([str(_fake_mujoco(root)), str(REPO)]))


# One process imports the heavy libraries once and forks a child per entry point, which runs
# `python -m experiments.<name> --help` as runpy does (absl exits with 1 after the help); a fresh
# interpreter per command would spend most of a minute importing JAX 15 times.
# Commands that start without the simulator (training on a dataset directory or the published
# data, the importer, the paper's experiments): their --help runs with mujoco unimportable.
NO_SIMULATOR = ["train", "seed_study", "import_reference", "quickstart_figure", "exp_long_term",
                "exp_missing_modality", "exp_horizon", "exp_latent", "exp_tsne_all",
                "convert_checkpoint"]  # fmt: skip

HELP_PROGRAM = r"""
import json, os, runpy, sys, traceback
import absl.app, flax, jax, matplotlib, ml_collections, numpy, optax, orbax.checkpoint  # noqa
out = {}
for name in sys.argv[1:]:
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(r)
        os.dup2(w, 1)
        os.dup2(w, 2)
        module = name if "." in name else f"experiments.{name}"
        if name in os.environ["DMBN_TEST_NO_SIMULATOR"].split(","):
            sys.path.insert(0, os.environ["DMBN_TEST_FAKE_MUJOCO"])  # mujoco: ImportError
            import importlib.util
            assert "no_simulator" in importlib.util.find_spec("mujoco").origin
        sys.argv = [module.replace(".", "/") + ".py", "--help"]
        code = 0
        try:
            runpy.run_module(module, run_name="__main__", alter_sys=True)
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else 1
        except BaseException:
            traceback.print_exc()
            code = 99
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    os.close(w)
    with os.fdopen(r) as f:
        text = f.read()
    out[name] = [os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1]), text]
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def helps(tmp_path_factory):
    """(exit code, output) of every entry point's --help, run from an empty directory; those in
    NO_SIMULATOR with mujoco unimportable."""
    cwd = tmp_path_factory.mktemp("elsewhere")
    run = subprocess.run(
        [sys.executable, "-c", HELP_PROGRAM, *HELP_FLAGS],
        cwd=cwd,
        env=_env(
            DMBN_TEST_NO_SIMULATOR=",".join(NO_SIMULATOR),
            DMBN_TEST_FAKE_MUJOCO=str(_fake_mujoco(tmp_path_factory.mktemp("fake"))),
        ),
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    return json.loads(run.stdout.strip().splitlines()[-1]), cwd


@pytest.mark.parametrize("name", sorted(HELP_FLAGS))
def test_help_lists_required_and_shared_flags(helps, name):
    runs, cwd = helps
    code, text = runs[name]
    assert code == 1 and "Try --helpfull" in text and "Traceback" not in text, text[-3000:]
    for flag in HELP_FLAGS[name] + SHARED_FLAGS:
        assert f"  {flag}:" in text or f"  --[no]{flag[2:]}:" in text, f"{name} --help: {flag}"
    assert "Failed to import" not in text and "WARNING" not in text  # no import notices
    # Required flags say so (absl only checks them when parsing).
    flat = " ".join(text.split())
    for flag in REQUIRED.get(name, []):
        start = flat.index(f"{flag}:")
        assert "(required" in flat[start : start + 200], f"{name} {flag}"
    assert list(cwd.iterdir()) == []  # --help wrote nothing


def test_train_help_says_where_the_config_fields_are(helps):
    flat = " ".join(helps[0]["train"][1].split())
    assert "--config.<section>.<field>=<value>" in flat and "experiments/configs/dmbn.py" in flat
    figure = " ".join(helps[0]["quickstart_figure"][1].split())
    assert "(default: config.figure.episode, 0)" in figure


def test_config_paths_resolve_from_the_repository(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert runtime_flags.repo_config_path("experiments/configs/tiny.py:/data") == (
        f"{REPO}/experiments/configs/tiny.py:/data"
    )
    (tmp_path / "mine.py").write_text("")
    assert runtime_flags.repo_config_path("mine.py") == "mine.py"  # the current dir comes first
    assert runtime_flags.repo_config_path("/abs/x.py:a") == "/abs/x.py:a"
    assert runtime_flags.repo_config_path("missing.py") == "missing.py"  # absl reports it


# --------------------------------------------------------------------------- collection


def test_empty_splits_are_found_with_the_episode_count_that_fills_them():
    from envs import collect  # isort: skip (picks the GL backend)
    from experiments.configs.collect import get_config

    config = get_config()
    config.num_episodes = 4
    missing, enough = collect.empty_splits(config)
    assert sorted(missing) == ["test", "val"] and enough is not None
    config.num_episodes = enough
    assert collect.empty_splits(config)[0] == []
    config.num_episodes = enough - 1
    assert collect.empty_splits(config)[0] != []
    config.num_episodes, config.splits = 4, {"train": 0.5, "val": 0.5, "test": 0.0}
    assert collect.empty_split_message(config) is None  # a 0 fraction is meant to be empty


def test_collect_refuses_empty_splits_before_any_work_from_another_directory(tmp_path):
    """The default config is found from any directory, and the check stops the command with one
    line before anything is created."""
    workdir = tmp_path / "data"
    cmd = [sys.executable, "-m", "experiments.collect", f"--workdir={workdir}"]
    run = subprocess.run(
        [*cmd, "--config.num_episodes=4"],
        cwd=tmp_path,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 2  # experiments/entry.py: a user error
    last = run.stderr.strip().splitlines()[-1]
    assert last.startswith("error: config.splits") and "['test', 'val'] empty" in last
    assert "13 episodes would fill every split" in last and "--allow_empty_splits" in last
    assert "Traceback" not in run.stderr
    assert not workdir.exists()


# --------------------------------------------------------------------------- console output


def _record(level: int, pathname: str, msg: str = "m") -> logging.LogRecord:
    return logging.LogRecord("absl", level, pathname, 1, msg, (), None)


def test_console_keeps_project_info_and_everyone_s_warnings():
    keep = console.ProjectInfoOnly()
    orbax = "/site-packages/orbax/checkpoint/checkpoint_manager.py"
    assert keep.filter(_record(logging.INFO, str(REPO / "dmbn_jax" / "training" / "loop.py")))
    assert keep.filter(_record(logging.INFO, str(REPO / "experiments" / "trainers.py")))
    assert not keep.filter(_record(logging.INFO, orbax))
    assert keep.filter(_record(logging.WARNING, orbax))
    fmt = console.PlainFormatter()
    assert fmt.format(_record(logging.INFO, "x", "training on 1 device")) == "training on 1 device"
    assert fmt.format(_record(logging.WARNING, "x", "careful")) == "WARNING: careful"


def test_line_progress_writes_separate_lines_every_interval():
    now = [0.0]
    out = io.StringIO()
    bar = LineProgress(100, initial=10, interval=5.0, file=out, clock=lambda: now[0])
    for _ in range(30):
        now[0] += 0.5
        bar.update(1)
        bar.set_postfix(loss="1.5", refresh=False)
    bar.close()
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue()
    assert lines[0] == "step 20/100 (20.0%), 2 steps/s, loss 1.5, about 40 s left"
    assert len(lines) == 3 and lines[-1].startswith("step 40/100 (40.0%)")


def test_importer_and_collector_progress_is_plain_lines_in_a_log_file(monkeypatch):
    # The importer and the collector use the same display as training (dmbn_jax/io/progress.bar).
    from dmbn_jax.io import progress

    out = io.StringIO()  # not a terminal
    monkeypatch.setattr(sys, "stderr", out)
    shown = progress.bar(4, desc="import", unit="episode")
    assert isinstance(shown, progress.LineProgress)
    for _ in range(4):
        shown.update(1)
    shown.close()
    assert "\r" not in out.getvalue()
    assert out.getvalue().splitlines()[-1].startswith("import: episode 4/4 (100.0%)")
    assert progress.bar(4, disable=True) is None


def test_train_summary_names_every_output(tmp_path):
    for d in ("checkpoints/10", "checkpoints/20", "best/20", "tensorboard"):
        (tmp_path / d).mkdir(parents=True)
    (tmp_path / "quickstart.png").write_bytes(b"")
    text = console.train_summary(tmp_path, {"loss": 1.25}, 12.34, tmp_path / "quickstart.png")
    lines = text.splitlines()
    assert lines[0] == "finished in 12.3 s at step 20, validation loss 1.25"
    assert lines[1] == f"outputs in {tmp_path}:"
    body = "\n".join(lines[2:])
    assert f"checkpoints  {tmp_path}/checkpoints (steps 10, 20)" in body
    assert f"best params  {tmp_path}/best (step 20)" in body
    assert f"{tmp_path}/quickstart.png" in body and f"{tmp_path}/metrics.jsonl" in body
    assert f"tensorboard --logdir {tmp_path}" in body


def _events(directory: pathlib.Path) -> list:
    """Every Event in a TensorBoard directory's files (TFRecord framing, tensorboardX protos)."""
    from tensorboardX.proto import event_pb2

    out = []
    for path in sorted(directory.glob("events.out.tfevents.*")):
        data, i = path.read_bytes(), 0
        while i < len(data):
            (n,) = struct.unpack("<Q", data[i : i + 8])
            out.append(event_pb2.Event.FromString(data[i + 12 : i + 12 + n]))
            i += 12 + n + 4
    return out


@pytest.fixture(scope="module")
def train_runs(tmp_path_factory):
    """experiments.train twice as a user runs it, output to pipes (a log file): 10 steps, then
    resumed to 20; quickstart figure on; mujoco unimportable (training on a dataset directory
    needs no simulator)."""
    from learnable_data import write_learnable_dataset

    root = tmp_path_factory.mktemp("train_cmd")
    data = write_learnable_dataset(root / "data", num_episodes=5, image_size=16, lengths=(8, 10))
    workdir = root / "run"
    base = [
        sys.executable, "-m", "experiments.train",
        f"--config=experiments/configs/tiny.py:{data}", f"--workdir={workdir}",
        "--config.train.progress=True", "--config.figure.enabled=True",
        f"--compilation_cache_dir={root / 'cache'}",
    ]  # fmt: skip
    runs = []
    for steps in (10, 20):
        runs.append(
            subprocess.run(
                [*base, f"--config.train.steps={steps}"],
                cwd=root,  # not the repository: the config path resolves from it anyway
                env=_env_without_simulator(root),
                capture_output=True,
                text=True,
                timeout=600,
            )
        )
    return workdir, runs


def test_train_says_what_it_did(train_runs):
    workdir, (first, second) = train_runs
    assert first.returncode == 0, first.stderr[-3000:]
    assert second.returncode == 0, second.stderr[-3000:]
    err = first.stderr
    assert "\r" not in err  # no tqdm carriage returns in a log file
    lines = err.splitlines()
    assert any(line.startswith("training on 1 device (cpu), mesh data=1") for line in lines)
    assert f"starting fresh in {workdir}" in lines
    assert "compiling the train step..." in lines
    assert any(line.startswith("the train step ready in ") for line in lines)
    assert any(line.startswith("step 10: validation loss ") for line in lines)
    assert any(line.startswith("step 10/10 (100.0%)") for line in lines)  # progress line
    assert not any("orbax" in line.lower() or line.startswith("I1") for line in lines)
    assert f"resumed from step 10 in {workdir}" in second.stderr.splitlines()
    out = second.stdout
    assert "finished in " in out and "at step 20, validation loss" in out
    for path in ("checkpoints (steps 10, 20)", "best (step", "quickstart.png", "metrics.jsonl"):
        assert f"{workdir}/{path}" in out, out
    assert f"tensorboard --logdir {workdir}" in out


def test_tensorboard_gets_config_figure_and_frames(train_runs):
    workdir, runs = train_runs
    assert all(r.returncode == 0 for r in runs)
    events = _events(workdir / "tensorboard")
    values = [(e.step, v) for e in events for v in e.summary.value]
    plugins = {v.metadata.plugin_data.plugin_name for _, v in values}
    assert {"hparams", "text"} <= plugins
    starts = [v for _, v in values if v.tag == "_hparams_/session_start_info"]
    assert len(starts) == 1  # the resumed run adds none
    scalars = [(step, v.tag) for step, v in values if v.WhichOneof("value") == "simple_value"]
    assert len(scalars) == len(set(scalars))  # every step once
    hparams = starts[0]
    from tensorboardX.proto.plugin_hparams_pb2 import HParamsPluginData

    start = HParamsPluginData.FromString(hparams.metadata.plugin_data.content).session_start_info
    assert start.hparams["train.learning_rate"].number_value == pytest.approx(3e-3)
    assert start.hparams["model.name"].string_value == "dmbn"
    config_text = next(v for _, v in values if v.tag.startswith("config"))
    assert "learning_rate" in config_text.tensor.string_val[0].decode()
    images = {(step, v.tag): v.image for step, v in values if v.WhichOneof("value") == "image"}
    for step in (0, 10, 20):  # every evaluation, the resumed run's too
        assert (step, "val/quickstart") in images and (step, "val/frames") in images
    strip = images[(10, "val/frames")]
    assert strip.height == 2 * 128 + 2  # 16 px frames enlarged 8x, predicted above true


def test_train_metrics_jsonl_has_both_runs(train_runs):
    workdir, _ = train_runs
    records = [json.loads(line) for line in (workdir / "metrics.jsonl").read_text().splitlines()]
    assert {r["step"] for r in records if r["split"] == "val"} == {0, 10, 20}
