"""Workdir locks and leftovers of killed writers: real second processes (subprocesses), the
importer's and the results folder's locks, a kill -9 mid-import, an interrupted swap."""

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from test_import_reference import SPLITS, make_tree

from dmbn_jax.analysis.results import ResultsDir
from dmbn_jax.data import DatasetWriter, load_dataset, synthetic_episode
from dmbn_jax.data.reference_import import import_reference
from dmbn_jax.io import locks
from dmbn_jax.io.atomic import clean_leftovers, sibling

REPO = pathlib.Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO)}

HOLDER = """
import sys
from dmbn_jax.io import locks
with locks.locked(sys.argv[1], sys.argv[2]):
    print("held", flush=True)
    sys.stdin.read()  # until the test closes our stdin
"""


def hold(path, what="workdir") -> subprocess.Popen:
    """A second process holding the lock of ``path`` until its stdin is closed."""
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(path), what],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env=ENV,
        cwd=REPO,
    )
    assert proc.stdout.readline().strip() == "held"
    return proc


def let_go(proc: subprocess.Popen) -> None:
    proc.stdin.close()
    assert proc.wait(timeout=30) == 0


def test_second_process_fails_at_once_naming_the_pid(tmp_path):
    work = tmp_path / "run"
    holder = hold(work)
    try:
        start = time.perf_counter()
        with pytest.raises(locks.WorkdirInUseError, match=f"workdir {work} is in use by pid "):
            locks.acquire(work)
        assert time.perf_counter() - start < 1.0  # at once, no waiting
        with pytest.raises(locks.WorkdirInUseError, match=f"pid {holder.pid}"):
            locks.acquire(work)
    finally:
        let_go(holder)
    with locks.locked(work):  # free again once the holder is done
        assert locks.is_locked_here(work)
    assert not locks.is_locked_here(work)
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # the lock file goes with the lock


def test_a_killed_holder_releases_the_lock(tmp_path):
    holder = hold(tmp_path / "run")
    holder.send_signal(signal.SIGKILL)
    holder.wait(timeout=30)
    assert locks.lock_file(tmp_path / "run").exists()  # left behind by kill -9: harmless
    with locks.locked(tmp_path / "run"):
        pass
    assert not locks.lock_file(tmp_path / "run").exists()


def test_a_second_acquire_in_one_process_is_an_error(tmp_path):
    with locks.locked(tmp_path / "w"):
        with pytest.raises(locks.WorkdirInUseError, match="already locked by this process"):
            locks.acquire(tmp_path / "w")
        with pytest.raises(locks.WorkdirInUseError, match="already locked by this process"):
            locks.acquire(tmp_path / "x" / ".." / "w")  # the same directory, spelled otherwise
        assert locks.is_locked_here(tmp_path / "w")  # a refused acquire releases nothing
    assert not locks.is_locked_here(tmp_path / "w")
    with locks.locked(tmp_path / "w", enabled=False):  # e.g. process 1 of a multi-host run
        assert not locks.is_locked_here(tmp_path / "w")


def test_an_unwritable_place_is_a_clear_os_error():
    with pytest.raises(OSError, match="cannot lock workdir /sys/dmbn_lock_test/run"):
        locks.acquire("/sys/dmbn_lock_test/run")


def _import_cmd(src, out):
    return [sys.executable, "-m", "experiments.import_reference", f"--src={src}", f"--out={out}"]


def test_two_imports_to_one_out_never_replace_each_other(tmp_path):
    src = tmp_path / "data2020"
    make_tree(src, demos=(0, 40, 45))
    out = tmp_path / "out"
    holder = hold(out, "dataset")
    try:  # the importer takes the lock before any work
        run = subprocess.run(
            _import_cmd(src, out), capture_output=True, text=True, env=ENV, cwd=REPO
        )
    finally:
        let_go(holder)
    assert run.returncode == 2, run.stderr
    assert run.stderr.strip().splitlines() == [
        f"error: dataset {out} is in use by pid {holder.pid} (lock {locks.lock_file(out)}); "
        "wait for it to finish or use another directory"
    ]
    assert not out.exists()
    # Two at once: one imports, the other fails (in use, or already there); none replaces.
    procs = [
        subprocess.Popen(
            _import_cmd(src, out), stderr=subprocess.PIPE, text=True, env=ENV, cwd=REPO
        )
        for _ in range(2)
    ]
    results = [(p.wait(timeout=300), p.stderr.read()) for p in procs]
    assert sorted(rc for rc, _ in results) == [0, 2], results
    failed = next(err for rc, err in results if rc == 2)
    assert "in use by pid" in failed or "already exists" in failed, failed
    assert load_dataset(out).num_episodes == 6
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data2020", "out"]


