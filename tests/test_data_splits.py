"""Splits: reproducible from a seed, stratified, validated, stored by the writer."""

import numpy as np
import pytest

from dmbn_jax.data import (
    DatasetWriter,
    IncompleteDatasetError,
    load_dataset,
    make_splits,
    synthetic_episode,
    validate_splits,
)

ACTIONS = ["push"] * 30 + ["grasp"] * 20
FRACTIONS = {"train": 0.8, "val": 0.1, "test": 0.1}


def test_same_seed_same_splits_and_partition():
    a = make_splits(50, FRACTIONS, seed=3, stratify_by=ACTIONS)
    b = make_splits(50, FRACTIONS, seed=3, stratify_by=ACTIONS)
    c = make_splits(50, FRACTIONS, seed=4, stratify_by=ACTIONS)
    assert a == b
    assert a != c
    assert sorted(i for s in a.values() for i in s) == list(range(50))
    assert all(s == sorted(s) for s in a.values())
    assert {k: len(v) for k, v in a.items()} == {"train": 40, "val": 5, "test": 5}


def test_stratified_keeps_action_mix():
    splits = make_splits(50, FRACTIONS, seed=0, stratify_by=ACTIONS)
    labels = np.array(ACTIONS)
    counts = {
        k: (np.sum(labels[v] == "push"), np.sum(labels[v] == "grasp")) for k, v in splits.items()
    }
    assert counts == {"train": (24, 16), "val": (3, 2), "test": (3, 2)}


def test_unstratified_and_rounding():
    splits = make_splits(7, {"train": 0.5, "test": 0.5}, seed=1)
    assert sorted(len(v) for v in splits.values()) == [3, 4]
    assert make_splits(0, {"train": 1.0}) == {"train": []}


@pytest.mark.parametrize(
    ("fractions", "match"),
    [
        ({"train": 0.8, "test": 0.1}, "sum to 1"),
        ({"train": 1.2, "test": -0.2}, r"in \[0, 1\]"),
        ({}, "at least one"),
    ],
)
def test_bad_fractions(fractions, match):
    with pytest.raises(ValueError, match=match):
        make_splits(10, fractions)


def test_stratify_length_mismatch():
    with pytest.raises(ValueError, match="3 labels for 4"):
        make_splits(4, {"train": 1.0}, stratify_by=["a", "b", "c"])


def test_validate_splits():
    assert validate_splits({"train": [2, 0], "test": [1]}, 3, "w") == {"train": [0, 2], "test": [1]}
    with pytest.raises(ValueError, match="repeats index 0"):
        validate_splits({"train": [0, 0]}, 3, "w")
    with pytest.raises(ValueError, match="shares with split 'train' index 1"):
        validate_splits({"train": [1], "test": [1]}, 3, "w")
    with pytest.raises(ValueError, match="outside"):
        validate_splits({"train": [3]}, 3, "w")
    with pytest.raises(ValueError, match="integer"):
        validate_splits({"train": [0.5]}, 3, "w")


def _write(path, n, **split_kwargs):
    rng = np.random.default_rng(0)
    with DatasetWriter(path, source="t") as w:
        for i in range(n):
            w.add(synthetic_episode(rng, 2, (4, 4), ACTIONS[i]))
        if split_kwargs:
            w.set_splits(**split_kwargs)
    return load_dataset(path)


def test_writer_stores_reproducible_splits(tmp_path):
    ds = _write(tmp_path / "a", 50, seed=9, fractions=FRACTIONS)
    expected = make_splits(50, FRACTIONS, seed=9, stratify_by=ACTIONS)
    assert ds.splits == expected
    recipe = ds.metadata["split_recipe"]
    assert recipe == {"seed": 9, "fractions": FRACTIONS, "stratify_by": "action"}
    # the recipe alone regenerates the splits
    labels = ds.actions if recipe["stratify_by"] else None
    assert make_splits(ds.num_episodes, recipe["fractions"], recipe["seed"], labels) == ds.splits
    np.testing.assert_array_equal(ds.split_indices("val"), expected["val"])
    default = _write(tmp_path / "b", 50)
    assert default.splits == make_splits(50, {"train": 0.8, "test": 0.2}, 0, ACTIONS)


def test_writer_explicit_splits(tmp_path):
    ds = _write(tmp_path / "a", 4, splits={"train": [0, 1], "val": [2], "test": [3]})
    assert ds.splits == {"train": [0, 1], "val": [2], "test": [3]}
    assert ds.metadata["split_recipe"] is None
    with pytest.raises(ValueError, match="outside"):
        _write(tmp_path / "b", 4, splits={"train": [0, 9]})
    # a fresh collection that cannot be finished is not left as a finished dataset
    with pytest.raises(IncompleteDatasetError):
        load_dataset(tmp_path / "b")
    with pytest.raises(ValueError, match="sum to 1"):
        _write(tmp_path / "c", 2, fractions={"train": 0.5})
