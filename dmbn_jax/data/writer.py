"""Writing a dataset directory atomically, one episode at a time, resumable.

Guarantees:
- Each episode is written into `episodes/.tmp-*` and renamed into `episodes/NNNNNN` only when
  all its files (and its `episode.json` record) are complete: a partial episode is never visible.
- metadata.json is written to a temp file, fsynced, then os.replace'd. Until close() it says
  `"complete": false`, and load_dataset refuses the directory.
- An existing non-empty path is never touched unless overwrite=True or resume=True.
- overwrite=True (and atomic=True) build the dataset in a hidden sibling directory
  `.<name>.tmp-<id>` and move it into place at close(); the old dataset is removed only after the
  new one is complete. An exception (or abort()) deletes the sibling and leaves the old data.
- Without atomic/overwrite the dataset is written in place so an interrupted collection (crash,
  kill, exception) keeps its finished episodes: reopen with resume=True to continue at
  `num_existing`. A fresh directory that got no episode is removed on exception.
- A writer holds the lock of `path` (locks.py) from its creation to close()/abort(): a second
  writer of the same path, in another process, fails at once (WorkdirInUseError). Under the
  lock it first tidies what a killed writer left beside `path` (atomic.clean_leftovers: a
  staging folder is removed, an old dataset of an interrupted swap put back).
Episode files are not fsynced (a power cut may lose the last episodes, which resume detects by
checksum); the metadata file is.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import pathlib
import re
import shutil
import uuid
import weakref
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from dmbn_jax.data.reader import check_entry, open_episode, read_metadata
from dmbn_jax.data.schema import (
    EPISODE_RECORD_FILE,
    EPISODES_DIR,
    FORMAT_NAME,
    METADATA_FILE,
    SCHEMA_VERSION,
    DatasetError,
    Episode,
    SchemaError,
    normalise_theta,
    to_json_value,
    validate_episode,
)
from dmbn_jax.data.splits import DEFAULT_FRACTIONS, make_splits, validate_splits
from dmbn_jax.io import locks
from dmbn_jax.io.atomic import TMP_TAG, clean_leftovers, replace_dir, sibling, write_json_atomic

_EPISODE_DIR_RE = re.compile(r"^\d{6}$")
_TMP_PREFIX = ".tmp-"


def _npy_bytes(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(arr), allow_pickle=False)
    return buf.getvalue()


def _move_into_place(staging: pathlib.Path, path: pathlib.Path, replace: bool) -> None:
    """Rename staging -> path; an existing dataset at path (only with ``replace``) is deleted
    only after the swap."""
    if path.exists() and any(path.iterdir()):
        if not replace:
            raise FileExistsError(
                f"{path}: appeared while writing; the finished dataset is kept at {staging}"
            )
        replace_dir(staging, path)
        return
    try:
        os.rename(staging, path)  # replaces an empty directory too
    except OSError as err:
        raise FileExistsError(
            f"{path}: appeared while writing; the finished dataset is kept at {staging}"
        ) from err


class DatasetWriter:
    """Writes episodes into a dataset directory (see module docstring for the guarantees).

    with DatasetWriter(path, source='mujoco push/grasp', seed=0, scene={...}) as w:
        for i in range(w.num_existing, n): w.add(make_episode(i))
        w.set_splits(seed=0, fractions={'train': 0.8, 'test': 0.2})

    source: free description of where the data come from. seed, scene: recorded in metadata.
    overwrite: replace an existing dataset (built aside, swapped at close).
    resume: continue an existing (possibly interrupted) dataset; a missing path starts fresh.
    atomic: build aside and move into place at close even for a new path, so that an
      exception leaves nothing at `path` (no resume possible).
    lock: take the lock of `path` (False: the caller holds it already).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        source: str,
        seed: int | None = None,
        scene: dict | None = None,
        overwrite: bool = False,
        resume: bool = False,
        atomic: bool = False,
        lock: bool = True,
    ):
        if not isinstance(source, str) or not source:
            raise ValueError("source must be a non-empty string")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int | np.integer)):
            raise ValueError(f"seed must be an int or None, got {seed!r}")
        if scene is not None and not isinstance(scene, dict):
            raise ValueError(f"scene must be a dict or None, got {type(scene).__name__}")
        if resume and (overwrite or atomic):
            raise ValueError("resume=True cannot be combined with overwrite or atomic")
        self.path = pathlib.Path(path)
        self.source = source
        self.seed = None if seed is None else int(seed)
        self.scene = None if scene is None else to_json_value(scene, "scene")
        self._records: list[dict[str, Any]] = []
        self._modalities: dict[str, dict[str, Any]] | None = None
        self._split_request: dict[str, Any] | None = None
        self._previous: dict[str, Any] | None = None  # metadata of a complete dataset resumed
        self._staging: pathlib.Path | None = None
        self._created = False
        self._resumed = False
        self._dirty = False
        self._closed = False
        self._replace = bool(overwrite)  # an existing dataset may be swapped out at close()
        self._lock = locks.acquire(self.path, "dataset") if lock else None
        # A writer dropped without close() (its collection cut off) frees the lock as a killed
        # process's is freed; close()/abort() run it at once, so it never frees a later holder.
        self._release = weakref.finalize(self, locks.release, self._lock)
        try:
            self._open(overwrite, resume, atomic)
        except BaseException:  # e.g. a full disk: leave nothing half-made behind
            if self._staging is not None:
                shutil.rmtree(self._staging, ignore_errors=True)
            elif self._created:
                shutil.rmtree(self.path, ignore_errors=True)
            self._release()
            raise

    def _open(self, overwrite: bool, resume: bool, atomic: bool) -> None:
        clean_leftovers(self.path, "dataset")
        if self.path.exists() and not self.path.is_dir():
            raise FileExistsError(f"{self.path}: exists and is not a directory")
        non_empty = self.path.is_dir() and any(self.path.iterdir())
        if non_empty and resume:
            self._open_resume()
        elif non_empty and not overwrite:
            raise FileExistsError(
                f"{self.path}: already exists; pass overwrite=True to replace it or resume=True "
                "to append to it"
            )
        elif non_empty or atomic:
            if non_empty and not (self.path / METADATA_FILE).is_file():
                raise FileExistsError(
                    f"{self.path}: is not a dataset (no {METADATA_FILE}); refusing to overwrite it"
                )
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._staging = sibling(self.path, TMP_TAG)
            self._init_dir(self._staging)
        else:
            self._created = not self.path.exists()
            self._init_dir(self.path)

    # -- opening ---------------------------------------------------------------------------

    @property
    def root(self) -> pathlib.Path:
        """Directory being written (a hidden sibling of `path` when overwriting/atomic)."""
        return self._staging if self._staging is not None else self.path

    @property
    def num_existing(self) -> int:
        """Episodes on disk when this writer was opened (resume continues at this index)."""
        return self._num_existing

    @property
    def num_episodes(self) -> int:
        return len(self._records)

    def _init_dir(self, root: pathlib.Path) -> None:
        (root / EPISODES_DIR).mkdir(parents=True, exist_ok=True)
        self._num_existing = 0
        self._write_header(root)

    def _header(self) -> dict[str, Any]:
        return {
            "format": FORMAT_NAME,
            "schema_version": SCHEMA_VERSION,
            "complete": False,
            "source": self.source,
            "seed": self.seed,
            "scene": self.scene,
            "modalities": self._modalities or {},
        }

    def _write_header(self, root: pathlib.Path) -> None:
        write_json_atomic(root / METADATA_FILE, self._header())

    def _open_resume(self) -> None:
        meta = read_metadata(self.path, allow_incomplete=True)
        self._resumed = True
        for key, mine in [("source", self.source), ("seed", self.seed), ("scene", self.scene)]:
            if meta.get(key) != mine:
                raise ValueError(
                    f"{self.path / METADATA_FILE}: cannot resume, {key} on disk is "
                    f"{meta.get(key)!r} but this writer was given {mine!r}"
                )
        episodes = self.path / EPISODES_DIR
        for stale in episodes.glob(f"{_TMP_PREFIX}*"):  # episodes cut off mid-write
            shutil.rmtree(stale)
        for stale in self.path.glob(f".{METADATA_FILE}{_TMP_PREFIX}*"):
            stale.unlink()
        if meta["complete"] is True:
            self._previous = meta
            self._records = list(meta["episodes"])
            self._modalities = meta["modalities"]
        else:
            self._modalities = meta.get("modalities") or None
            self._records = self._recover_records(episodes)
        for record in self._records:
            open_episode(self.path, record, self._modalities, verify_checksums=True)
        self._num_existing = len(self._records)
        self._dirty = meta["complete"] is not True

    def _recover_records(self, episodes: pathlib.Path) -> list[dict[str, Any]]:
        """Records of the finished episodes of an interrupted collection (from episode.json)."""
        names = sorted(p.name for p in episodes.iterdir() if _EPISODE_DIR_RE.match(p.name))
        if names != [f"{i:06d}" for i in range(len(names))]:
            raise SchemaError(f"{episodes}: episode directories are not contiguous: {names}")
        if names and self._modalities is None:
            raise SchemaError(f"{self.path / METADATA_FILE}: has episodes but no modalities")
        records = []
        for i, name in enumerate(names):
            rec_path = episodes / name / EPISODE_RECORD_FILE
            try:
                record = json.loads(rec_path.read_text())
            except (OSError, json.JSONDecodeError) as err:
                raise SchemaError(f"{rec_path}: unreadable episode record ({err})") from err
            check_entry(record, i, self._modalities, str(rec_path))
            records.append(record)
        return records

    # -- writing ---------------------------------------------------------------------------

    def add(self, episode: Episode) -> int:
        """Validate and write one episode atomically; returns its index."""
        if self._closed:
            raise RuntimeError(f"{self.path}: writer is closed")
        index = len(self._records)
        specs = validate_episode(episode, self._modalities, f"episode {index}")
        if self._modalities is None or not self._dirty:
            self._modalities = specs
            self._dirty = True
            self._write_header(self.root)  # before the episode appears, for resume
        rel = f"{EPISODES_DIR}/{index:06d}"
        final = self.root / rel
        if final.exists():
            raise DatasetError(f"{final}: already exists but is not a recorded episode")
        tmp = self.root / EPISODES_DIR / f"{_TMP_PREFIX}{index:06d}-{uuid.uuid4().hex[:8]}"
        record = {
            "index": index,
            "dir": rel,
            "length": episode.length,
            "action": episode.action,
            "theta": normalise_theta(episode.theta),
            "info": to_json_value(episode.info, f"episode {index}: info"),
            "files": {},
        }
        try:
            tmp.mkdir()
            for name, arr in episode.arrays.items():
                data = _npy_bytes(arr)
                (tmp / f"{name}.npy").write_bytes(data)
                record["files"][name] = {
                    "path": f"{name}.npy",
                    "sha256": hashlib.sha256(data).hexdigest(),
                    "bytes": len(data),
                }
            (tmp / EPISODE_RECORD_FILE).write_text(json.dumps(record, indent=1, allow_nan=False))
            os.rename(tmp, final)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        self._records.append(record)
        return index

    def set_splits(
        self,
        splits: Mapping[str, Sequence[int]] | None = None,
        seed: int = 0,
        fractions: Mapping[str, float] | None = None,
        stratify: bool = True,
    ) -> None:
        """Choose the splits stored at close().

        splits: explicit name -> indices (checked against the final episode count), or None to
        draw them with make_splits(N, fractions, seed, stratify_by=actions if stratify) at
        close(). Without a call, a resumed complete dataset keeps its splits (no new episodes)
        or redraws them with its stored recipe; otherwise close() uses seed 0,
        {'train': 0.8, 'test': 0.2}, stratified by action.
        """
        if splits is not None:
            self._split_request = {"splits": {k: list(v) for k, v in splits.items()}}
            return
        fractions = dict(DEFAULT_FRACTIONS if fractions is None else fractions)
        make_splits(0, fractions, seed)  # validates fractions now, before the collection runs
        self._split_request = {
            "seed": int(seed),
            "fractions": fractions,
            "stratify_by": "action" if stratify else None,
        }

    def _final_splits(self) -> tuple[dict[str, list[int]], dict[str, Any] | None]:
        n = len(self._records)
        request = self._split_request
        previous = self._previous or {}
        if request is None and previous and n == self._num_existing:
            return previous["splits"], previous.get("split_recipe")
        if request is None:  # the resumed dataset's recipe, else the default one
            request = previous.get("split_recipe") or {
                "seed": 0,
                "fractions": dict(DEFAULT_FRACTIONS),
                "stratify_by": "action",
            }
        if "splits" in request:
            return validate_splits(request["splits"], n, f"{self.path}: set_splits"), None
        labels = [r["action"] for r in self._records] if request["stratify_by"] else None
        return make_splits(n, request["fractions"], request["seed"], labels), request

    # -- finishing ---------------------------------------------------------------------------

    def close(self) -> None:
        """Write the final metadata.json (complete: true) and move the dataset into place."""
        if self._closed:
            return
        if not self._records:
            self.abort()
            raise DatasetError(f"{self.path}: no episodes were added; nothing was written")
        if not self._dirty and self._split_request is None:
            self._finish()  # resumed a complete dataset and changed nothing
            return
        try:
            splits, recipe = self._final_splits()
            meta = self._header()
            meta.update(
                complete=True,
                num_episodes=len(self._records),
                episodes=self._records,
                splits=splits,
                split_recipe=recipe,
            )
            write_json_atomic(self.root / METADATA_FILE, meta)
            if self._staging is not None:
                _move_into_place(self._staging, self.path, self._replace)
        except FileExistsError:
            self._finish()  # the finished dataset stays in staging, named in the error
            raise
        except BaseException:
            self.abort()
            raise
        self._finish()

    def _finish(self) -> None:
        self._closed = True
        self._release()

    def abort(self) -> None:
        """Stop without finishing: drop a staging dir (old data stay) or leave a resumable one."""
        if self._closed:
            return
        try:
            if self._staging is not None:
                if self._staging.exists():
                    shutil.rmtree(self._staging, ignore_errors=True)
            elif not self._records and not self._resumed:
                # a fresh collection that produced nothing: remove what __init__ made
                shutil.rmtree(self.path / EPISODES_DIR, ignore_errors=True)
                (self.path / METADATA_FILE).unlink(missing_ok=True)
                if self._created:
                    shutil.rmtree(self.path, ignore_errors=True)
        finally:
            self._finish()

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is not None:
            self.abort()
        else:
            self.close()
        return False
