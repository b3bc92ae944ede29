"""DatasetWriter: atomic episodes, refuse/replace existing data, exceptions, resume."""

import json

import numpy as np
import pytest

from dmbn_jax.data import (
    ChecksumError,
    DatasetError,
    DatasetWriter,
    IncompleteDatasetError,
    load_dataset,
    make_splits,
    synthetic_episode,
    write_synthetic_dataset,
)
from dmbn_jax.data import writer as writer_module


class Boom(RuntimeError):
    pass


def _episodes(n, seed=0, t0=3):
    rng = np.random.default_rng(seed)
    return [synthetic_episode(rng, t0 + i, (8, 8), ("push", "grasp")[i % 2]) for i in range(n)]


def _siblings(tmp_path):
    """Hidden staging/old directories left beside the datasets."""
    return sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("."))


def _assert_same(ds, episodes):
    assert ds.num_episodes == len(episodes)
    for i, ep in enumerate(episodes):
        for name, arr in ep.arrays.items():
            np.testing.assert_array_equal(ds.episode(i).arrays[name], arr)


def test_refuses_existing_dataset(tmp_path):
    old = write_synthetic_dataset(tmp_path / "ds", [3, 4], image_hw=(8, 8))
    before = (tmp_path / "ds/metadata.json").read_text()
    with pytest.raises(FileExistsError, match="overwrite=True"):
        DatasetWriter(tmp_path / "ds", source="new")
    assert (tmp_path / "ds/metadata.json").read_text() == before
    assert load_dataset(tmp_path / "ds").num_episodes == old.num_episodes


def test_refuses_to_overwrite_non_dataset(tmp_path):
    (tmp_path / "ds").mkdir()
    (tmp_path / "ds/notes.txt").write_text("precious")
    with pytest.raises(FileExistsError, match="not a dataset"):
        DatasetWriter(tmp_path / "ds", source="new", overwrite=True)
    assert (tmp_path / "ds/notes.txt").read_text() == "precious"
    (tmp_path / "file").write_text("x")
    with pytest.raises(FileExistsError, match="not a directory"):
        DatasetWriter(tmp_path / "file", source="new")


def test_empty_directory_is_fine(tmp_path):
    (tmp_path / "ds").mkdir()
    eps = _episodes(2)
    with DatasetWriter(tmp_path / "ds", source="t") as w:
        for ep in eps:
            w.add(ep)
    _assert_same(load_dataset(tmp_path / "ds"), eps)


def test_overwrite_replaces_only_when_complete(tmp_path):
    write_synthetic_dataset(tmp_path / "ds", [3, 4], image_hw=(8, 8))
    new = _episodes(3, seed=5)
    with DatasetWriter(tmp_path / "ds", source="new", overwrite=True) as w:
        for ep in new:
            w.add(ep)
        # until close, the old dataset is still the one at the path
        assert load_dataset(tmp_path / "ds").metadata["source"] == "synthetic"
        assert w.root != w.path and w.root.parent == tmp_path
    ds = load_dataset(tmp_path / "ds")
    assert ds.metadata["source"] == "new"
    _assert_same(ds, new)
    assert _siblings(tmp_path) == []


def test_overwrite_interrupted_keeps_old(tmp_path):
    old = write_synthetic_dataset(tmp_path / "ds", [3, 4], image_hw=(8, 8))
    old_joint = np.array(old.episode(1).arrays["joint"])
    with pytest.raises(Boom), DatasetWriter(tmp_path / "ds", source="new", overwrite=True) as w:
        for ep in _episodes(3, seed=5):
            w.add(ep)
        raise Boom
    ds = load_dataset(tmp_path / "ds")
    assert ds.metadata["source"] == "synthetic"
    np.testing.assert_array_equal(ds.episode(1).arrays["joint"], old_joint)
    assert _siblings(tmp_path) == []


def test_atomic_leaves_nothing_on_error(tmp_path):
    with pytest.raises(Boom), DatasetWriter(tmp_path / "ds", source="t", atomic=True) as w:
        w.add(_episodes(1)[0])
        assert not (tmp_path / "ds").exists()
        raise Boom
    assert not (tmp_path / "ds").exists()
    assert _siblings(tmp_path) == []
    with DatasetWriter(tmp_path / "ds", source="t", atomic=True) as w:
        w.add(_episodes(1)[0])
    assert load_dataset(tmp_path / "ds").num_episodes == 1


def test_failed_episode_write_is_invisible(tmp_path, monkeypatch):
    eps = _episodes(3)
    real = writer_module._npy_bytes
    calls = {"n": 0}

    def flaky(arr):
        calls["n"] += 1
        if calls["n"] == 6:  # second array of the second episode
            raise OSError("disk full")
        return real(arr)

    monkeypatch.setattr(writer_module, "_npy_bytes", flaky)
    with DatasetWriter(tmp_path / "ds", source="t") as w:
        w.add(eps[0])
        with pytest.raises(OSError, match="disk full"):
            w.add(eps[1])
        assert sorted(p.name for p in (tmp_path / "ds/episodes").iterdir()) == ["000000"]
        w.add(eps[1])
        w.add(eps[2])
    _assert_same(load_dataset(tmp_path / "ds"), eps)


