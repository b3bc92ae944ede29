"""Crash-safe files and folders: write aside, fsync, rename into place; find what a killed
process left aside.

Naming (shared by every writer of the project, so that one sweep finds the leftovers): a file
or folder ``P`` is written as ``P.parent/.P.name.tmp-<id>[P.suffix]`` and, when it replaces an
old ``P``, the old one is first renamed to ``.P.name.old-<id>``. The ids are unique per write,
so two writers never share a temp name.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import pathlib
import shutil
import uuid
from collections.abc import Iterator
from typing import Any

TMP_TAG = "tmp"
OLD_TAG = "old"

_log = logging.getLogger(__name__)


def sibling(path: str | os.PathLike, tag: str = TMP_TAG, suffix: str = "") -> pathlib.Path:
    """A unique hidden sibling of ``path``: ``.<name>.<tag>-<id><suffix>``."""
    path = pathlib.Path(path)
    return path.parent / f".{path.name}.{tag}-{uuid.uuid4().hex[:8]}{suffix}"


def fsync_dir(path: str | os.PathLike) -> None:
    """Flush a directory entry (a rename) to disk; a no-op where directories cannot be opened."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[pathlib.Path]:
    """``with atomic_path(p) as tmp: write(tmp)``: the finished file replaces ``p`` (fsynced,
    then renamed); on an exception ``p`` is untouched and ``tmp`` removed. ``tmp`` keeps ``p``'s
    suffix, for writers that pick the format from it (savefig, imageio)."""
    path = pathlib.Path(path)
    tmp = sibling(path, TMP_TAG, path.suffix)
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        if err.filename is None and err.errno is not None:  # a full disk's error names no file
            raise OSError(err.errno, f"cannot write {path}: {err.strerror}") from err
        raise
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def replace_dir(staging: str | os.PathLike, path: str | os.PathLike) -> None:
    """Swap the finished folder ``staging`` in for the existing folder ``path``: the old one is
    renamed aside (``.<name>.old-<id>``), put back if the swap fails, and removed only after it
    (a kill between the two renames: `clean_leftovers` puts it back)."""
    staging, path = pathlib.Path(staging), pathlib.Path(path)
    old = sibling(path, OLD_TAG)
    os.rename(path, old)
    try:
        os.rename(staging, path)
    except BaseException:
        os.rename(old, path)
        raise
    fsync_dir(path.parent)
    shutil.rmtree(old)


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> pathlib.Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return pathlib.Path(path)


def write_text_atomic(path: str | os.PathLike, text: str) -> pathlib.Path:
    return write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: str | os.PathLike, obj: Any, **dumps: Any) -> pathlib.Path:
    """Strict JSON (no NaN) written atomically; ``dumps``: json.dumps options (default indent 1)."""
    dumps = {"indent": 1, "allow_nan": False, **dumps}
    return write_text_atomic(path, json.dumps(obj, **dumps))


def leftovers(path: str | os.PathLike) -> tuple[list[pathlib.Path], list[pathlib.Path]]:
    """(temp siblings, old siblings) of ``path`` that a killed writer left beside it."""
    path = pathlib.Path(path)
    if not path.parent.is_dir():
        return [], []
    tmp = sorted(path.parent.glob(f".{_glob_escape(path.name)}.{TMP_TAG}-*"))
    old = sorted(path.parent.glob(f".{_glob_escape(path.name)}.{OLD_TAG}-*"))
    return tmp, old


def _glob_escape(name: str) -> str:
    return "".join(f"[{c}]" if c in "*?[" else c for c in name)


def _remove(p: pathlib.Path) -> None:
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p, ignore_errors=True)
    else:
        p.unlink(missing_ok=True)


def clean_leftovers(path: str | os.PathLike, what: str = "output") -> list[str]:
    """Tidy what a killed writer of ``path`` left aside; call only while holding ``path``'s
    lock (locks.py), so that no live writer owns them. Returns one message per action (also
    logged as warnings).

    Temp siblings (a half-built file or folder) are removed. An old sibling is the previous
    ``path`` of an interrupted swap: put back if ``path`` is missing (the state before the
    killed command), else removed.
    """
    path = pathlib.Path(path)
    tmp, old = leftovers(path)
    messages = []
    for p in tmp:
        _remove(p)
        messages.append(f"removed {p}, left by an interrupted write of {what} {path}")
    for p in old:
        if not path.exists():
            os.rename(p, path)
            messages.append(f"restored {path} from {p}, left by an interrupted replacement")
        else:
            _remove(p)
            messages.append(f"removed {p}, the replaced {what} of an interrupted replacement")
    for m in messages:
        _log.warning("%s", m)
    return messages
