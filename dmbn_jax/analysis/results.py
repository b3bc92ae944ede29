"""Experiment outputs: ``<workdir>/results/<name>/`` with PNG figures, CSV and Markdown tables.

A results folder is built in a hidden sibling (``results/.<name>.tmp-<id>``) and moved into
place by ``commit()``, so an interrupted run leaves the previous results untouched and never a
half-written folder. An existing folder is replaced only with ``overwrite=True``; without it the
check happens when the ResultsDir is created, i.e. before any work starts. The folder is locked
from then until commit / abort (a second run of the same experiment fails at once), and what a
killed run left beside it is tidied first (dmbn_jax.io.atomic.clean_leftovers).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import pathlib
import shutil
import uuid
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from dmbn_jax.io import locks
from dmbn_jax.io.atomic import clean_leftovers

RESULTS = "results"


def format_value(value: Any, digits: int = 4) -> str:
    """A table cell: floats with `digits` significant digits, NaN as 'nan', others as str."""
    if isinstance(value, bool | np.bool_):
        return str(bool(value))
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        v = float(value)
        return "nan" if math.isnan(v) else f"{v:.{digits}g}"
    return str(value)


def markdown_table(rows: Sequence[Mapping[str, Any]], columns: Sequence[str] | None = None) -> str:
    """GitHub-flavoured Markdown table of dict rows (columns: the first row's keys by default)."""
    if not rows:
        raise ValueError("a table needs at least one row")
    columns = list(rows[0]) if columns is None else list(columns)
    lines = ["| " + " | ".join(columns) + " |", "| " + " | ".join("---" for _ in columns) + " |"]
    for row in rows:
        lines.append("| " + " | ".join(format_value(row.get(c, "")) for c in columns) + " |")
    return "\n".join(lines) + "\n"


def csv_text(rows: Sequence[Mapping[str, Any]], columns: Sequence[str] | None = None) -> str:
    """CSV of dict rows with full float precision (repr)."""
    if not rows:
        raise ValueError("a table needs at least one row")
    columns = list(rows[0]) if columns is None else list(columns)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([_csv_cell(row.get(c, "")) for c in columns])
    return buf.getvalue()


def _csv_cell(value: Any) -> Any:
    if isinstance(value, np.floating):
        return repr(float(value))
    if isinstance(value, np.integer):
        return int(value)
    return repr(value) if isinstance(value, float) else value


def read_csv(path: str | os.PathLike) -> list[dict[str, str]]:
    """Rows of a CSV written by ``csv_text`` (values as strings)."""
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


class ResultsDir:
    """Atomic output folder of one experiment (see module docstring).

    with ResultsDir(workdir, 'long_term', overwrite=False) as out:
        out.write_table('errors', rows)      # errors.csv + errors.md, returns the Markdown
        out.save_figure(fig, 'frames')       # frames.png
    # leaving the block without an exception commits; with one, nothing is changed on disk.
    """

    def __init__(self, workdir: str | os.PathLike, name: str, overwrite: bool = False):
        if not name or "/" in name or name.startswith("."):
            raise ValueError(f"bad results name {name!r}")
        self.final = pathlib.Path(workdir) / RESULTS / name
        self._lock = locks.acquire(self.final, "results folder")
        try:
            clean_leftovers(self.final, "results folder")
            if self.final.exists() and not self.final.is_dir():
                raise FileExistsError(f"{self.final} exists and is not a directory")
            if self.final.is_dir() and any(self.final.iterdir()) and not overwrite:
                raise FileExistsError(
                    f"{self.final} already holds results; pass --overwrite to replace them "
                    "or choose another --workdir"
                )
            self.final.parent.mkdir(parents=True, exist_ok=True)
            self.staging = self.final.parent / f".{name}.tmp-{uuid.uuid4().hex[:8]}"
            self.staging.mkdir()
        except BaseException:
            locks.release(self._lock)
            raise
        self.files: list[str] = []
        self._done = False

    def path(self, filename: str) -> pathlib.Path:
        """Where `filename` is written now (inside the staging folder)."""
        if "/" in filename or filename.startswith("."):
            raise ValueError(f"bad results file name {filename!r}")
        self.files.append(filename)
        return self.staging / filename

    def write_text(self, filename: str, text: str) -> pathlib.Path:
        path = self.path(filename)
        path.write_text(text)
        return path

    def write_table(
        self,
        stem: str,
        rows: Sequence[Mapping[str, Any]],
        columns: Sequence[str] | None = None,
        md_rows: Sequence[Mapping[str, Any]] | None = None,
    ) -> str:
        """<stem>.csv (full precision) and <stem>.md (4 significant digits); returns the MD.

        md_rows: a different view for the Markdown file (e.g. 'mean +- std' cells).
        """
        md = markdown_table(rows, columns) if md_rows is None else markdown_table(md_rows)
        self.write_text(f"{stem}.csv", csv_text(rows, columns))
        self.write_text(f"{stem}.md", md)
        return md

    def write_json(self, filename: str, obj: Any) -> pathlib.Path:
        return self.write_text(filename, json.dumps(obj, indent=1, sort_keys=True, default=str))

    def save_figure(self, fig, stem: str, dpi: int = 150) -> pathlib.Path:
        """Save a matplotlib Figure (dmbn_jax/figures: made without pyplot, nothing to close) as
        <stem>.png."""
        path = self.path(f"{stem}.png")
        fig.savefig(path, dpi=dpi, bbox_inches="tight")
        return path

    def save_arrays(self, stem: str, **arrays: np.ndarray) -> pathlib.Path:
        path = self.path(f"{stem}.npz")
        np.savez_compressed(path, **arrays)
        return path

    def commit(self) -> pathlib.Path:
        """Move the staging folder into place (an old folder is removed only after the swap)."""
        if self._done:
            return self.final
        self._done = True
        try:
            if self.final.exists():
                old = self.final.parent / f".{self.final.name}.old-{uuid.uuid4().hex[:8]}"
                os.rename(self.final, old)
                try:
                    os.rename(self.staging, self.final)
                except BaseException:
                    os.rename(old, self.final)
                    raise
                shutil.rmtree(old)
            else:
                os.rename(self.staging, self.final)
        finally:
            locks.release(self._lock)
        return self.final

    def abort(self) -> None:
        if not self._done:
            self._done = True
            shutil.rmtree(self.staging, ignore_errors=True)
            locks.release(self._lock)

    def __enter__(self) -> ResultsDir:
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            self.commit()
        else:
            self.abort()
        return False
