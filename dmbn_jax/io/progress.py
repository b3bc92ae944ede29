"""Progress of a long loop (training steps, collected or imported episodes) for its user: a tqdm
bar on a terminal; when stderr is not a terminal (a log file, a pipe, CI) one plain line every
few seconds instead, because tqdm's carriage-return updates would make one huge line.

In the data package, the lowest layer, so the importer, the collector (envs/) and training
share it.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import IO

LINE_INTERVAL_S = 10.0  # seconds between progress lines in a log file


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
    about 12 min 20 s left' (``unit`` 'step'; ``desc`` prefixes the line). The rate is over
    the units since the previous line."""

    def __init__(
        self,
        total: int,
        initial: int = 0,
        interval: float = LINE_INTERVAL_S,
        file: IO[str] | None = None,
        clock: Callable[[], float] = time.monotonic,
        unit: str = "step",
        desc: str = "",
    ):
        self.total, self.n, self.interval = int(total), int(initial), float(interval)
        self.unit, self.desc = unit, desc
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
        head = f"{self.desc}: " if self.desc else ""
        share = 100.0 * self.n / max(self.total, 1)
        parts = [f"{head}{self.unit} {self.n}/{self.total} ({share:.1f}%)"]
        parts.append(f"{rate:.3g} {self.unit}s/s")
        parts += [f"{k} {v}" for k, v in self._postfix.items()]
        if 0 < self.n < self.total and rate > 0:
            parts.append(f"about {_duration((self.total - self.n) / rate)} left")
        file = self._file or sys.stderr
        print(", ".join(parts), file=file, flush=True)
        self._last_time, self._last_n = now, self.n


def bar(total: int, initial: int = 0, desc: str = "", unit: str = "step", disable: bool = False):
    """A progress display over ``total`` units (None when disabled): tqdm on a terminal, else
    LineProgress. Both have update(n), set_postfix(**values) and close()."""
    if disable:
        return None
    if not sys.stderr.isatty():
        return LineProgress(total, initial, unit=unit, desc=desc)
    from tqdm import tqdm  # lazy: only a terminal shows a bar

    return tqdm(
        total=total,
        initial=initial,
        desc=desc or None,
        unit=unit,
        dynamic_ncols=True,
        smoothing=0.1,
        mininterval=0.5,
    )
