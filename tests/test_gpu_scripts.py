"""The one-call GPU scripts refuse bad input before any work (their full runs are the lead's GPU
calls; the commands they chain are tested in test_mirror_commands.py / test_experiments.py)."""

import os
import pathlib
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _run(script: str, *args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["bash", str(ROOT / "benchmarks" / script), *args],
        cwd=ROOT, capture_output=True, text=True, timeout=60, check=False,
        env=None if env is None else {**os.environ, **env},
    )  # fmt: skip


@pytest.mark.parametrize(
    "script, args, message",
    [
        ("gpu_mirror.sh", (), "usage"),
        ("gpu_quality.sh", ("only-one",), "usage"),
        ("gpu_quality.sh", ("/nonexistent/data2020", "out"), "does not exist"),
    ],
)
def test_refuses_bad_arguments(script, args, message):
    result = _run(script, *args)
    assert result.returncode == 2
    assert message in result.stderr


def test_mirror_script_refuses_an_existing_report(tmp_path):
    (tmp_path / "gpu_mirror.md").write_text("an earlier report\n")
    result = _run("gpu_mirror.sh", str(tmp_path), "tiny")
    assert result.returncode == 2 and "exists" in result.stderr
    assert (tmp_path / "gpu_mirror.md").read_text() == "an earlier report\n"


@pytest.mark.parametrize("procs", ["0", "two", "-1"])
def test_mirror_script_refuses_a_bad_process_count(tmp_path, procs):
    result = _run("gpu_mirror.sh", str(tmp_path / "r"), "tiny", env={"DMBN_MIRROR_PROCS": procs})
    assert result.returncode == 2 and "DMBN_MIRROR_PROCS" in result.stderr
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize(
    "args, env, message",
    [
        (("only-one",), {}, "usage"),
        (("/nonexistent/data2020", "out", "tiny", "0", "2"), {}, "does not exist"),
        ((".", "out", "tiny", "2", "2"), {}, "<call> must be"),
        ((".", "out", "tiny", "0", "2"), {"DMBN_SWEEP_PROCS": "two"}, "DMBN_SWEEP_PROCS"),
        ((".", "out", "tiny", "0", "1"), {"DMBN_SWEEP": "mirror"}, "DMBN_SWEEP must be"),
    ],
)
def test_sweep_shards_script_refuses_bad_arguments(tmp_path, args, env, message):
    args = tuple(str(tmp_path / a) if a == "out" else a for a in args)
    result = _run("gpu_sweep_shards.sh", *args, env=env)
    assert result.returncode == 2 and message in result.stderr
    assert not (tmp_path / "out").exists()
