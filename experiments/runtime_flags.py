"""Command-line flags shared by several entry points (absl flags live here, never in the
library): config files read from the repository, multi-process start-up and JAX's persistent
compilation cache.

Each ``define_*`` defines its flags once per process (call it at a command's import) and
returns the function its ``main`` calls first thing.
"""

from __future__ import annotations

import functools
import os
import pathlib
from collections.abc import Callable

from absl import flags
from ml_collections import config_flags

from dmbn_jax import compilation_cache
from dmbn_jax.training import distributed
from experiments import entry

# Flags defined by the functions below belong to the command that calls them (its --help lists
# them), not to this module.
flags.disclaim_key_flags()

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]
CONFIGS = REPO_ROOT / "experiments" / "configs"


def repo_config_path(path: str) -> str:
    """``path`` ('file.py' or 'file.py:arg'), its file taken from the repository root when it is
    relative and not there from the current directory (so `--config=experiments/configs/...`
    works from any directory)."""
    file, sep, arg = str(path).partition(":")
    if file and not os.path.isabs(file) and not os.path.exists(file):
        in_repo = REPO_ROOT / file
        if in_repo.exists():
            file = str(in_repo)
    return file + sep + arg


class _RepoPaths:
    """A config-file flag's parser, given `repo_config_path(path)` instead of ``path``."""

    def __init__(self, parser):
        self._parser = parser

    def parse(self, path):
        resolved = repo_config_path(path)
        file = resolved.partition(":")[0]
        if not os.path.isfile(file):  # ml_collections would report its internal module name
            raise ValueError(
                f"no config file {file!r} (looked in the current directory and in {REPO_ROOT})"
            )
        return self._parser.parse(resolved)

    def __getattr__(self, name):
        return getattr(self._parser, name)


def define_config_flag(name: str, default: str | None, help_string: str) -> flags.FlagHolder:
    """A config-file flag (ml_collections) whose relative paths also resolve from the repository
    (`repo_config_path`); ``--<name>.<field>=...`` overrides fields as usual (one naming no field
    of a default config is an error line here, where ml_collections applies it: entry.py)."""
    try:
        holder = config_flags.DEFINE_config_file(name, default, help_string)
    except (KeyError, AttributeError, TypeError, ValueError) as err:  # a default's override
        file = repo_config_path(default or "")
        parser = config_flags.config_flags.ConfigFileFlagParser(name=name)  # loads, no overrides
        loader = functools.partial(parser.parse, file)
        entry.exit_on_override_error(err, {name: (file, loader)})
    flags.FLAGS[name].parser = _RepoPaths(flags.FLAGS[name].parser)
    return holder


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


def _is_int(text: str) -> bool:
    try:
        int(text)
    except ValueError:
        return False
    return True


def define_int_list(name: str, default: list[str], help_text: str) -> flags.FlagHolder:
    """A comma-separated list flag of integers (its values stay strings); anything else is a
    flag error (``error: ...``, status 2, before the command starts)."""
    holder = flags.DEFINE_list(name, default, help_text)
    flags.register_validator(
        name, lambda v: all(_is_int(x) for x in v), message=f"--{name}: comma-separated integers"
    )
    return holder
