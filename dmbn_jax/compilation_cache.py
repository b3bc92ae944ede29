"""JAX's persistent compilation cache for the command-line entry points.

MJX rollouts (and, less so, the DMBN train step) take 20-30 s to compile on a GPU, longer than
the work they do for a 100-episode dataset. With the cache on, a later process with the same
program, shapes, JAX version and device reads the compiled executable from disk instead.

Entry points call ``define_flag()`` at import and the returned function first thing in
``main``; libraries never touch the global JAX config themselves.
"""

from __future__ import annotations

import os
from collections.abc import Callable

import jax
from absl import flags

DEFAULT_DIR = "~/.cache/dmbn_jax/jax"
ENV = "JAX_COMPILATION_CACHE_DIR"  # JAX's own variable: if set, it wins over the flag default


def enable(path: str, min_compile_secs: float = 1.0) -> str | None:
    """Caches every compilation that takes >= ``min_compile_secs`` under ``path``.

    '' disables the cache. Returns the absolute directory used (None when disabled).
    """
    if not path:
        jax.config.update("jax_enable_compilation_cache", False)
        return None
    path = os.path.abspath(os.path.expanduser(path))
    os.makedirs(path, exist_ok=True)
    jax.config.update("jax_enable_compilation_cache", True)
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_secs))
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path


def define_flag() -> Callable[[], str | None]:
    """Defines --compilation_cache_dir; returns the function that applies it (call in main)."""
    flag = flags.DEFINE_string(
        "compilation_cache_dir",
        os.environ.get(ENV, DEFAULT_DIR),
        "JAX persistent compilation cache directory ('' = off); default $"
        + ENV
        + " or "
        + DEFAULT_DIR,
    )
    return lambda: enable(flag.value)
