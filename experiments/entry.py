"""How every command ends: its errors as one line, not a traceback.

Each ``experiments/*.py`` command ends with::

    if __name__ == "__main__":
        entry.run(main)

`run` is ``absl.app.run`` around ``main``: an error of the kinds a user can cause (`ERRORS`:
a bad config or input, a path, a permission, a full disk, a workdir in use, an unreadable
checkpoint, a non-finite loss, a simulator that cannot start) prints ``error: <message>`` to
stderr and exits with status 2. So do bad flags (`parse_flags`: an unknown or missing flag, a
``--config.*`` override naming no field, with the nearest one, a config file that is missing
or does not load), before any work. ``--traceback`` (or ``DMBN_DEBUG=1``) lets it propagate
with its full trace instead. A training stopped by SIGTERM or SIGINT (Ctrl-C; a checkpoint
saved first, training/loop.py) prints its message and exits with 128 + the signal (143, 130),
as a process killed by it would. Anything else is a bug and keeps its traceback. ``main``
itself is left as it is, so tests call it and see the exceptions.
"""

from __future__ import annotations

import difflib
import functools
import os
import signal
import sys
from collections.abc import Callable, Mapping, Sequence
from typing import Any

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
    """--traceback, or $DMBN_DEBUG set to anything but '' / '0' (before the flags are parsed:
    --traceback among the arguments)."""
    flag = TRACEBACK.value if flags.FLAGS.is_parsed() else "--traceback" in sys.argv[1:]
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
        except KeyboardInterrupt:  # Ctrl-C outside a training loop (which saves and stops)
            if show_traceback():
                raise
            print("error: interrupted (Ctrl-C)", file=sys.stderr)
            sys.exit(128 + signal.SIGINT)
        except Exception as err:  # noqa: BLE001 (sorted below: user errors vs bugs)
            if _is(err, "dmbn_jax.training.loop", "TrainingInterrupted"):
                print(f"error: {err}", file=sys.stderr)
                sys.exit(128 + err.signum)
            if show_traceback() or not user_error(err):
                raise
            print(f"error: {message(err)}", file=sys.stderr)
            sys.exit(EXIT_ERROR)

    return wrapper


def _fail(text: str) -> None:
    print(f"error: {text}", file=sys.stderr)
    sys.exit(EXIT_ERROR)


def _is_config_flag(name: str) -> bool:  # an ml_collections config-file flag
    return name in flags.FLAGS and type(flags.FLAGS[name]).__name__ == "_ConfigFlag"


def _config_flags(argv: Sequence[str]) -> dict[str, str]:
    """Config-file flags given in ``argv`` (name -> value, e.g. {'config': 'x.py:arg'};
    ``--config x.py`` too)."""
    out = {}
    for i, arg in enumerate(argv[1:], start=1):
        name, eq, value = arg.lstrip("-").partition("=")
        if "." not in name and _is_config_flag(name) and (eq or i + 1 < len(argv)):
            out[name] = value if eq else argv[i + 1]
    return out


def unknown_field(config, path: str, flag: str = "config") -> str | None:
    """What is wrong with the override ``--<flag>.<path>`` of ``config`` (None: every segment
    of the dotted ``path`` exists), naming the nearest valid key."""
    node, done = config, []
    for part in path.split("."):
        keys = list(node.keys()) if hasattr(node, "keys") else []
        if part in keys:
            node, done = node[part], [*done, part]
            continue
        where = ".".join(done) or "the config"
        if not keys:
            return f"{where} is a value ({type(node).__name__}), not a section"
        near = difflib.get_close_matches(part, [str(k) for k in keys], n=1, cutoff=0.5)
        rest = path.split(".")[len(done) + 1 :]
        if near:
            key = ".".join([*done, near[0], *rest])
            return f"no field {part!r} in {where}; did you mean --{flag}.{key}?"
        return f"no field {part!r} in {where}; its fields: {', '.join(sorted(map(str, keys)))}"
    return None


ConfigFiles = Mapping[str, tuple[str, Callable[[], Any]]]  # flag -> (its file, its loader)


def override_message(argv: Sequence[str], configs: ConfigFiles) -> str | None:
    """The one line for a ``--<config>.<path>=...`` override in ``argv`` that names no field
    of its config (None: none found). ``configs``: each config flag's file and a function
    loading it."""
    for arg in argv[1:]:
        name = arg.lstrip("-").partition("=")[0]
        base, _, path = name.partition(".")
        if not path or base not in configs:
            continue
        file, load = configs[base]
        try:
            config = load()
        except Exception:  # noqa: BLE001 (its own error is reported instead)
            return None
        problem = unknown_field(config, path, base)
        if problem:
            return f"--{name}: {problem} (see get_config() in {file.partition(':')[0]})"
    return None


def exit_on_override_error(err: Exception, configs: ConfigFiles) -> None:
    """For a config flag defined with a default file (ml_collections applies the command
    line's overrides to it as the flag is defined, at the command's import): a bad override is
    one ``error:`` line, status 2 (--traceback / $DMBN_DEBUG: the trace); else ``err`` goes on."""
    text = None if show_traceback() else override_message(sys.argv, configs)
    if text is None:
        raise err
    _fail(text)


def _flag_message(err: Exception) -> str:
    """One line for absl's flag errors (their text may embed a config file's traceback)."""
    text = str(err).strip()
    if "must have a value other than None" in text:
        name = text.split("=", 1)[0].removeprefix("flag ").strip()
        return f"{name} is required"
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    head = lines[0].removesuffix(" Error whilst parsing config file:") if lines else text
    if len(lines) > 1 and "Traceback" in text:  # a config file that failed: its last line
        head = head.rstrip(":") + f": the config file failed to load ({lines[-1]})"
        if "positional argument" in lines[-1]:
            head += "; the part after ':' is passed to its get_config()"
    return head


def parse_flags(argv: list[str]) -> list[str]:
    """``absl.flags.FLAGS(argv)`` whose errors (an unknown or missing flag, a bad value, a
    ``--config.*`` typo, a config file that does not load) print one ``error:`` line and exit
    2; ``--traceback`` / $DMBN_DEBUG: the trace. --help and friends exit as absl makes them."""
    try:
        rest = flags.FLAGS(argv)
        for name in _config_flags(argv):
            flags.FLAGS[name].value  # noqa: B018 (a config file that failed to load raises here)
        return rest
    except (flags.Error, KeyError, AttributeError, TypeError, OSError) as err:
        if show_traceback():
            raise
        if isinstance(err, flags.Error):
            _fail(_flag_message(err))
        given = {
            n: (v, functools.partial(flags.FLAGS[n].parser.parse, v))
            for n, v in _config_flags(argv).items()
        }
        _fail(override_message(argv, given) or message(err).splitlines()[0])
    raise AssertionError("unreachable")


def run(main: Callable[[list[str]], None]) -> None:
    """``absl.app.run(guarded(main))`` with `parse_flags`: the last line of every command.
    --traceback is listed in the command's own --help (a key flag of its main module)."""
    flags.FLAGS.register_key_flag_for_module(sys.argv[0], flags.FLAGS["traceback"])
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
