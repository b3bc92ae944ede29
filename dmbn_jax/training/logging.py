"""Metric logging: TensorBoard event files (tensorboardX) plus a JSONL log, one record a line.

Each record is ``{"step": int, "split": str, "time": float, <name>: float, ...}``. On resume the
JSONL file is appended to; records from steps after the resumed checkpoint (written by the
interrupted run) are kept, so readers should take the last record per (split, step).
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import time
from collections.abc import Mapping

import numpy as np

JSONL_NAME = "metrics.jsonl"
TENSORBOARD_DIR = "tensorboard"


def _to_float(value) -> float:
    return float(np.asarray(value))


class MetricLogger:
    """Writes scalars to ``<workdir>/tensorboard`` and ``<workdir>/metrics.jsonl``.

    enabled=False (processes other than 0 of a multi-process run) writes nothing.
    """

    def __init__(self, workdir: str | os.PathLike, tensorboard: bool = True, enabled: bool = True):
        self.workdir = pathlib.Path(workdir)
        self._jsonl = self._tb = None
        if not enabled:
            return
        self.workdir.mkdir(parents=True, exist_ok=True)
        self._jsonl = open(self.workdir / JSONL_NAME, "a", encoding="utf-8")  # noqa: SIM115
        if tensorboard:
            from tensorboardX import SummaryWriter

            self._tb = SummaryWriter(logdir=str(self.workdir / TENSORBOARD_DIR))

    def write(self, step: int, metrics: Mapping[str, float], split: str = "train") -> None:
        """Log scalars under ``<split>/<name>``; non-finite values are logged as null."""
        if self._jsonl is None:
            return
        values = {k: _to_float(v) for k, v in metrics.items()}
        record = {"step": int(step), "split": split, "time": time.time()}
        record.update({k: (v if math.isfinite(v) else None) for k, v in values.items()})
        self._jsonl.write(json.dumps(record) + "\n")
        self._jsonl.flush()
        if self._tb is not None:
            for k, v in values.items():
                self._tb.add_scalar(f"{split}/{k}", v, int(step))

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


def read_jsonl(path: str | os.PathLike) -> list[dict]:
    """All records of a metrics.jsonl file (a workdir or the file itself)."""
    path = pathlib.Path(path)
    if path.is_dir():
        path = path / JSONL_NAME
    if not path.is_file():
        raise FileNotFoundError(f"no metrics log at {path}")
    with open(path, encoding="utf-8") as f:
        return [json.loads(line) for line in f if line.strip()]
