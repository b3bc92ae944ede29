"""Any multi-run study in independent pieces: a study is a list of shards (a name and a JSON-able
spec each); a shard runs anywhere (a SLURM array task, one short GPU call, a CPU process) and
leaves one small JSON file, ``<root>/shards/<name>.json``; a merge reads whatever shard files
exist and names the missing ones.

- A shard file is written atomically (atomic.py) and only when the shard finished, so a killed
  shard leaves nothing (a rerun does it again) and a finished one is skipped by a rerun.
- Each shard file holds {name, spec, result, seconds, host}; a file whose spec differs from the
  study's (another config in the same root) is refused, never silently merged.
- While a shard runs its file's lock is held (locks.py): two processes given overlapping parts
  never run one shard twice; the second skips it.
- Results may hold non-finite floats: they are stored as the strings 'nan', 'inf', '-inf'
  inside {"__float__": ...} and read back as floats, so a merged table equals the one made in
  one process.
"""

from __future__ import annotations

import base64
import contextlib
import dataclasses
import hashlib
import json
import math
import os
import pathlib
import socket
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from dmbn_jax.io import locks
from dmbn_jax.io.atomic import write_json_atomic

SHARDS_DIR = "shards"
_FLOAT = "__float__"


@dataclasses.dataclass(frozen=True)
class Shard:
    """One independent piece of a study: name (a file name: letters, digits, '_', '-', '.')
    and spec (JSON-able: what the shard runs)."""

    name: str
    spec: Mapping[str, Any]

    def __post_init__(self):
        ok = self.name and all(c.isalnum() or c in "_-." for c in self.name)
        if not ok or self.name.startswith("."):
            raise ValueError(f"a shard name must be letters, digits, '_-.': {self.name!r}")


def fingerprint(parts: Mapping[str, Any]) -> str:
    """A short hash of what a study's shard results depend on (put in every shard's spec, so
    that shard files of another config are refused)."""
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def pack_array(array: np.ndarray) -> dict:
    """A numpy array as JSON, exactly: {"dtype", "shape", "base64"} of its bytes."""
    a = np.ascontiguousarray(array)
    raw = base64.b64encode(a.tobytes()).decode("ascii")
    return {"dtype": a.dtype.str, "shape": list(a.shape), "base64": raw}


def unpack_array(packed: Mapping[str, Any]) -> np.ndarray:
    raw = base64.b64decode(packed["base64"])
    return np.frombuffer(raw, np.dtype(packed["dtype"])).reshape(packed["shape"]).copy()


def parse_part(text: str) -> tuple[int, int]:
    """'i/n' -> (i, n) with 0 <= i < n; ValueError naming the flag otherwise."""
    try:
        index, count = (int(p) for p in str(text).split("/"))
    except ValueError:
        raise ValueError(f"--shard must be i/n (e.g. 0/4), got {text!r}") from None
    if count < 1 or not 0 <= index < count:
        raise ValueError(f"--shard must be i/n with 0 <= i < n, got {text!r}")
    return index, count


def part(shards: Sequence[Shard], index: int, count: int) -> list[Shard]:
    """The index-th of count parts: every count-th shard from the index-th."""
    return list(shards[index::count])


def check_unique(shards: Sequence[Shard]) -> None:
    names = [s.name for s in shards]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ValueError(f"repeated shard names {repeated}")


def shard_file(root: str | os.PathLike, name: str) -> pathlib.Path:
    return pathlib.Path(root) / SHARDS_DIR / f"{name}.json"


def encode(obj: Any) -> Any:
    """obj with non-finite floats as {"__float__": 'nan' | 'inf' | '-inf'} (strict JSON)."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return {_FLOAT: repr(obj)}
    if isinstance(obj, Mapping):
        return {str(k): encode(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [encode(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item):  # numpy scalars
        return encode(obj.item())
    return obj


def decode(obj: Any) -> Any:
    if isinstance(obj, dict):
        if set(obj) == {_FLOAT}:
            return float(obj[_FLOAT])
        return {k: decode(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [decode(v) for v in obj]
    return obj


def read_shard(root: str | os.PathLike, shard: Shard) -> dict | None:
    """The finished shard's file contents (result decoded), or None if it has not finished.
    ValueError if the file is another study's (its spec differs) or unreadable."""
    path = shard_file(root, shard.name)
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"shard file {path} cannot be read: {err}") from None
    if data.get("spec") != encode(dict(shard.spec)):
        raise ValueError(
            f"shard file {path} is of another study: its spec {data.get('spec')} != "
            f"{dict(shard.spec)}; use another directory"
        )
    data["result"] = decode(data["result"])
    return data


def run_shards(
    root: str | os.PathLike,
    shards: Sequence[Shard],
    work: Callable[[Shard], Mapping[str, Any]],
    log: Callable[[str], None] = print,
) -> dict[str, str]:
    """Run every shard not finished yet under ``root``: work(shard) -> a JSON-able result,
    written to its shard file. Returns name -> 'done' | 'skipped (finished)' | 'skipped (in
    use by another process)'."""
    check_unique(shards)
    (pathlib.Path(root) / SHARDS_DIR).mkdir(parents=True, exist_ok=True)
    status = {}
    for shard in shards:
        if read_shard(root, shard) is not None:
            status[shard.name] = "skipped (finished)"
            log(f"shard {shard.name}: finished before, skipped")
            continue
        path = shard_file(root, shard.name)
        with contextlib.ExitStack() as held:
            try:  # only the shard's own lock: a busy workdir inside `work` is an error
                held.enter_context(locks.locked(path, "shard"))
            except locks.WorkdirInUseError:
                status[shard.name] = "skipped (in use by another process)"
                log(f"shard {shard.name}: another process runs it, skipped")
                continue
            if read_shard(root, shard) is not None:  # finished while we looked
                status[shard.name] = "skipped (finished)"
                continue
            start = time.perf_counter()
            result = work(shard)
            seconds = time.perf_counter() - start
            payload = {
                "name": shard.name,
                "spec": dict(shard.spec),
                "result": result,
                "seconds": seconds,
                "host": socket.gethostname(),
            }
            write_json_atomic(path, encode(payload))
        status[shard.name] = "done"
        log(f"shard {shard.name}: done in {seconds:.0f} s -> {path}")
    return status


def read_shards(
    root: str | os.PathLike, shards: Sequence[Shard]
) -> tuple[dict[str, dict], list[str]]:
    """(name -> finished shard's file contents, names of the shards not finished), in the
    study's order."""
    check_unique(shards)
    found, missing = {}, []
    for shard in shards:
        data = read_shard(root, shard)
        if data is None:
            missing.append(shard.name)
        else:
            found[shard.name] = data
    return found, missing
