"""On-disk schema of a trajectory dataset, the Episode record and its validation.

A dataset is a directory::

    metadata.json                 # this module's schema (see `SCHEMA_VERSION`)
    episodes/000000/image.npy     # uint8 [T, H, W, 3]
    episodes/000000/joint.npy     # float32 [T, 7] (6 arm angles in rad + hand opening, raw)
    episodes/000000/<extra>.npy   # any further per-step signal, [T, ...]
    episodes/000000/episode.json  # the episode's own record (used to resume a collection)

Array files are plain .npy (no pickle), readable with
``np.load(f, allow_pickle=False, mmap_mode='r')``. metadata.json is strict JSON (no NaN)::

    {"format": "dmbn-trajectories", "schema_version": 1, "complete": true,
     "source": str, "seed": int | null, "scene": dict | null,
     "modalities": {name: {"shape": [per-step shape], "dtype": "uint8"}},
     "num_episodes": N,
     "episodes": [{"index": i, "dir": "episodes/000000", "length": T, "action": "push",
                   "theta": float | null, "info": {...},
                   "files": {name: {"path": "image.npy", "sha256": hex, "bytes": int}}}],
     "splits": {"train": [i, ...], "val": [...], "test": [...]},
     "split_recipe": {"seed": int, "fractions": {...}, "stratify_by": "action"} | null}
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from typing import Any

import numpy as np

SCHEMA_VERSION = 1
FORMAT_NAME = "dmbn-trajectories"
METADATA_FILE = "metadata.json"
EPISODES_DIR = "episodes"
EPISODE_RECORD_FILE = "episode.json"

# Modalities every episode must have: name -> (per-step shape with None = free size, dtype).
REQUIRED_MODALITIES: dict[str, tuple[tuple[int | None, ...], np.dtype]] = {
    "image": ((None, None, 3), np.dtype(np.uint8)),
    "joint": ((7,), np.dtype(np.float32)),
}
_NAME_RE = re.compile(r"^[a-z][a-z0-9_]*$")


class DatasetError(ValueError):
    """A dataset on disk, or an episode given to the writer, breaks the schema."""


class MissingFileError(DatasetError):
    """A file or directory the metadata promises is absent."""


class ArrayFileError(DatasetError):
    """An array file is unreadable, truncated, or has the wrong shape, dtype or length."""


class ChecksumError(DatasetError):
    """An array file's sha256 differs from the one recorded in metadata.json."""


class SchemaError(DatasetError):
    """metadata.json is malformed, of an unknown schema version, or inconsistent."""


class IncompleteDatasetError(DatasetError):
    """The dataset's collection was interrupted (metadata 'complete' is false); resume it."""


class EpisodeError(DatasetError):
    """An Episode handed to DatasetWriter.add is malformed."""


@dataclasses.dataclass(frozen=True)
class Episode:
    """One trajectory.

    arrays: name -> [T, ...]; 'image' uint8 [T, H, W, 3], 'joint' float32 [T, 7], optional extras
      (e.g. 'object_pos' float32 [T, 3], 'ee_pose' float32 [T, 7]). All share T.
    action: free label, e.g. 'push' or 'grasp'. theta: approach angle (rad) or None if unknown.
    info: JSON-serialisable provenance (e.g. the source demo id).
    """

    arrays: dict[str, np.ndarray]
    action: str
    theta: float | None = None
    info: dict = dataclasses.field(default_factory=dict)

    @property
    def length(self) -> int:
        return int(next(iter(self.arrays.values())).shape[0])


def modality_spec(arr: np.ndarray) -> dict[str, Any]:
    """Per-step description of an array [T, ...] as stored in metadata.json."""
    return {"shape": [int(s) for s in arr.shape[1:]], "dtype": np.dtype(arr.dtype).name}


def normalise_theta(theta: float | None, where: str = "episode") -> float | None:
    """None / NaN -> None (JSON null); anything else -> finite float."""
    if theta is None:
        return None
    value = float(theta)
    if math.isnan(value):
        return None
    if not math.isfinite(value):
        raise EpisodeError(f"{where}: theta must be finite or None, got {theta!r}")
    return value


def _numpy_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def to_json_value(value: Any, what: str) -> Any:
    """Plain-JSON copy of `value` (numpy scalars/arrays converted); EpisodeError if impossible."""
    try:
        return json.loads(json.dumps(value, allow_nan=False, default=_numpy_default))
    except (TypeError, ValueError) as err:
        raise EpisodeError(f"{what} is not JSON-serialisable (no NaN allowed): {err}") from err