KILLED_IMPORT = """
import os, signal, sys
from dmbn_jax.data import reference_import as ri
build = ri.build_episode
def build_then_die(plan, pool):
    if plan.demo == 1:
        os.kill(os.getpid(), signal.SIGKILL)  # kill -9 mid-import
    return build(plan, pool)
ri.build_episode = build_then_die
splits = {"train": [0, 1], "test": [2]}
ri.import_reference(sys.argv[1], sys.argv[2], progress=False, split_demos=splits)
"""


def test_staging_of_a_killed_import_is_removed_by_the_next(tree_src, tmp_path, caplog):
    out = tmp_path / "out"
    run = subprocess.run(
        [sys.executable, "-c", KILLED_IMPORT, str(tree_src), str(out)], env=ENV, cwd=REPO
    )
    assert run.returncode == -signal.SIGKILL
    staging = [p for p in tmp_path.iterdir() if p.name.startswith(".out.tmp-")]
    assert len(staging) == 1 and (staging[0] / "episodes" / "000000").is_dir()
    assert not out.exists()
    with caplog.at_level("WARNING"):
        ds = import_reference(tree_src, out, progress=False, split_demos=SPLITS)
    assert ds.num_episodes == 6
    assert f"removed {staging[0]}, left by an interrupted write of dataset {out}" in caplog.text
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data2020", "out"]


@pytest.fixture
def tree_src(tmp_path):
    src = tmp_path / "data2020"
    make_tree(src)
    return src


def _episode(seed=0):
    return synthetic_episode(np.random.default_rng(seed), 4, (8, 8), "push")


def test_interrupted_swap_puts_the_old_dataset_back(tmp_path, caplog):
    path = tmp_path / "ds"
    with DatasetWriter(path, source="old") as w:
        w.add(_episode())
    old = sibling(path, "old")
    os.rename(path, old)  # killed between moving the old dataset aside and the new one in
    staging = sibling(path, "tmp")
    staging.mkdir()
    with caplog.at_level("WARNING"):
        messages = clean_leftovers(path, "dataset")
    assert load_dataset(path).metadata["source"] == "old"
    assert not old.exists() and not staging.exists()
    assert any(f"restored {path}" in m for m in messages) and "restored" in caplog.text


def test_writer_never_replaces_a_dataset_that_appeared_without_overwrite(tmp_path):
    path = tmp_path / "ds"
    writer = DatasetWriter(path, source="mine", atomic=True)
    writer.add(_episode(1))
    path.mkdir()
    (path / "metadata.json").write_text(json.dumps({"someone": "else"}))
    with pytest.raises(FileExistsError, match="appeared while writing; the finished dataset is"):
        writer.close()
    assert json.loads((path / "metadata.json").read_text()) == {"someone": "else"}
    assert not locks.is_locked_here(path)


def test_import_to_a_file_says_so(tree_src, tmp_path):
    (tmp_path / "out").write_text("a file")
    with pytest.raises(FileExistsError, match="is a file, not a dataset directory"):
        import_reference(tree_src, tmp_path / "out", progress=False, split_demos=SPLITS)


def test_results_folder_is_locked_and_leftovers_tidied(tmp_path, caplog):
    (tmp_path / "results").mkdir()
    stale = tmp_path / "results" / ".long_term.tmp-deadbeef"
    stale.mkdir()
    holder = hold(tmp_path / "results" / "long_term", "results folder")
    try:
        with pytest.raises(locks.WorkdirInUseError, match="results folder .* is in use by pid"):
            ResultsDir(tmp_path, "long_term")
    finally:
        let_go(holder)
    with caplog.at_level("WARNING"), ResultsDir(tmp_path, "long_term") as out:
        out.write_text("a.md", "x")
    assert not stale.exists() and "removed" in caplog.text
    assert sorted(p.name for p in (tmp_path / "results").iterdir()) == ["long_term"]


def test_collection_refuses_a_workdir_in_use(tmp_path):
    from envs import collect  # isort: skip (picks the GL backend before mujoco is imported)
    from experiments.configs.collect import get_config

    config = get_config()
    config.num_episodes, config.image_size, config.physics = 2, 64, "c"
    holder = hold(tmp_path / "col")
    try:
        with pytest.raises(locks.WorkdirInUseError, match="in use by pid"):
            collect.collect_dataset(config, tmp_path / "col", progress=False)
    finally:
        let_go(holder)
    assert not (tmp_path / "col").exists()  # refused before any work
