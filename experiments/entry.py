"""How every command ends: its errors as one line, not a traceback.

Each ``experiments/*.py`` command ends with::

    if __name__ == "__main__":
        entry.run(main)

`run` is ``absl.app.run`` around ``main``: an error of the kinds a user can cause (`ERRORS`:
a bad config or input, a path, a permission, a full disk, a workdir in use, an unreadable
checkpoint, a non-finite loss, a simulator that cannot start) prints ``error: <message>`` to
stderr and exits with status 2, as does a flag absl cannot parse. ``--traceback`` (or
``DMBN_DEBUG=1``) lets it propagate with its full trace instead. A training stopped by
SIGTERM (a checkpoint saved first, training/loop.py) prints its message and exits with 128 +
the signal (143), as a process killed by it would. Anything else is a bug and keeps its
traceback. ``main`` itself is left as it is, so tests call it and see the exceptions.
"""

from __future__ import annotations

import functools
import os
import sys
from collections.abc import Callable

from absl import app, flags

from dmbn_jax.io.locks import WorkdirInUseError

EXIT_ERROR = 2
ENV_DEBUG = "DMBN_DEBUG"

TRACEBACK = flags.DEFINE_bool(
    "traceback", False, f"On an error, show the full Python traceback (also ${ENV_DEBUG}=1)."
)


class SimulatorError(RuntimeError):
    """The simulator cannot be loaded (e.g. an unusable MUJOCO_GL)."""


ERRORS: tuple[type[BaseException], ...] = (
    ValueError,  # bad configs and inputs (the project's checks raise ValueError subclasses)
    OSError,  # paths, permissions, a read-only or full disk
    FloatingPointError,  # NonFiniteLossError
    WorkdirInUseError,
    SimulatorError,
)


def _loaded(module: str, name: str) -> type | None:
    return getattr(sys.modules.get(module), name, None)


def show_traceback() -> bool:
    """--traceback, or $DMBN_DEBUG set to anything but '' / '0'."""
    flag = TRACEBACK.value if flags.FLAGS.is_parsed() else False
    return bool(flag) or os.environ.get(ENV_DEBUG, "") not in ("", "0")


def _is(err: BaseException, module: str, name: str) -> bool:
    """isinstance(err, module.name), looked up only if the command loaded that module (a
    command that never imports JAX, e.g. the importer, does not start it to sort errors)."""
    kind = _loaded(module, name)
    return kind is not None and isinstance(err, kind)


def _out_of_memory(err: BaseException) -> bool:
    return _is(err, "jax.errors", "JaxRuntimeError") and "RESOURCE_EXHAUSTED" in str(err)


def user_error(err: BaseException) -> bool:
    """Whether ``err`` is one a user can cause (one line), not a bug (a traceback)."""
    return (
        isinstance(err, ERRORS)
        or _is(err, "dmbn_jax.training.checkpoint", "CheckpointError")
        or _out_of_memory(err)
    )


def message(err: BaseException) -> str:
    """The one line (or short block) a user sees for ``err``."""
    if _out_of_memory(err):
        first = str(err).strip().splitlines()[0]
        return (
            f"out of device memory ({first[:200]}); lower train.batch_size, train.obs_max or "
            "train.num_targets, or use more devices"
        )
    text = str(err).strip() or type(err).__name__
    if isinstance(err, OSError) and not text.startswith("["):
        text = f"{type(err).__name__}: {text}"
    return text


def guarded(main: Callable[[list[str]], None]) -> Callable[[list[str]], None]:
    """``main`` whose user errors end the process with ``error: ...`` and status 2."""

    @functools.wraps(main)
    def wrapper(argv: list[str]) -> None:
        try:
            main(argv)
        except app.UsageError:
            raise  # absl prints the usage line itself
        except Exception as err:  # noqa: BLE001 (sorted below: user errors vs bugs)
            if _is(err, "dmbn_jax.training.loop", "TrainingInterrupted"):
                print(f"error: {err}", file=sys.stderr)
                sys.exit(128 + err.signum)
            if show_traceback() or not user_error(err):
                raise
            print(f"error: {message(err)}", file=sys.stderr)
            sys.exit(EXIT_ERROR)

    return wrapper


def parse_flags(argv: list[str]) -> list[str]:
    """absl's flag parsing, with a bad flag (unknown, or a value it cannot take) printed as
    ``error: ...`` and status 2 like any other user error."""
    try:
        return flags.FLAGS(argv)
    except flags.Error as err:
        print(f"error: {' '.join(str(err).split())} (--helpfull lists the flags)", file=sys.stderr)
        sys.exit(EXIT_ERROR)


def run(main: Callable[[list[str]], None]) -> None:
    """``absl.app.run(guarded(main))``: the last line of every command."""
    app.run(guarded(main), flags_parser=parse_flags)


def import_simulator():
    """``envs.collect`` (which picks MuJoCo's GL backend at import, from MUJOCO_GL); a backend
    that cannot load is a SimulatorError naming it, not a traceback."""
    try:
        from envs import collect  # lazy: mujoco reads MUJOCO_GL when first imported
    except (RuntimeError, ImportError, OSError) as err:
        backend = os.environ.get("MUJOCO_GL", "")
        raise SimulatorError(
            f"cannot load the simulator (MUJOCO_GL={backend or '<unset>'}): {err}. Use "
            "MUJOCO_GL=egl or MUJOCO_GL=osmesa, or leave it unset (BUILD.md, off-screen "
            "rendering)"
        ) from err
    return collect


def simulator_or_exit():
    """`import_simulator` for a command's import time (the collector's config file imports the
    simulator while its flags are defined, before ``main`` runs): a SimulatorError prints its
    one line and exits 2 there (``--traceback`` / $DMBN_DEBUG: the trace)."""
    try:
        return import_simulator()
    except SimulatorError as err:
        if "--traceback" in sys.argv[1:] or os.environ.get(ENV_DEBUG, "") not in ("", "0"):
            raise
        print(f"error: {err}", file=sys.stderr)
        sys.exit(EXIT_ERROR)