def _check_required(name: str, spec: dict[str, Any], where: str, error: type[DatasetError]) -> None:
    shape, dtype = REQUIRED_MODALITIES[name]
    if spec["dtype"] != dtype.name:
        raise error(f"{where}: '{name}' has dtype {spec['dtype']}, expected {dtype.name}")
    ok = len(spec["shape"]) == len(shape) and all(
        want is None or got == want for got, want in zip(spec["shape"], shape, strict=False)
    )
    if not ok:
        pretty = ["T"] + ["*" if s is None else str(s) for s in shape]
        raise error(
            f"{where}: '{name}' has per-step shape {spec['shape']}, expected [{', '.join(pretty)}]"
        )


def validate_modalities(modalities: dict[str, dict[str, Any]], where: str) -> None:
    """Check a metadata 'modalities' block against the required modalities."""
    if not isinstance(modalities, dict):
        raise SchemaError(f"{where}: 'modalities' must be an object")
    for name in REQUIRED_MODALITIES:
        if name not in modalities:
            raise SchemaError(f"{where}: required modality '{name}' is missing")
    for name, spec in modalities.items():
        if not _NAME_RE.match(name):
            raise SchemaError(f"{where}: invalid modality name {name!r}")
        if not (isinstance(spec, dict) and isinstance(spec.get("shape"), list)):
            raise SchemaError(f"{where}: modality '{name}' needs a 'shape' list")
        try:
            np.dtype(spec.get("dtype"))
        except TypeError as err:
            raise SchemaError(
                f"{where}: modality '{name}' has bad dtype {spec.get('dtype')!r}"
            ) from err
        if name in REQUIRED_MODALITIES:
            _check_required(name, spec, where, SchemaError)


def validate_episode(
    episode: Episode, expected: dict[str, dict[str, Any]] | None, where: str
) -> dict[str, dict[str, Any]]:
    """Check an episode before it is written; returns its modality specs.

    expected: the specs of the dataset's earlier episodes (None for the first one); the episode
    must have exactly these modalities, per-step shapes and dtypes.
    """
    if not isinstance(episode, Episode):
        raise EpisodeError(f"{where}: expected an Episode, got {type(episode).__name__}")
    if not isinstance(episode.action, str) or not episode.action:
        raise EpisodeError(f"{where}: action must be a non-empty string, got {episode.action!r}")
    try:
        normalise_theta(episode.theta, where)
    except EpisodeError:
        raise
    except (TypeError, ValueError) as err:
        raise EpisodeError(f"{where}: theta must be a number or None ({err})") from err
    if not isinstance(episode.info, dict):
        raise EpisodeError(f"{where}: info must be a dict")
    to_json_value(episode.info, f"{where}: info")
    if not isinstance(episode.arrays, dict) or not episode.arrays:
        raise EpisodeError(f"{where}: arrays must be a non-empty dict")
    specs: dict[str, dict[str, Any]] = {}
    lengths = {}
    for name, arr in episode.arrays.items():
        if not isinstance(name, str) or not _NAME_RE.match(name):
            raise EpisodeError(f"{where}: invalid modality name {name!r} (use [a-z][a-z0-9_]*)")
        if not isinstance(arr, np.ndarray):
            raise EpisodeError(f"{where}: '{name}' must be a numpy array, got {type(arr).__name__}")
        if arr.ndim < 1 or arr.shape[0] < 1:
            raise EpisodeError(f"{where}: '{name}' must be [T, ...] with T >= 1, got {arr.shape}")
        if arr.dtype.kind not in "biuf":
            raise EpisodeError(f"{where}: '{name}' has non-numeric dtype {arr.dtype}")
        if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
            raise EpisodeError(f"{where}: '{name}' contains NaN or inf")
        lengths[name] = arr.shape[0]
        specs[name] = modality_spec(arr)
    if len(set(lengths.values())) != 1:
        raise EpisodeError(f"{where}: arrays disagree on T: {lengths}")
    for name in REQUIRED_MODALITIES:
        if name not in specs:
            raise EpisodeError(f"{where}: required modality '{name}' is missing")
        _check_required(name, specs[name], where, EpisodeError)
    if expected is not None:
        if set(specs) != set(expected):
            raise EpisodeError(
                f"{where}: modalities {sorted(specs)} differ from earlier episodes' "
                f"{sorted(expected)}"
            )
        for name, spec in specs.items():
            if spec != expected[name]:
                raise EpisodeError(
                    f"{where}: '{name}' is {spec} per step, earlier episodes are {expected[name]}"
                )
    return specs
