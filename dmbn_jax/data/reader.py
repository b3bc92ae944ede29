"""Loading and validating a dataset directory (see schema.py for the layout)."""

from __future__ import annotations

import json
import os
import pathlib
import re
from collections.abc import Sequence
from typing import Any

import numpy as np

from dmbn_jax.data.padding import PaddedData, pad_episodes
from dmbn_jax.data.schema import (
    FORMAT_NAME,
    METADATA_FILE,
    SCHEMA_VERSION,
    ArrayFileError,
    ChecksumError,
    Episode,
    IncompleteDatasetError,
    MissingFileError,
    SchemaError,
    validate_modalities,
)
from dmbn_jax.data.splits import validate_splits
from dmbn_jax.io.checksums import sha256_file

_SHA_RE = re.compile(r"^[0-9a-f]{64}$")
_FILE_RE = re.compile(r"^[A-Za-z0-9_.-]+\.npy$")


def read_metadata(path: str | os.PathLike, allow_incomplete: bool = False) -> dict[str, Any]:
    """Parse <path>/metadata.json and check its structure (not the episodes' files).

    An interrupted collection's metadata ('complete': false) raises IncompleteDatasetError,
    unless allow_incomplete, in which case only its header (source, seed, scene) is checked.
    """
    root = pathlib.Path(path)
    if not root.is_dir():
        raise MissingFileError(f"{root}: dataset directory does not exist")
    meta_path = root / METADATA_FILE
    if not meta_path.is_file():
        raise MissingFileError(f"{meta_path}: metadata file is missing")
    try:
        meta = json.loads(meta_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise SchemaError(f"{meta_path}: not valid JSON ({err})") from err
    if not isinstance(meta, dict):
        raise SchemaError(f"{meta_path}: top level must be a JSON object")
    if meta.get("format") != FORMAT_NAME:
        raise SchemaError(
            f"{meta_path}: 'format' is {meta.get('format')!r}, expected {FORMAT_NAME!r}"
        )
    version = meta.get("schema_version")
    if version != SCHEMA_VERSION:
        raise SchemaError(
            f"{meta_path}: unknown schema version {version!r} (this code reads {SCHEMA_VERSION})"
        )
    if not isinstance(meta.get("source"), str):
        raise SchemaError(f"{meta_path}: 'source' must be a string")
    if meta.get("seed") is not None and not isinstance(meta["seed"], int):
        raise SchemaError(f"{meta_path}: 'seed' must be an integer or null")
    if meta.get("scene") is not None and not isinstance(meta["scene"], dict):
        raise SchemaError(f"{meta_path}: 'scene' must be an object or null")
    if meta.get("complete") is not True:
        if allow_incomplete:
            return meta
        raise IncompleteDatasetError(
            f"{meta_path}: dataset is incomplete (collection interrupted); reopen it with "
            "DatasetWriter(..., resume=True) to finish it"
        )
    for key, kind in [("modalities", dict), ("episodes", list), ("splits", dict)]:
        if not isinstance(meta.get(key), kind):
            raise SchemaError(f"{meta_path}: '{key}' must be a {kind.__name__}")
    validate_modalities(meta["modalities"], str(meta_path))
    for i, entry in enumerate(meta["episodes"]):
        check_entry(entry, i, meta["modalities"], f"{meta_path}: episode {i}")
    if meta.get("num_episodes") != len(meta["episodes"]):
        raise SchemaError(
            f"{meta_path}: num_episodes is {meta.get('num_episodes')!r} but "
            f"{len(meta['episodes'])} episodes are listed"
        )
    try:
        meta["splits"] = validate_splits(meta["splits"], len(meta["episodes"]), str(meta_path))
    except ValueError as err:
        raise SchemaError(str(err)) from err
    return meta


def check_entry(entry: Any, index: int, modalities: dict, where: str) -> None:
    """Structure of one episode record (metadata.json entry or episode.json)."""
    if not isinstance(entry, dict):
        raise SchemaError(f"{where}: record must be an object")
    if entry.get("index") != index:
        raise SchemaError(f"{where}: 'index' is {entry.get('index')!r}, expected {index}")
    rel = entry.get("dir")
    if not isinstance(rel, str) or pathlib.PurePosixPath(rel).is_absolute() or ".." in rel:
        raise SchemaError(f"{where}: 'dir' must be a relative path inside the dataset, got {rel!r}")
    length = entry.get("length")
    if not isinstance(length, int) or isinstance(length, bool) or length < 1:
        raise SchemaError(f"{where}: 'length' must be a positive integer, got {length!r}")
    if not isinstance(entry.get("action"), str) or not entry["action"]:
        raise SchemaError(f"{where}: 'action' must be a non-empty string")
    theta = entry.get("theta")
    if theta is not None and (isinstance(theta, bool) or not isinstance(theta, int | float)):
        raise SchemaError(f"{where}: 'theta' must be a number or null, got {theta!r}")
    if not isinstance(entry.get("info"), dict):
        raise SchemaError(f"{where}: 'info' must be an object")
    files = entry.get("files")
    if not isinstance(files, dict) or set(files) != set(modalities):
        got = sorted(files) if isinstance(files, dict) else files
        raise SchemaError(f"{where}: 'files' must list exactly {sorted(modalities)}, got {got}")
    for name, rec in files.items():
        ok = (
            isinstance(rec, dict)
            and isinstance(rec.get("path"), str)
            and _FILE_RE.match(rec["path"])
            and isinstance(rec.get("sha256"), str)
            and _SHA_RE.match(rec["sha256"])
            and isinstance(rec.get("bytes"), int)
        )
        if not ok:
            raise SchemaError(f"{where}: file record of '{name}' needs path (*.npy), sha256, bytes")


def open_array(path: pathlib.Path, spec: dict[str, Any], length: int) -> np.ndarray:
    """Memory-map one .npy file and check it is [length, *spec.shape] of spec.dtype, no more."""
    if not path.is_file():
        raise MissingFileError(f"{path}: array file is missing")
    try:
        arr = np.load(path, mmap_mode="r", allow_pickle=False)
    except (ValueError, OSError, EOFError) as err:
        raise ArrayFileError(f"{path}: unreadable or truncated .npy file ({err})") from err
    if not isinstance(arr, np.memmap):
        raise ArrayFileError(f"{path}: not a single .npy array")
    size = path.stat().st_size
    if arr.offset + arr.nbytes != size:
        raise ArrayFileError(
            f"{path}: file has {size} bytes, header promises {arr.offset + arr.nbytes}"
        )
    want_dtype = np.dtype(spec["dtype"])
    if arr.dtype != want_dtype:
        raise ArrayFileError(f"{path}: dtype {arr.dtype.str}, expected {want_dtype.str}")
    if tuple(arr.shape[1:]) != tuple(spec["shape"]):
        raise ArrayFileError(
            f"{path}: per-step shape {list(arr.shape[1:])}, expected {list(spec['shape'])}"
        )
    if arr.shape[0] != length:
        raise ArrayFileError(f"{path}: holds {arr.shape[0]} steps, metadata says length {length}")
    return arr


def open_episode(
    root: pathlib.Path, entry: dict[str, Any], modalities: dict, verify_checksums: bool
) -> dict[str, np.ndarray]:
    """Validate and memory-map all files of one episode record."""
    ep_dir = root / entry["dir"]
    if not ep_dir.is_dir():
        raise MissingFileError(f"{ep_dir}: episode directory is missing")
    arrays = {}
    for name, rec in entry["files"].items():
        path = ep_dir / rec["path"]
        arrays[name] = open_array(path, modalities[name], entry["length"])
        if path.stat().st_size != rec["bytes"]:
            raise ArrayFileError(
                f"{path}: file has {path.stat().st_size} bytes, metadata says {rec['bytes']}"
            )
        if verify_checksums and sha256_file(path) != rec["sha256"]:
            raise ChecksumError(f"{path}: sha256 differs from metadata (file corrupted or edited)")
    return arrays


class Dataset:
    """A validated dataset directory; arrays are memory-mapped on demand."""

    def __init__(self, path: pathlib.Path, metadata: dict[str, Any]):
        self.path = path
        self.metadata = metadata
        self._entries = metadata["episodes"]

    @property
    def num_episodes(self) -> int:
        return len(self._entries)

    def __len__(self) -> int:
        return self.num_episodes

    @property
    def lengths(self) -> np.ndarray:
        """int32 [N]: steps per episode."""
        return np.array([e["length"] for e in self._entries], dtype=np.int32)

    @property
    def actions(self) -> list[str]:
        return [e["action"] for e in self._entries]

    @property
    def thetas(self) -> np.ndarray:
        """float32 [N]: approach angle per episode, NaN where unknown."""
        return np.array(
            [np.nan if e["theta"] is None else e["theta"] for e in self._entries], np.float32
        )

    @property
    def infos(self) -> list[dict]:
        return [e["info"] for e in self._entries]

    @property
    def modalities(self) -> dict[str, dict[str, Any]]:
        """name -> {'shape': per-step shape list, 'dtype': str}."""
        return self.metadata["modalities"]

    @property
    def splits(self) -> dict[str, list[int]]:
        return self.metadata["splits"]

    def split_indices(self, name: str) -> np.ndarray:
        """int64 [n]: indices of the episodes in split `name`."""
        if name not in self.splits:
            raise KeyError(f"{self.path}: no split {name!r}; splits are {sorted(self.splits)}")
        return np.asarray(self.splits[name], dtype=np.int64)

    def episode(self, i: int) -> Episode:
        """Episode i with read-only memory-mapped arrays (shapes re-checked, checksums not)."""
        if not 0 <= i < self.num_episodes:
            raise IndexError(f"episode {i} out of range [0, {self.num_episodes})")
        entry = self._entries[i]
        arrays = open_episode(self.path, entry, self.modalities, verify_checksums=False)
        return Episode(arrays, entry["action"], entry["theta"], entry["info"])

    def padded(
        self,
        split: str | None = None,
        names: Sequence[str] | None = None,
        indices: Sequence[int] | None = None,
    ) -> PaddedData:
        """Episodes of `split` (or `indices`, or all) padded to their longest; see PaddedData."""
        if split is not None and indices is not None:
            raise ValueError("pass split or indices, not both")
        if split is not None:
            idx = self.split_indices(split)
        elif indices is not None:
            idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        else:
            idx = np.arange(self.num_episodes)
        if idx.size == 0:
            raise ValueError(f"{self.path}: no episodes selected (split={split!r})")
        names = list(self.modalities) if names is None else list(names)
        unknown = [n for n in names if n not in self.modalities]
        if unknown:
            raise KeyError(
                f"{self.path}: unknown modalities {unknown}; has {list(self.modalities)}"
            )
        return pad_episodes([self.episode(int(i)) for i in idx], names, idx)


# In a training workdir: where the dataset it trains on is (training/checkpoint.record_dataset).
DATASET_RECORD = "dataset.json"


def recorded_dataset(path: str | os.PathLike) -> pathlib.Path | None:
    """The dataset a training workdir records in its dataset.json (None: no record, or
    ``path`` is a dataset itself). A relative record is relative to the workdir."""
    root = pathlib.Path(path)
    record = root / DATASET_RECORD
    if (root / METADATA_FILE).is_file() or not record.is_file():
        return None
    try:
        target = pathlib.Path(json.loads(record.read_text())["path"])
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise SchemaError(f"{record}: unreadable dataset record ({err})") from None
    target = target if target.is_absolute() else root / target
    if not target.is_dir():
        raise MissingFileError(
            f"{record} names the dataset {target}, which does not exist (moved? pass the "
            "dataset's directory instead)"
        )
    return target


def load_dataset(path: str | os.PathLike, verify_checksums: bool = True) -> Dataset:
    """Open a dataset, validating metadata, every file's shape/dtype/length/size and checksums.
    ``path``: a dataset directory, or a training workdir (the dataset it records).

    Raises a DatasetError subclass naming the file and problem: MissingFileError,
    ArrayFileError (unreadable, truncated, wrong shape/dtype/length), ChecksumError,
    SchemaError (bad metadata, unknown schema version), IncompleteDatasetError.
    """
    root = recorded_dataset(path) or pathlib.Path(path)
    meta = read_metadata(root)
    for entry in meta["episodes"]:
        open_episode(root, entry, meta["modalities"], verify_checksums)
    return Dataset(root, meta)
