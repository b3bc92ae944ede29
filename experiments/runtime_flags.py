"""Command-line flags shared by several entry points (absl flags live here, never in the
library): multi-process start-up and JAX's persistent compilation cache.

Each ``define_*`` defines its flags once per process (call it at a command's import) and
returns the function its ``main`` calls first thing.
"""

from __future__ import annotations

import os
from collections.abc import Callable

from absl import flags

from dmbn_jax import compilation_cache
from dmbn_jax.training import distributed


def define_distributed_flags() -> Callable[[], bool]:
    """Define --coordinator_address / --num_processes / --process_id (defaults: the JAX_* env
    vars, or cluster detection); returns the function for main that joins the run (before any
    other JAX call)."""
    address = flags.DEFINE_string(
        "coordinator_address",
        None,
        f"host:port of process 0 (default ${distributed.ENV_COORDINATOR}).",
    )
    count = flags.DEFINE_integer(
        "num_processes", None, f"Processes in the run (default ${distributed.ENV_NUM_PROCESSES})."
    )
    pid = flags.DEFINE_integer(
        "process_id", None, f"This process's index (default ${distributed.ENV_PROCESS_ID})."
    )
    return lambda: distributed.initialize_distributed(address.value, count.value, pid.value)


def define_compilation_cache_flag() -> Callable[[], str | None]:
    """Define --compilation_cache_dir; returns the function that applies it (call in main)."""
    flag = flags.DEFINE_string(
        "compilation_cache_dir",
        os.environ.get(compilation_cache.ENV, compilation_cache.DEFAULT_DIR),
        "JAX persistent compilation cache directory ('' = off); default $"
        + compilation_cache.ENV
        + " or "
        + compilation_cache.DEFAULT_DIR,
    )
    return lambda: compilation_cache.enable(flag.value)
