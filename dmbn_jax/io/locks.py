"""Exclusive advisory locks on the directories a command writes (a workdir, a dataset, a results
folder), so that two processes never write one directory at once.

A directory ``D`` is locked through the file ``D.parent/.D.name.lock`` (beside it, not in it:
a dataset or results folder is built aside and swapped into place, and an empty workdir must
stay empty). ``fcntl.flock`` holds the lock for as long as the file stays open, so the kernel
releases it when the process exits, however it exits (kill -9 included). The holder writes its
pid into the file, so a second process fails at once with ``WorkdirInUseError('workdir D is in
use by pid N')``, and deletes the file when it releases the lock (a file left by a killed
process is harmless: the next holder takes it over).

Within one process a directory is locked once: a second `acquire` of it before its `release`
is a WorkdirInUseError too (one owner per directory: the training setup, training/run.py, locks
a workdir, and nothing it calls locks it again). Locks are per host: processes of a multi-host
run lock nothing but on process 0 (the callers decide).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import logging
import os
import pathlib
import threading
from collections.abc import Iterator

LOCK_SUFFIX = ".lock"
# errnos of a filesystem that has no flock (some network mounts): run unlocked, with a warning
_UNSUPPORTED = {errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS}

_log = logging.getLogger(__name__)
_held: dict[pathlib.Path, int | None] = {}  # lock file -> its fd (None: no flock) here
_guard = threading.Lock()


class WorkdirInUseError(RuntimeError):
    """Another process holds the lock of a directory this one is about to write."""


def lock_file(path: str | os.PathLike) -> pathlib.Path:
    """The lock file of directory ``path`` (its real path: a symlink locks its target)."""
    real = pathlib.Path(os.path.realpath(os.path.expanduser(path)))
    return real.parent / f".{real.name}{LOCK_SUFFIX}"


def _holder(fd: int) -> str:
    try:
        pid = os.pread(fd, 32, 0).decode(errors="replace").strip()
    except OSError:
        pid = ""
    return f"pid {pid}" if pid.isdigit() else "another process"


def acquire(path: str | os.PathLike, what: str = "workdir") -> pathlib.Path:
    """Lock directory ``path`` (non-blocking); WorkdirInUseError if another process holds it,
    or this one already does.

    ``what`` names the directory in messages ('workdir', 'dataset', 'results folder'). Returns
    the lock file; pair every call with `release`.
    """
    key = lock_file(path)
    with _guard:
        if key in _held:
            raise WorkdirInUseError(
                f"{what} {path} is already locked by this process (pid {os.getpid()}, lock "
                f"{key}): a directory has one writer at a time"
            )
        _held[key] = _open_locked(key, path, what)
        return key


def _open_locked(key: pathlib.Path, path, what: str) -> int | None:
    """An fd of ``key`` holding its flock (None where the filesystem has no locks)."""
    for _ in range(100):  # retried only while releasing holders delete the file under us
        try:
            key.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(key, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as err:
            raise OSError(
                err.errno, f"cannot lock {what} {path} (lock file {key}): {err.strerror}"
            ) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            holder = _holder(fd)
            os.close(fd)
            if err.errno in _UNSUPPORTED:
                _log.warning("no file locks on the filesystem of %s: it is not locked", key)
                return None
            if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise WorkdirInUseError(
                    f"{what} {path} is in use by {holder} (lock {key}); wait for it to finish "
                    "or use another directory"
                ) from None
            raise
        if _same_file(fd, key):  # else the previous holder deleted it after we opened it
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
            return fd
        os.close(fd)
    raise OSError(errno.EBUSY, f"cannot lock {what} {path}: its lock file {key} keeps changing")


def _same_file(fd: int, key: pathlib.Path) -> bool:
    try:
        st = os.stat(key)
    except FileNotFoundError:
        return False
    mine = os.fstat(fd)
    return (st.st_dev, st.st_ino) == (mine.st_dev, mine.st_ino)


def release(key: pathlib.Path | None) -> None:
    """Undo `acquire` (nothing if ``key`` is None or not held)."""
    with _guard:
        if key not in _held:
            return
        fd = _held.pop(key)
        if fd is not None:
            with contextlib.suppress(OSError):
                key.unlink()  # still locked: a process that opened it retries on a new file
            os.close(fd)  # closing the file releases the flock


@contextlib.contextmanager
def locked(path: str | os.PathLike, what: str = "workdir", enabled: bool = True) -> Iterator[None]:
    """``with locked(workdir):`` hold the lock of ``path`` for the block (nothing when not
    ``enabled``, e.g. on processes other than 0 of a multi-process run)."""
    if not enabled:
        yield
        return
    key = acquire(path, what)
    try:
        yield
    finally:
        release(key)


def is_locked_here(path: str | os.PathLike) -> bool:
    """Whether this process holds the lock of ``path``."""
    with _guard:
        return lock_file(path) in _held
