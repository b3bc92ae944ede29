"""Metric logging: TensorBoard event files (tensorboardX) plus a JSONL log, one record a line.

TensorBoard gets the scalars under ``<split>/<name>``, the run's config as hyper-parameters (the
HParams dashboard, and as text), and whatever images the trainer is handed at evaluation steps
(the quickstart figure and a predicted-vs-true frame strip: experiments/trainers.py draws them;
training only logs the arrays). View with ``tensorboard --logdir runs/`` (``pip install -e
'.[viz]'``).

Each record is ``{"step": int, "split": str, "time": float, <name>: float, ...}``, one a line.
A run that starts at step s (``start_step``: 0, or the step of the checkpoint it resumes) first
repairs the JSONL file (`repair_jsonl`): a partial last line (a crash mid-write) and the records
the interrupted run wrote after step s are dropped, so that every step appears once. The
TensorBoard event files are cut back the same way (`repair_events`), and a resumed run adds no
second set of hyper-parameters (the first run's stand).
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import struct
import time
import uuid
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from absl import logging

from dmbn_jax.io.atomic import write_bytes_atomic

JSONL_NAME = "metrics.jsonl"
TENSORBOARD_DIR = "tensorboard"


def _to_float(value) -> float:
    return float(np.asarray(value))


def flatten_config(config: Mapping[str, Any], prefix: str = "") -> dict[str, int | float | str]:
    """Dotted keys -> scalar values of a nested config (lists, tuples and None as text), as
    TensorBoard's hyper-parameters take them."""
    out: dict[str, int | float | str] = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten_config(value, f"{name}."))
        elif isinstance(value, bool | int | float | str):
            out[name] = value
        else:
            out[name] = str(value)
    return out


class MetricLogger:
    """Writes scalars to ``<workdir>/tensorboard`` and ``<workdir>/metrics.jsonl``.

    enabled=False (processes other than 0 of a multi-process run) writes nothing.
    start_step: the step the run starts at; the JSONL file is repaired up to it (`repair_jsonl`).
    """

    def __init__(
        self,
        workdir: str | os.PathLike,
        tensorboard: bool = True,
        enabled: bool = True,
        start_step: int = 0,
    ):
        self.workdir = pathlib.Path(workdir)
        self.start_step = int(start_step)
        self._jsonl = self._tb = None
        if not enabled:
            return
        self.workdir.mkdir(parents=True, exist_ok=True)
        repair_jsonl(self.workdir / JSONL_NAME, start_step)
        self._jsonl = open(self.workdir / JSONL_NAME, "a", encoding="utf-8")  # noqa: SIM115
        if tensorboard:
            from tensorboardX import SummaryWriter

            repair_events(self.workdir / TENSORBOARD_DIR, start_step)
            # tensorboardX names a file by the second it starts: a resume in the same second
            # would truncate the last run's file, so each gets its own suffix
            self._tb = SummaryWriter(
                logdir=str(self.workdir / TENSORBOARD_DIR),
                filename_suffix=f".{uuid.uuid4().hex[:8]}",
            )

    def write(self, step: int, metrics: Mapping[str, float], split: str = "train") -> None:
        """Log scalars under ``<split>/<name>``; non-finite values are logged as null."""
        if self._jsonl is None:
            return
        values = {k: _to_float(v) for k, v in metrics.items()}
        record = {"step": int(step), "split": split, "time": time.time()}
        record.update({k: (v if math.isfinite(v) else None) for k, v in values.items()})
        try:
            self._jsonl.write(json.dumps(record) + "\n")
            self._jsonl.flush()
        except OSError as err:  # a full disk: name the file (the OSError of a write names none)
            raise OSError(err.errno, f"cannot write {self._jsonl.name}: {err.strerror}") from err
        if self._tb is not None:
            for k, v in values.items():
                self._tb.add_scalar(f"{split}/{k}", v, int(step))

    def write_hparams(self, config, metrics: Sequence[str] = ()) -> None:
        """The run's config (a ConfigDict or a mapping) as TensorBoard hyper-parameters (in
        this run's own event file, so the HParams dashboard links them to its scalars
        ``metrics``, e.g. 'val/loss') and as a JSON text summary. A resumed run (start_step >
        0) writes none: the run's first event file has them."""
        if self._tb is None or self.start_step > 0:
            return
        from tensorboardX.summary import hparams

        config = config.to_dict() if hasattr(config, "to_dict") else dict(config)
        values = flatten_config(config)
        for summary in hparams(values, {m: 0.0 for m in metrics}):
            self._tb.file_writer.add_summary(summary)
        text = json.dumps(_plain(config), indent=1, sort_keys=True, default=str)
        self._tb.add_text("config", "    " + text.replace("\n", "\n    "), 0)

    def write_images(self, step: int, images: Mapping[str, np.ndarray], split: str = "val"):
        """uint8 [H, W, 3] images under ``<split>/<name>`` at ``step`` (TensorBoard only)."""
        if self._tb is None:
            return
        for name, image in images.items():
            self._tb.add_image(f"{split}/{name}", np.asarray(image), int(step), dataformats="HWC")

    def flush(self) -> None:
        if self._jsonl is None:
            return
        self._jsonl.flush()
        if self._tb is not None:
            self._tb.flush()

    def close(self) -> None:
        if self._jsonl is None:
            return
        self.flush()
        self._jsonl.close()
        if self._tb is not None:
            self._tb.close()

    def __enter__(self) -> MetricLogger:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _plain(config: Mapping[str, Any]) -> dict:
    return {k: _plain(v) if isinstance(v, Mapping) else v for k, v in config.items()}


