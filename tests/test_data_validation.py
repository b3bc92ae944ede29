"""Every kind of broken dataset, and every kind of bad Episode, gives a specific DatasetError."""

import json

import numpy as np
import pytest

from dmbn_jax.data import (
    ArrayFileError,
    ChecksumError,
    DatasetError,
    DatasetWriter,
    Episode,
    EpisodeError,
    IncompleteDatasetError,
    MissingFileError,
    SchemaError,
    load_dataset,
    synthetic_episode,
    write_synthetic_dataset,
)


@pytest.fixture
def ds_path(tmp_path):
    path = tmp_path / "ds"
    write_synthetic_dataset(path, lengths=[3, 5, 4], image_hw=(8, 8))
    return path


def _meta(path):
    return json.loads((path / "metadata.json").read_text())


def _edit_meta(path, fn):
    meta = _meta(path)
    fn(meta)
    (path / "metadata.json").write_text(json.dumps(meta))


def _load_fails(path, error, *words):
    with pytest.raises(error) as info:
        load_dataset(path)
    assert isinstance(info.value, DatasetError) and isinstance(info.value, ValueError)
    for word in words:
        assert word in str(info.value), (word, str(info.value))
    return info.value


def test_valid_dataset_loads(ds_path):
    assert load_dataset(ds_path).num_episodes == 3


def test_checksum_mismatch(ds_path):
    f = ds_path / "episodes/000001/image.npy"
    data = bytearray(f.read_bytes())
    data[-1] ^= 0xFF  # same size, same header: only the checksum can tell
    f.write_bytes(bytes(data))
    _load_fails(ds_path, ChecksumError, str(f), "sha256")
    assert load_dataset(ds_path, verify_checksums=False).num_episodes == 3


def test_truncated_file(ds_path):
    f = ds_path / "episodes/000002/joint.npy"
    f.write_bytes(f.read_bytes()[:-10])
    _load_fails(ds_path, ArrayFileError, str(f), "truncated")


def test_header_only_truncation(ds_path):
    f = ds_path / "episodes/000000/image.npy"
    f.write_bytes(f.read_bytes()[:20])
    _load_fails(ds_path, ArrayFileError, str(f), "truncated")


def test_trailing_bytes(ds_path):
    f = ds_path / "episodes/000000/object_pos.npy"
    f.write_bytes(f.read_bytes() + b"\0" * 12)
    _load_fails(ds_path, ArrayFileError, str(f), "bytes")


def test_wrong_dtype(ds_path):
    f = ds_path / "episodes/000001/joint.npy"
    np.save(f, np.load(f).astype(np.float64))
    _load_fails(ds_path, ArrayFileError, str(f), "dtype", "<f8", "<f4")


def test_wrong_shape(ds_path):
    f = ds_path / "episodes/000001/object_pos.npy"
    np.save(f, np.zeros((5, 4), np.float32))
    _load_fails(ds_path, ArrayFileError, str(f), "per-step shape [4]", "[3]")


def test_pickled_file(ds_path):
    # An object-dtype .npy (what np.save writes for pickled arrays), built from its header by
    # hand so the test itself never pickles: the reader must refuse it, not unpickle it.
    f = ds_path / "episodes/000000/joint.npy"
    with open(f, "wb") as out:
        header = {"descr": "|O", "fortran_order": False, "shape": (1,)}
        np.lib.format.write_array_header_1_0(out, header)
        out.write(b"\x80\x04N.")  # payload bytes; never interpreted
    _load_fails(ds_path, ArrayFileError, str(f), "unreadable")


def test_missing_file(ds_path):
    f = ds_path / "episodes/000002/ee_pose.npy"
    f.unlink()
    _load_fails(ds_path, MissingFileError, str(f), "missing")


def test_missing_episode_dir(ds_path):
    import shutil

    shutil.rmtree(ds_path / "episodes/000001")
    _load_fails(ds_path, MissingFileError, "000001", "episode directory is missing")


def test_missing_metadata(ds_path, tmp_path):
    (ds_path / "metadata.json").unlink()
    _load_fails(ds_path, MissingFileError, "metadata.json", "missing")
    _load_fails(tmp_path / "nowhere", MissingFileError, "does not exist")


def test_length_disagrees_with_arrays(ds_path):
    _edit_meta(ds_path, lambda m: m["episodes"][1].update(length=6))
    _load_fails(ds_path, ArrayFileError, "000001", "holds 5 steps, metadata says length 6")


def test_unknown_schema_version(ds_path):
    _edit_meta(ds_path, lambda m: m.update(schema_version=99))
    _load_fails(ds_path, SchemaError, "metadata.json", "unknown schema version 99")


def test_invalid_json(ds_path):
    (ds_path / "metadata.json").write_text("{not json")
    _load_fails(ds_path, SchemaError, "metadata.json", "not valid JSON")


