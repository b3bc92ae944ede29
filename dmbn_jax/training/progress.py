"""What a training run tells its user while it runs: start-up lines (devices, resumed or fresh),
the first call of a compiled program with its time, and the step progress.

Start-up and timing lines are absl INFO records: the entry points show the project's INFO lines
as plain text and hide other libraries' (experiments/console.py). The step progress is a tqdm
bar on a terminal; when stderr is not a terminal (a log file, a pipe, CI) it is one plain line
every few seconds instead, because tqdm's carriage-return updates would make one huge line.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from typing import IO

import jax
import ml_collections
from absl import logging

LINE_INTERVAL_S = 10.0  # seconds between progress lines in a log file


def log_start(workdir: str | os.PathLike, resumed_step: int | None) -> None:
    """'resumed from step N' or 'starting fresh' (workdir named)."""
    if resumed_step is None:
        logging.info("starting fresh in %s", workdir)
    else:
        logging.info("resumed from step %d in %s", resumed_step, workdir)


def announce_first_call(fn: Callable, what: str) -> Callable:
    """``fn`` that logs 'compiling <what>...' before its first call and, once that call's
    results are ready, how long it took (compile and one run; a compile cached on disk by an
    earlier process is a load). Later calls go straight to ``fn``."""
    done = False

    def wrapped(*args, **kwargs):
        nonlocal done
        if done:
            return fn(*args, **kwargs)
        logging.info("compiling %s...", what)
        start = time.perf_counter()
        out = jax.block_until_ready(fn(*args, **kwargs))
        done = True
        took = time.perf_counter() - start
        logging.info("%s ready in %.1f s (compile and first run)", what, took)
        return out

    return wrapped


def _duration(seconds: float) -> str:
    seconds = int(round(seconds))
    if seconds < 60:
        return f"{seconds} s"
    minutes, seconds = divmod(seconds, 60)
    if minutes < 60:
        return f"{minutes} min {seconds:02d} s"
    hours, minutes = divmod(minutes, 60)
    return f"{hours} h {minutes:02d} min"


class LineProgress:
    """tqdm's ``update`` / ``set_postfix`` / ``close`` as plain lines, at most one per
    ``interval`` seconds (plus the last): 'step 120/2500 (4.8%), 3.2 steps/s, loss 1.234,
    about 12 min 20 s left'. The rate is over the steps since the previous line."""

    def __init__(
        self,
        total: int,
        initial: int = 0,
        interval: float = LINE_INTERVAL_S,
        file: IO[str] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.total, self.n, self.interval = int(total), int(initial), float(interval)
        self._file, self._clock = file, clock
        self._postfix: dict[str, str] = {}
        self._last_time, self._last_n = clock(), self.n
        self._closed = False

    def update(self, n: int = 1) -> None:
        self.n += n
        if self._clock() - self._last_time >= self.interval:
            self._line()

    def set_postfix(self, refresh: bool = False, **values) -> None:
        del refresh  # tqdm's argument; lines are written by update
        self._postfix = {k: str(v) for k, v in values.items()}

    def close(self) -> None:
        if not self._closed and self.n != self._last_n:
            self._line()
        self._closed = True

    def _line(self) -> None:
        now = self._clock()
        rate = (self.n - self._last_n) / max(now - self._last_time, 1e-9)
        parts = [f"step {self.n}/{self.total} ({100.0 * self.n / max(self.total, 1):.1f}%)"]
        parts.append(f"{rate:.3g} steps/s")
        parts += [f"{k} {v}" for k, v in self._postfix.items()]
        if 0 < self.n < self.total and rate > 0:
            parts.append(f"about {_duration((self.total - self.n) / rate)} left")
        file = self._file or sys.stderr
        print(", ".join(parts), file=file, flush=True)
        self._last_time, self._last_n = now, self.n


def progress_bar(tc: ml_collections.ConfigDict, start: int, total: int):
    """The progress display over the steps left (None when config.train.progress is off or
    none are left): tqdm on a terminal, else LineProgress."""
    if not tc.get("progress", True) or start >= total:
        return None
    if not sys.stderr.isatty():
        return LineProgress(total, start)
    from tqdm import tqdm

    return tqdm(
        total=total, initial=start, unit="step", dynamic_ncols=True, smoothing=0.1, mininterval=0.5
    )