def _parse(line: bytes) -> dict | None:
    try:
        record = json.loads(line)
    except (UnicodeDecodeError, json.JSONDecodeError):
        return None
    return record if isinstance(record, dict) and isinstance(record.get("step"), int) else None


def repair_jsonl(path: str | os.PathLike, start_step: int) -> int:
    """Make a metrics.jsonl fit a run that starts at ``start_step``; returns the lines dropped.

    Kept: complete, parseable records of steps before ``start_step``, and of ``start_step``
    itself when it is > 0 (logged before that checkpoint was saved; a resumed run does not log
    it again). Dropped: a partial last line, unparseable lines, and the later steps an
    interrupted run wrote (a fresh start at 0 drops everything: step 0 is logged again). The
    file is rewritten atomically, and only when something is dropped.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        return 0
    lines = path.read_bytes().split(b"\n")
    partial = lines.pop()  # b"" when the file ends with a newline
    kept, dropped, bad = [], int(bool(partial.strip())), 0
    for line in lines:
        if not line.strip():
            continue
        record = _parse(line)
        if record is None:
            bad += 1
        elif record["step"] < start_step or (start_step > 0 and record["step"] == start_step):
            kept.append(line)
        else:
            dropped += 1
    if not (dropped or bad):
        return 0
    write_bytes_atomic(path, b"".join(k + b"\n" for k in kept))
    logging.warning(
        "%s: dropped %d records %s%s%s",
        path,
        dropped - bool(partial.strip()),
        f"past step {start_step}, where the run resumes" if start_step else "of an earlier start",
        ", a partial last line" if partial.strip() else "",
        f", {bad} unreadable lines" if bad else "",
    )
    return dropped + bad


def _records(data: bytes) -> list[bytes]:
    """The whole TFRecord records (length, its CRC, data, its CRC) of an event file's bytes; a
    torn last record (a crash mid-write) is left out."""
    out, i = [], 0
    while i + 12 <= len(data):
        (n,) = struct.unpack("<Q", data[i : i + 8])
        if i + 12 + n + 4 > len(data):
            break
        out.append(data[i : i + 12 + n + 4])
        i += 12 + n + 4
    return out


def repair_events(directory: str | os.PathLike, start_step: int) -> int:
    """Cut a TensorBoard directory's event files back to a run that starts at ``start_step``
    (as `repair_jsonl` does the JSONL file); returns the events dropped. Kept: summaries of
    steps up to ``start_step`` (> 0), and each file's header. A fresh start (0) drops every
    summary. Files are rewritten atomically (their records copied unchanged), and removed
    when no summary is left."""
    from tensorboardX.proto import event_pb2

    dropped = 0
    for path in sorted(pathlib.Path(directory).glob("events.out.tfevents.*")):
        records = _records(path.read_bytes())
        kept, summaries = [], 0
        for record in records:
            event = event_pb2.Event.FromString(record[12:-4])
            if event.HasField("summary") and (start_step == 0 or event.step > start_step):
                continue
            kept.append(record)
            summaries += event.HasField("summary")
        if len(kept) == len(records) and path.stat().st_size == sum(map(len, records)):
            continue
        dropped += len(records) - len(kept)
        if summaries:
            write_bytes_atomic(path, b"".join(kept))
        else:
            path.unlink()
    if dropped:
        logging.warning(
            "%s: dropped %d TensorBoard events %s",
            directory,
            dropped,
            f"past step {start_step}, where the run resumes"
            if start_step
            else "of an earlier start",
        )
    return dropped


def read_jsonl(path: str | os.PathLike) -> list[dict]:
    """All records of a metrics.jsonl file (a workdir or the file itself); a partial last line
    (a run killed mid-write, repaired when it resumes) is skipped."""
    path = pathlib.Path(path)
    if path.is_dir():
        path = path / JSONL_NAME
    if not path.is_file():
        raise FileNotFoundError(f"no metrics log at {path}")
    text = path.read_text(encoding="utf-8")
    lines = text.split("\n")
    last = lines.pop()  # "" when the file ends with a newline
    if last.strip() and _parse(last.encode()) is not None:
        lines.append(last)
    return [json.loads(line) for line in lines if line.strip()]