@pytest.mark.parametrize(
    ("edit", "words"),
    [
        (lambda m: m.update(num_episodes=4), ["num_episodes is 4"]),
        (lambda m: m["modalities"]["joint"].update(shape=[6]), ["'joint'", "[T, 7]"]),
        (lambda m: m["modalities"]["image"].update(dtype="float32"), ["'image'", "uint8"]),
        (lambda m: m["modalities"].pop("joint"), ["required modality 'joint'"]),
        (lambda m: m["episodes"][0]["files"].pop("ee_pose"), ["episode 0", "'files'"]),
        (lambda m: m["episodes"][2].update(index=5), ["episode 2", "'index'"]),
        (lambda m: m["episodes"][0].update(dir="../x"), ["'dir'"]),
        (lambda m: m.update(splits={"train": [0, 1], "test": [1, 2]}), ["shares", "index 1"]),
        (lambda m: m.update(splits={"train": [0, 3]}), ["index 3 outside"]),
        (lambda m: m.update(format="other"), ["'format'"]),
    ],
)
def test_inconsistent_metadata(ds_path, edit, words):
    _edit_meta(ds_path, edit)
    _load_fails(ds_path, SchemaError, "metadata.json", *words)


def test_incomplete_dataset(ds_path):
    _edit_meta(ds_path, lambda m: m.update(complete=False))
    _load_fails(ds_path, IncompleteDatasetError, "incomplete", "resume=True")


def _good(t=4, hw=(8, 8)):
    return synthetic_episode(np.random.default_rng(0), t, hw)


def _replace(ep, **arrays):
    new = dict(ep.arrays)
    for k, v in arrays.items():
        if v is None:
            new.pop(k)
        else:
            new[k] = v
    return Episode(new, ep.action, ep.theta, ep.info)


BAD_EPISODES = {
    "image float": (lambda e: _replace(e, image=e.arrays["image"].astype(np.float32)), "uint8"),
    "image 4 channels": (
        lambda e: _replace(e, image=np.zeros((4, 8, 8, 4), np.uint8)),
        "'image' has per-step shape [8, 8, 4]",
    ),
    "image 3-d": (lambda e: _replace(e, image=np.zeros((4, 8, 8), np.uint8)), "'image'"),
    "joint 6": (lambda e: _replace(e, joint=np.zeros((4, 6), np.float32)), "[T, 7]"),
    "joint float64": (
        lambda e: _replace(e, joint=e.arrays["joint"].astype(np.float64)),
        "'joint' has dtype float64, expected float32",
    ),
    "joint missing": (lambda e: _replace(e, joint=None), "required modality 'joint'"),
    "T mismatch": (lambda e: _replace(e, ee_pose=np.zeros((5, 7), np.float32)), "disagree on T"),
    "nan": (lambda e: _replace(e, object_pos=np.full((4, 3), np.nan, np.float32)), "NaN"),
    "bad name": (lambda e: _replace(e, **{"Bad Name": np.zeros((4, 1), np.float32)}), "name"),
    "object dtype": (lambda e: _replace(e, extra=np.array([None] * 4)), "non-numeric"),
    "not an array": (lambda e: _replace(e, extra=[1, 2, 3, 4]), "numpy array"),
    "empty action": (lambda e: Episode(e.arrays, ""), "action"),
    "info not json": (lambda e: Episode(e.arrays, "push", None, {"x": object()}), "info"),
    "theta inf": (lambda e: Episode(e.arrays, "push", float("inf")), "theta"),
    "zero length": (
        lambda e: Episode({k: v[:0] for k, v in e.arrays.items()}, "push"),
        "T >= 1",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_EPISODES))
def test_add_rejects_bad_episode(tmp_path, case):
    make_bad, words = BAD_EPISODES[case]
    with DatasetWriter(tmp_path / "ds", source="t") as w:
        w.add(_good())
        with pytest.raises(EpisodeError, match="episode 1") as info:
            w.add(make_bad(_good()))
        assert words in str(info.value)
        assert w.num_episodes == 1
        assert sorted(p.name for p in (tmp_path / "ds/episodes").iterdir()) == ["000000"]
    assert load_dataset(tmp_path / "ds").num_episodes == 1


@pytest.mark.parametrize(
    ("second", "words"),
    [
        (lambda: _good(hw=(8, 9)), "'image' is {'shape': [8, 9, 3]"),
        (lambda: _replace(_good(), ee_pose=None), "modalities"),
        (lambda: _replace(_good(), extra=np.zeros((4, 2), np.float32)), "modalities"),
        (
            lambda: _replace(_good(), object_pos=np.zeros((4, 3), np.float64)),
            "'object_pos' is {'shape': [3], 'dtype': 'float64'}",
        ),
    ],
)
def test_add_rejects_inconsistent_episode(tmp_path, second, words):
    with DatasetWriter(tmp_path / "ds", source="t") as w:
        w.add(_good())
        with pytest.raises(EpisodeError) as info:
            w.add(second())
        assert words in str(info.value)
        w.add(_good(t=6))  # a consistent one is still accepted
    assert load_dataset(tmp_path / "ds").num_episodes == 2
