"""Write -> read round trip of the dataset format, and padded batches."""

import json

import numpy as np
import pytest

from dmbn_jax.data import (
    DatasetWriter,
    Episode,
    load_dataset,
    normalised_time,
    pad_episodes,
    synthetic_episode,
    write_synthetic_dataset,
)


def test_round_trip_arrays_and_metadata(tmp_path):
    rng = np.random.default_rng(0)
    episodes = [
        synthetic_episode(
            rng, 5, (16, 12), "push", theta=0.25, info={"demo": 3, "np": np.int64(2)}
        ),
        synthetic_episode(rng, 9, (16, 12), "grasp", theta=None, info={"demo": 4}),
        synthetic_episode(rng, 2, (16, 12), "grasp", theta=float("nan")),
    ]
    scene = {"table": [0.0, 1.5], "name": "test"}
    with DatasetWriter(tmp_path / "ds", source="unit test", seed=7, scene=scene) as w:
        assert w.num_existing == 0
        for ep in episodes:
            w.add(ep)
    ds = load_dataset(tmp_path / "ds")
    assert ds.num_episodes == len(ds) == 3
    np.testing.assert_array_equal(ds.lengths, [5, 9, 2])
    assert ds.lengths.dtype == np.int32
    assert ds.actions == ["push", "grasp", "grasp"]
    np.testing.assert_array_equal(np.isnan(ds.thetas), [False, True, True])
    assert ds.thetas[0] == np.float32(0.25)
    assert ds.metadata["source"] == "unit test"
    assert ds.metadata["seed"] == 7
    assert ds.metadata["scene"] == scene
    assert ds.metadata["schema_version"] == 1
    assert ds.modalities == {
        "image": {"shape": [16, 12, 3], "dtype": "uint8"},
        "joint": {"shape": [7], "dtype": "float32"},
        "ee_pose": {"shape": [7], "dtype": "float32"},
        "object_pos": {"shape": [3], "dtype": "float32"},
    }
    for i, ep in enumerate(episodes):
        got = ds.episode(i)
        assert got.action == ep.action
        assert set(got.arrays) == set(ep.arrays)
        for name, arr in ep.arrays.items():
            assert isinstance(got.arrays[name], np.memmap)
            assert got.arrays[name].dtype == arr.dtype
            np.testing.assert_array_equal(got.arrays[name], arr)
    assert ds.episode(0).info == {"demo": 3, "np": 2}  # numpy scalar stored as plain JSON
    assert ds.episode(0).theta == 0.25 and ds.episode(1).theta is None
    # metadata is strict JSON and arrays load without pickle
    meta = json.loads((tmp_path / "ds" / "metadata.json").read_text(), parse_constant=pytest.fail)
    assert meta["complete"] is True and meta["num_episodes"] == 3
    rec = meta["episodes"][1]
    assert rec["length"] == 9 and len(rec["files"]["image"]["sha256"]) == 64
    arr = np.load(tmp_path / "ds" / rec["dir"] / "joint.npy", allow_pickle=False, mmap_mode="r")
    np.testing.assert_array_equal(arr, episodes[1].arrays["joint"])
    with pytest.raises(IndexError):
        ds.episode(3)


def test_padded_batch_masks_and_time(tmp_path):
    ds = write_synthetic_dataset(tmp_path / "ds", lengths=[4, 7, 1, 5], image_hw=(8, 8))
    p = ds.padded()
    assert p.num_episodes == 4
    np.testing.assert_array_equal(p.lengths, [4, 7, 1, 5])
    np.testing.assert_array_equal(p.indices, [0, 1, 2, 3])
    assert p.arrays["image"].shape == (4, 7, 8, 8, 3) and p.arrays["image"].dtype == np.uint8
    assert p.arrays["joint"].shape == (4, 7, 7) and p.arrays["joint"].dtype == np.float32
    assert p.mask.dtype == bool and p.t.dtype == np.float32
    np.testing.assert_array_equal(p.mask.sum(axis=1), [4, 7, 1, 5])
    for j, length in enumerate([4, 7, 1, 5]):
        ep = ds.episode(j)
        assert p.mask[j, :length].all() and not p.mask[j, length:].any()
        np.testing.assert_allclose(p.t[j, :length], np.linspace(0, 1, length), atol=1e-7)
        assert (p.t[j, length:] == 0).all()
        for name in ds.modalities:
            np.testing.assert_array_equal(p.arrays[name][j, :length], ep.arrays[name])
            assert not p.arrays[name][j, length:].any()  # zero padding
    assert p.t[1, -1] == 1.0 and p.t[2, 0] == 0.0
    assert p.actions == ds.actions
    np.testing.assert_array_equal(p.thetas, ds.thetas)


def test_padded_selection(tmp_path):
    ds = write_synthetic_dataset(tmp_path / "ds", lengths=[3, 4, 5, 6, 7], image_hw=(8, 8))
    ds.metadata["splits"] = {"train": [1, 3], "test": [0, 2, 4]}  # pin for the assertions
    p = ds.padded("train", names=["joint"])
    assert list(p.arrays) == ["joint"] and p.arrays["joint"].shape == (2, 6, 7)
    np.testing.assert_array_equal(p.indices, [1, 3])
    np.testing.assert_array_equal(ds.split_indices("test"), [0, 2, 4])
    q = ds.padded(indices=[4, 0])
    np.testing.assert_array_equal(q.indices, [4, 0])
    np.testing.assert_array_equal(q.lengths, [7, 3])
    with pytest.raises(ValueError, match="split or indices"):
        ds.padded("train", indices=[0])
    with pytest.raises(KeyError, match="no split 'val'"):
        ds.padded("val")
    with pytest.raises(KeyError, match="unknown modalities"):
        ds.padded(names=["depth"])


def test_pad_episodes_direct():
    rng = np.random.default_rng(1)
    eps = [synthetic_episode(rng, t, (4, 4)) for t in (2, 3)]
    p = pad_episodes(eps, ["object_pos"])
    assert p.arrays["object_pos"].shape == (2, 3, 3)
    np.testing.assert_array_equal(normalised_time(1), [0.0])
    np.testing.assert_allclose(normalised_time(3), [0, 0.5, 1])
    with pytest.raises(ValueError):
        pad_episodes([])
    bare = Episode({"image": eps[0].arrays["image"], "joint": eps[0].arrays["joint"]}, "push")
    with pytest.raises(KeyError, match="object_pos"):
        pad_episodes([eps[0], bare], ["object_pos"])
