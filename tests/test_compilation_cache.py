"""The persistent compilation cache used by the entry points (in subprocesses: global config)."""

import os
import subprocess
import sys

import jax

from dmbn_jax import compilation_cache

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPT = """
import sys, jax, jax.numpy as jnp
from dmbn_jax import compilation_cache
print(compilation_cache.enable(sys.argv[1], min_compile_secs=0))
jax.jit(lambda x: jnp.sin(x) * 2 + jnp.cos(x))(jnp.ones(3)).block_until_ready()
"""


def _run(cache_dir: str) -> str:
    env = {**os.environ, "PYTHONPATH": REPO}
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT, cache_dir], env=env, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    return out.stdout.strip().splitlines()[-1]


def test_cache_is_written_then_reused(tmp_path):
    cache = tmp_path / "cache"
    assert _run(str(cache)) == str(cache)
    entries = sorted(os.listdir(cache))
    assert entries, "no compiled executable was cached"
    _run(str(cache))  # the same program again: read, not compiled and written anew
    assert sorted(os.listdir(cache)) == entries


def test_empty_path_disables(tmp_path):
    assert _run("") == "None"
    before = jax.config.jax_enable_compilation_cache
    try:
        assert compilation_cache.enable("") is None
        assert not jax.config.jax_enable_compilation_cache
    finally:
        jax.config.update("jax_enable_compilation_cache", before)