def test_exception_before_any_episode_leaves_nothing(tmp_path):
    with pytest.raises(Boom), DatasetWriter(tmp_path / "a" / "ds", source="t"):
        raise Boom
    assert not (tmp_path / "a" / "ds").exists()
    with (
        pytest.raises(DatasetError, match="no episodes"),
        DatasetWriter(tmp_path / "b", source="t"),
    ):
        pass
    assert not (tmp_path / "b").exists()


def test_interrupted_collection_resumes(tmp_path):
    eps = _episodes(5)
    path = tmp_path / "ds"
    with pytest.raises(Boom), DatasetWriter(path, source="sim", seed=3, scene={"a": 1}) as w:
        for ep in eps[:2]:
            w.add(ep)
        raise Boom
    with pytest.raises(IncompleteDatasetError):
        load_dataset(path)
    assert not [p for p in (path / "episodes").iterdir() if p.name.startswith(".")]
    with DatasetWriter(path, source="sim", seed=3, scene={"a": 1}, resume=True) as w:
        assert w.num_existing == 2
        for ep in eps[w.num_existing :]:
            w.add(ep)
    ds = load_dataset(path)
    _assert_same(ds, eps)
    assert sorted(i for s in ds.splits.values() for i in s) == list(range(5))


def test_resume_after_kill(tmp_path):
    """A process killed mid-collection: no close(), a half-written episode left in .tmp-*."""
    eps = _episodes(4)
    path = tmp_path / "ds"
    w = DatasetWriter(path, source="sim")
    for ep in eps[:3]:
        w.add(ep)
    stale = path / "episodes" / ".tmp-000003-deadbeef"
    stale.mkdir()
    (stale / "image.npy").write_bytes(b"\x93NUMPY partial")
    del w  # killed: never closed
    with pytest.raises(IncompleteDatasetError):
        load_dataset(path)
    with DatasetWriter(path, source="sim", resume=True) as w:
        assert w.num_existing == 3
        assert not stale.exists()
        w.add(eps[3])
    _assert_same(load_dataset(path), eps)


def test_resume_detects_corrupt_episode(tmp_path):
    path = tmp_path / "ds"
    w = DatasetWriter(path, source="sim")
    for ep in _episodes(2):
        w.add(ep)
    del w  # killed: never closed
    f = path / "episodes/000001/joint.npy"
    data = bytearray(f.read_bytes())
    data[-1] ^= 1
    f.write_bytes(bytes(data))
    with pytest.raises(ChecksumError, match="000001"):
        DatasetWriter(path, source="sim", resume=True)


def test_resume_complete_dataset_appends(tmp_path):
    path = tmp_path / "ds"
    eps = _episodes(4)
    with DatasetWriter(path, source="sim") as w:
        for ep in eps[:2]:
            w.add(ep)
        w.set_splits({"train": [0], "test": [1]})
    meta_before = (path / "metadata.json").read_text()
    with DatasetWriter(path, source="sim", resume=True) as w:  # nothing added: unchanged
        assert w.num_existing == 2
    assert (path / "metadata.json").read_text() == meta_before
    with DatasetWriter(path, source="sim", resume=True) as w:
        for ep in eps[2:]:
            w.add(ep)
    ds = load_dataset(path)
    _assert_same(ds, eps)
    assert ds.metadata["split_recipe"]["seed"] == 0  # default splits redrawn over 4 episodes
    assert sorted(i for s in ds.splits.values() for i in s) == [0, 1, 2, 3]


def test_resume_reuses_split_recipe(tmp_path):
    path, eps = tmp_path / "ds", _episodes(6)
    fractions = {"train": 0.5, "test": 0.5}
    with DatasetWriter(path, source="sim") as w:
        for ep in eps[:4]:
            w.add(ep)
        w.set_splits(seed=11, fractions=fractions, stratify=False)
    with DatasetWriter(path, source="sim", resume=True) as w:
        for ep in eps[4:]:
            w.add(ep)
    ds = load_dataset(path)
    assert ds.metadata["split_recipe"] == {"seed": 11, "fractions": fractions, "stratify_by": None}
    assert ds.splits == make_splits(6, fractions, seed=11)


def test_resume_arguments(tmp_path):
    path = tmp_path / "ds"
    with DatasetWriter(path, source="sim", seed=1, resume=True) as w:  # missing path: fresh
        assert w.num_existing == 0
        w.add(_episodes(1)[0])
    with pytest.raises(ValueError, match="seed"):
        DatasetWriter(path, source="sim", seed=2, resume=True)
    with pytest.raises(ValueError, match="source"):
        DatasetWriter(path, source="other", seed=1, resume=True)
    with pytest.raises(ValueError, match="resume"):
        DatasetWriter(path, source="sim", resume=True, overwrite=True)
    with pytest.raises(ValueError, match="source"):
        DatasetWriter(tmp_path / "x", source="")
    assert load_dataset(path).num_episodes == 1


def test_metadata_written_atomically(tmp_path, monkeypatch):
    path = tmp_path / "ds"
    with DatasetWriter(path, source="sim") as w:
        w.add(_episodes(1)[0])
    before = (path / "metadata.json").read_text()

    def broken_dumps(*args, **kwargs):
        raise Boom

    monkeypatch.setattr(writer_module.json, "dumps", broken_dumps)
    with pytest.raises(Boom):
        writer_module.write_json_atomic(path / "metadata.json", {"x": 1})
    assert (path / "metadata.json").read_text() == before
    assert sorted(p.name for p in path.iterdir()) == ["episodes", "metadata.json"]
    assert json.loads(before)["complete"] is True
