"""Files carried between machines in pieces: one tar stream cut into parts of at most a given
size (``<name>.tar.part000``, ``.part001``, ...), for channels that move only small files
(a GPU call returns files of at most 16 MiB). ``unpack`` joins the parts in order and extracts
them under a root, refusing members outside it and files already there."""

from __future__ import annotations

import io
import os
import pathlib
import tarfile
from collections.abc import Iterable, Sequence

from dmbn_jax.io.atomic import atomic_path, write_bytes_atomic

PART = ".tar.part"


def parts(folder: str | os.PathLike, name: str) -> list[pathlib.Path]:
    """The parts of ``name`` in ``folder``, in order; FileNotFoundError if there are none."""
    found = sorted(pathlib.Path(folder).glob(f"{name}{PART}[0-9][0-9][0-9]"))
    if not found:
        raise FileNotFoundError(f"no {name}{PART}NNN files in {folder}")
    return found


def pack(
    files: Iterable[str | os.PathLike],
    root: str | os.PathLike,
    out_dir: str | os.PathLike,
    name: str,
    part_bytes: int = 15 << 20,
) -> list[pathlib.Path]:
    """Tar ``files`` (paths under ``root``, stored relative to it) into parts of at most
    ``part_bytes`` in ``out_dir``; returns the part paths. Refuses parts that exist."""
    root, out = pathlib.Path(root).absolute(), pathlib.Path(out_dir)
    if part_bytes < 1:
        raise ValueError(f"part_bytes must be >= 1, got {part_bytes}")
    rel = [pathlib.Path(f).absolute().relative_to(root) for f in files]
    out.mkdir(parents=True, exist_ok=True)
    if list(out.glob(f"{name}{PART}*")):
        raise FileExistsError(f"{out} already holds {name}{PART}* files")
    buf = io.BytesIO()  # in memory: what is carried is small (tens of MB)
    with tarfile.open(fileobj=buf, mode="w") as tar:
        for r in rel:
            tar.add(root / r, arcname=str(r), recursive=False)
    data = buf.getvalue()
    paths = []
    for i, start in enumerate(range(0, len(data), part_bytes)):
        path = out / f"{name}{PART}{i:03d}"
        write_bytes_atomic(path, data[start : start + part_bytes])
        paths.append(path)
    return paths


def _check_members(members: Sequence[tarfile.TarInfo], root: pathlib.Path) -> None:
    for m in members:
        target = (root / m.name).resolve()
        if not (m.isfile() or m.isdir()) or not target.is_relative_to(root.resolve()):
            raise ValueError(f"refusing tar member {m.name!r} (not a file or folder under root)")
        if m.isfile() and target.exists():
            raise FileExistsError(f"{target} exists; unpack into a root without it")


def unpack(folder: str | os.PathLike, name: str, root: str | os.PathLike) -> list[str]:
    """Join the parts of ``name`` in ``folder`` and extract them under ``root`` (each file
    written aside and renamed into place); returns the member names. Refuses members outside
    ``root``, links, and files that exist, before writing any."""
    joined = b"".join(p.read_bytes() for p in parts(folder, name))
    root = pathlib.Path(root)
    with tarfile.open(fileobj=io.BytesIO(joined), mode="r:") as tar:
        members = tar.getmembers()
        _check_members(members, root)
        for m in members:
            target = root / m.name
            if m.isdir():
                target.mkdir(parents=True, exist_ok=True)
                continue
            target.parent.mkdir(parents=True, exist_ok=True)
            with atomic_path(target) as tmp:
                tmp.write_bytes(tar.extractfile(m).read())
            os.utime(target, (m.mtime, m.mtime))
    return [m.name for m in members]
