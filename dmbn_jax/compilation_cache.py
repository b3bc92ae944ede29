"""JAX's persistent compilation cache for the command-line entry points.

MJX rollouts (and, less so, the DMBN train step) take 20-30 s to compile on a GPU, longer than
the work they do for a 100-episode dataset. With the cache on, a later process with the same
program, shapes, JAX version and device reads the compiled executable from disk instead.

Entry points define --compilation_cache_dir (experiments/flags.py) and call `enable` first
thing in ``main``; libraries never touch the global JAX config themselves.
"""

from __future__ import annotations

import os

import jax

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
