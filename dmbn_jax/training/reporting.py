"""What a training run tells its user while it runs: start-up lines (devices, resumed or fresh),
the first call of a compiled program with its time, and the step progress.

Start-up and timing lines are absl INFO records: the entry points show the project's INFO lines
as plain text and hide other libraries' (experiments/console.py). The step progress is
``dmbn_jax.io.progress`` (a tqdm bar on a terminal, plain lines in a log file).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable

import jax
import ml_collections
from absl import logging

from dmbn_jax.io.progress import LineProgress, bar

__all__ = ["LineProgress", "announce_first_call", "log_start", "progress_bar"]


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


def progress_bar(tc: ml_collections.ConfigDict, start: int, total: int):
    """The step progress over the steps left (None when config.train.progress is off or none
    are left): ``dmbn_jax.io.progress.bar``."""
    if not tc.get("progress", True) or start >= total:
        return None
    return bar(total, start, unit="step")
