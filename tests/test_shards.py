"""Studies in shards (dmbn_jax/io/shards.py): a shard's result is written once it finished, a
rerun skips it, a merge names what is missing, another study's files are refused, and results
come back as they were written (non-finite floats included)."""

from __future__ import annotations

import math

import pytest

from dmbn_jax.io import shards
from dmbn_jax.io.shards import Shard

STUDY = [Shard(f"run-{i}", {"seed": i, "config": "abc"}) for i in range(5)]


def test_parts_cover_the_study_once():
    dealt = [s for i in range(3) for s in shards.part(STUDY, i, 3)]
    assert sorted(s.name for s in dealt) == sorted(s.name for s in STUDY)
    assert shards.parse_part("2/3") == (2, 3)
    for bad in ("3/3", "1", "a/b", "0/0", "-1/2"):
        with pytest.raises(ValueError, match="--shard"):
            shards.parse_part(bad)
    with pytest.raises(ValueError, match="shard name"):
        Shard("a/b", {})


def test_run_skip_merge_and_missing(tmp_path):
    calls = []

    def work(shard):
        calls.append(shard.name)
        return {"value": shard.spec["seed"] * 0.5, "nan": math.nan, "inf": [math.inf, 1]}

    status = shards.run_shards(tmp_path, shards.part(STUDY, 0, 2), work, log=lambda m: None)
    assert status == {"run-0": "done", "run-2": "done", "run-4": "done"}
    found, missing = shards.read_shards(tmp_path, STUDY)
    assert sorted(found) == ["run-0", "run-2", "run-4"] and missing == ["run-1", "run-3"]
    r = found["run-2"]["result"]
    assert r["value"] == 1.0 and math.isnan(r["nan"]) and r["inf"] == [math.inf, 1]
    # a rerun of every shard runs only the missing ones
    calls.clear()
    status = shards.run_shards(tmp_path, STUDY, work, log=lambda m: None)
    assert calls == ["run-1", "run-3"]
    assert status["run-0"] == "skipped (finished)"
    assert shards.read_shards(tmp_path, STUDY)[1] == []
    # no temp files left beside the results
    assert sorted(p.name for p in (tmp_path / shards.SHARDS_DIR).iterdir()) == [
        f"run-{i}.json" for i in range(5)
    ]


def test_a_failed_shard_leaves_nothing_and_another_studys_file_is_refused(tmp_path):
    def boom(shard):
        raise RuntimeError("killed")

    with pytest.raises(RuntimeError):
        shards.run_shards(tmp_path, STUDY[:1], boom, log=lambda m: None)
    assert shards.read_shards(tmp_path, STUDY[:1]) == ({}, ["run-0"])
    assert list((tmp_path / shards.SHARDS_DIR).glob("*.json")) == []
    shards.run_shards(tmp_path, STUDY[:1], lambda s: {"ok": 1}, log=lambda m: None)
    other = [Shard("run-0", {"seed": 0, "config": "xyz"})]
    with pytest.raises(ValueError, match="another study"):
        shards.read_shards(tmp_path, other)
    with pytest.raises(ValueError, match="repeated"):
        shards.run_shards(tmp_path, STUDY[:1] * 2, lambda s: {}, log=lambda m: None)


def test_packed_arrays_come_back_exactly_and_the_fingerprint_follows_its_parts():
    import numpy as np

    a = np.random.default_rng(0).random((3, 4, 2)).astype(np.float32)
    packed = shards.decode(shards.encode(shards.pack_array(a)))
    back = shards.unpack_array(packed)
    assert back.dtype == a.dtype and back.shape == a.shape and back.tobytes() == a.tobytes()
    key = shards.fingerprint({"a": 1, "b": [2, 3]})
    assert key == shards.fingerprint({"b": [2, 3], "a": 1})  # key order does not matter
    assert key != shards.fingerprint({"a": 1, "b": [2, 4]}) and len(key) == 12
