"""Checkpoints with orbax: the last N training states, and the best parameters by a val metric.

Layout under the workdir:
    checkpoints/<step>/{params, state}   last ``keep`` full states (state = step, rng, opt_state)
    best/<step>/{params}                 parameters with the lowest validation metric so far
    config.json                          the run's config (written once, compared on resume)
    dataset.json                         where its dataset is (`record_dataset`)
    damaged_checkpoints/<step>-<id>/     steps that could not be read, set aside on resume

Damage. Orbax does not notice bytes changed inside its files (it restores them silently), so
every saved step also gets ``manifest.sha256.json`` (size and sha256 of each of its files).
Restoring verifies the newest step against it and reads it; a step that fails either is
skipped with a warning naming it, and the newest good one is used (`Checkpointer.restore`,
`restore_params`; 'best' falls back to the latest). A step without a manifest (a run of an
older version, a crash between orbax's commit and the manifest, or a step another process is
saving right now) cannot be verified and is never loaded: an older verified step is used, or
CheckpointError says why none can be. Reading parameters while another process trains in the
workdir (`restore_params`) skips steps that are rotated away mid-read or not yet verified,
without warnings (orbax's 'Metadata file does not exist' included).
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import logging as logging_std
import os
import pathlib
import re
import uuid
from collections.abc import Iterator
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import orbax.checkpoint as ocp
from absl import logging

from dmbn_jax.data.reader import DATASET_RECORD
from dmbn_jax.io.atomic import write_json_atomic, write_text_atomic
from dmbn_jax.training.logging import JSONL_NAME

CHECKPOINT_DIR = "checkpoints"
BEST_DIR = "best"
CONFIG_NAME = "config.json"
DAMAGED_DIR = "damaged_checkpoints"
MANIFEST_NAME = "manifest.sha256.json"
# Keys that may change between an interrupted run and its resumption (length, bookkeeping and
# speed knobs; everything that changes what is learnt must match).
RESUME_MUTABLE_KEYS = (
    "train.steps",
    "train.allow_config_change",
    "train.allow_finished",
    "train.progress",
    "train.log_every",
    "train.eval_every",
    "train.checkpoint_every",
    "train.keep_checkpoints",
    "data.on_device",
    "data.device_fraction",
    "eval.chunk_episodes",
    "figure",
)
# Keys a config may leave out, with the value their absence means (options added after runs
# were saved): a saved run and a resuming config agree whether they spell it or leave it out.
RESUME_DEFAULTS = {"train.flat_optimizer": False}
# Said when a resume changes train.flat_optimizer (dmbn_jax/training/dmbn/optimizer_layout.py).
LAYOUT_HINT = (
    "train.flat_optimizer changes the layout of the saved optimizer state: convert the run's "
    "checkpoints to the other layout first (python -m experiments.convert_checkpoint "
    "--workdir={workdir} --flat_optimizer=true|false).\n"
)


class CheckpointError(RuntimeError):
    """No checkpoint of a workdir could be read (each step's problem is in the message)."""


class ResumeError(ValueError):
    """A workdir cannot be resumed as asked (e.g. it is past the requested train.steps)."""


def _manager(directory: pathlib.Path, items: tuple[str, ...], **options) -> ocp.CheckpointManager:
    opts = ocp.CheckpointManagerOptions(create=True, enable_async_checkpointing=False, **options)
    return ocp.CheckpointManager(directory.absolute(), options=opts, item_names=items)


class Checkpointer:
    """Saves and restores training states and best parameters of one workdir."""

    def __init__(self, workdir: str | os.PathLike, keep: int = 3):
        if keep < 1:
            raise ValueError(f"keep must be >= 1, got {keep}")
        self.workdir = pathlib.Path(workdir)
        self.damaged: list[tuple[ocp.CheckpointManager, int]] = []  # steps found unreadable
        self._last = _manager(self.workdir / CHECKPOINT_DIR, ("params", "state"), max_to_keep=keep)
        self._best = _manager(
            self.workdir / BEST_DIR,
            ("params",),
            max_to_keep=1,
            best_fn=lambda m: m["value"],
            best_mode="min",
        )

    def latest_step(self) -> int | None:
        return self._last.latest_step()

    def best_step(self) -> int | None:
        return self._best.best_step()

    def all_steps(self) -> list[int]:
        return list(self._last.all_steps())

    def save(self, state) -> None:
        """Save a TrainState (params, opt_state, step, rng) at its step."""
        step = int(jax.device_get(state.step))
        if step in self._last.all_steps():
            return
        with _saving(self._last, step):
            self._last.save(
                step,
                args=ocp.args.Composite(
                    params=ocp.args.StandardSave(state.params),
                    state=ocp.args.StandardSave(_state_tree(state)),
                ),
            )
            self._last.wait_until_finished()
            _write_manifest(self._last, step)

    def save_best(self, step: int, params: Any, value: float) -> bool:
        """Keep ``params`` if ``value`` (lower is better) beats the best so far; True if kept."""
        if not np.isfinite(value):
            return False
        best = self._best.best_step()
        if best is not None:
            best_value = self._best_value()
            if best_value is not None and value >= best_value:
                return False
        if step in self._best.all_steps():
            return False
        with _saving(self._best, int(step)):
            self._best.save(
                int(step),
                args=ocp.args.Composite(params=ocp.args.StandardSave(params)),
                metrics={"value": float(value)},
            )
            self._best.wait_until_finished()
            _write_manifest(self._best, int(step))
        return True

    def best_value(self) -> float | None:
        return self._best_value()

    def _best_value(self) -> float | None:
        step = self._best.best_step()
        if step is None:
            return None
        metrics = self._best.metrics(step)
        return None if metrics is None else float(metrics["value"])

    def restore(self, template, step: int | None = None):
        """Restore a full TrainState shaped like ``template``: the newest readable step (each
        damaged newer one is skipped with a warning and listed in ``self.damaged``), or exactly
        ``step`` (CheckpointError if it cannot be read)."""
        steps = sorted(self.all_steps(), reverse=True) if step is None else [step]
        if not steps:
            raise FileNotFoundError(f"no checkpoint under {self.workdir / CHECKPOINT_DIR}")

        def read(s):
            return self._last.restore(
                s,
                args=ocp.args.Composite(
                    params=ocp.args.StandardRestore(_abstract(template.params)),
                    state=ocp.args.StandardRestore(_abstract(_state_tree(template))),
                ),
            )

        _, restored = self._first_readable(self._last, steps, read, "checkpoint")
        tree = _like(_state_tree(template), restored["state"])
        return template.replace(
            params=_like(template.params, restored["params"]),
            opt_state=tree["opt_state"],
            step=tree["step"],
            rng=tree["rng"],
        )

    def restore_params(self, template_params, which: str = "best"):
        """(step, params): ``which`` = 'best' (falls back to latest if there is none or it
        cannot be read) or 'latest' (the newest readable step)."""
        if which not in ("best", "latest"):
            raise ValueError(f"which must be 'best' or 'latest', got {which!r}")

        def reader(manager):
            def read(s):
                params = ocp.args.StandardRestore(_abstract(template_params))
                return manager.restore(s, args=ocp.args.Composite(params=params))["params"]

            return read

        with quiet_orbax():
            best = self._best.best_step()
            if which == "best" and best is not None:
                try:
                    return self._first_readable(
                        self._best, [best], reader(self._best), "best", reader=True
                    )
                except CheckpointError as err:  # damaged: say so; being saved: quietly
                    if pathlib.Path(self._best.directory, str(best), MANIFEST_NAME).is_file():
                        logging.warning("%s; using the latest checkpoint instead", err)
            steps = sorted(self.all_steps(), reverse=True)
            if not steps:
                raise FileNotFoundError(f"no checkpoint under {self.workdir}")
            return self._first_readable(
                self._last, steps, reader(self._last), "checkpoint", reader=True
            )

    def _first_readable(self, manager, steps, read, what: str, reader: bool = False):
        """(step, read(step)) of the first of ``steps`` that verifies and reads; warns about
        each one skipped (kept in self.damaged); CheckpointError if none does. A step that
        vanishes while it is read was rotated away by a training that saves: skipped without
        a warning. ``reader`` (restoring parameters, perhaps while another process trains):
        a step without its manifest (just saved, its manifest not yet written) is skipped
        without a warning too, and not set aside."""
        problems = []
        for s in steps:
            step_dir = pathlib.Path(manager.directory) / str(s)
            problem = verify_step(manager, s)
            if problem is None:
                try:
                    return s, read(s)
                except Exception as err:  # noqa: BLE001 (orbax/tensorstore raise many types)
                    problem = _first_line(err)
                    if not step_dir.is_dir():
                        problems.append(f"step {s}: removed while it was read")
                        continue
            problems.append(f"step {s}: {problem}")
            if reader and not (step_dir / MANIFEST_NAME).is_file():
                continue
            self.damaged.append((manager, s))
            if s != steps[-1]:
                logging.warning(
                    "%s step %d of %s cannot be read (%s); trying step %d",
                    what,
                    s,
                    self.workdir,
                    problem,
                    steps[steps.index(s) + 1],
                )
        hint = " (to train afresh, use another --workdir)" if manager is self._last else ""
        raise CheckpointError(f"no readable {what} in {self.workdir}: {'; '.join(problems)}{hint}")

    def set_aside_damaged(self) -> list[pathlib.Path]:
        """Move the steps found damaged, and a best step that fails its manifest, to
        <workdir>/damaged_checkpoints/ (kept, not deleted), so that training can save those
        steps again. Returns where they went."""
        best = self._best.best_step()
        if best is not None and (self._best, best) not in self.damaged:
            problem = verify_step(self._best, best)
            if problem is not None:
                logging.warning("best step %d of %s is damaged (%s)", best, self.workdir, problem)
                self.damaged.append((self._best, best))
        moved = []
        for manager, s in self.damaged:
            src = pathlib.Path(manager.directory) / str(s)
            if not src.is_dir():
                continue
            dest = self.workdir / DAMAGED_DIR / f"{pathlib.Path(manager.directory).name}-{s}-"
            dest = dest.with_name(dest.name + uuid.uuid4().hex[:8])
            dest.parent.mkdir(parents=True, exist_ok=True)
            os.rename(src, dest)
            moved.append(dest)
            logging.warning("moved the damaged step %d of %s to %s", s, self.workdir, dest)
        self.damaged = []
        if moved:
            self._last.reload()
            self._best.reload()
        return moved

    def close(self) -> None:
        self._last.close()
        self._best.close()


class _DropMessages(logging_std.Filter):
    def __init__(self, texts: tuple[str, ...]):
        super().__init__()
        self.texts = texts

    def filter(self, record: logging_std.LogRecord) -> bool:
        return not any(t in record.getMessage() for t in self.texts)


@contextlib.contextmanager
def quiet_orbax() -> Iterator[None]:
    """Hide orbax's warnings about steps that are being written or removed ('Metadata file
    does not exist', ...) while a workdir is read, perhaps as another process trains in it:
    a reader skips such steps itself."""
    drop = _DropMessages(("Metadata file does not exist", "does not exist or is not a directory"))
    logger = logging_std.getLogger("absl")
    logger.addFilter(drop)
    try:
        yield
    finally:
        logger.removeFilter(drop)


# tensorstore reports a failed write as ValueError('...: <strerror> [os_error_code=<errno>]')
_OS_ERROR_CODE = re.compile(r"\[os_error_code='?(\d+)'?\]")


@contextlib.contextmanager
def _saving(manager: ocp.CheckpointManager, step: int) -> Iterator[None]:
    """A save whose failure to write (a full disk, a permission) is one OSError naming the
    directory and step, the steps saved before it kept; orbax's thread traces stay out of it
    (the command shows them with --traceback: the cause is chained)."""
    try:
        yield
    except (OSError, ValueError) as err:
        code = err.errno if isinstance(err, OSError) else None
        found = _OS_ERROR_CODE.search(str(err))
        code = code or (int(found.group(1)) if found else None)
        if code is None:
            raise
        where = pathlib.Path(manager.directory)
        kept = [s for s in manager.all_steps() if s != step]
        last = f"step {max(kept)} is kept" if kept else "no earlier step was saved"
        hint = "free space and run again to resume" if code == errno.ENOSPC else "run again"
        raise OSError(
            code,
            f"cannot save step {step} in {where}: {os.strerror(code)} ({last}; {hint})",
        ) from err


def _state_tree(state) -> dict:
    return {"step": state.step, "rng": state.rng, "opt_state": state.opt_state}


def _like(template, restored):
    """Restored leaves with the template's dtypes, as uncommitted arrays like a fresh state's,
    so that jitted functions see identical argument types and do not recompile."""
    return jax.tree.map(lambda t, r: jnp.asarray(np.asarray(r), dtype=t.dtype), template, restored)


def _abstract(tree):
    """Restore targets: shape, dtype and sharding of each leaf. A leaf without a sharding (e.g.
    from jax.eval_shape) gets this process's first device, never the saving run's devices,
    which may not exist here (another device count, or process count)."""
    local = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])

    def target(x):
        x = ocp.utils.to_shape_dtype_struct(x)
        if getattr(x, "sharding", None) is None:
            x = jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=local)
        return x

    return jax.tree.map(target, tree)


def _first_line(err: BaseException, limit: int = 300) -> str:
    text = str(err).strip().splitlines()
    line = text[0] if text else ""
    return f"{type(err).__name__}: {line[:limit]}"


def _step_files(step_dir: pathlib.Path) -> dict[str, pathlib.Path]:
    return {
        p.relative_to(step_dir).as_posix(): p
        for p in sorted(step_dir.rglob("*"))
        if p.is_file() and p.name != MANIFEST_NAME
    }


def _sha256(path: pathlib.Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(1 << 20):
            digest.update(chunk)
    return digest.hexdigest()


def _write_manifest(manager: ocp.CheckpointManager, step: int) -> None:
    """Size and sha256 of every file of a saved step, beside them (process 0 writes it)."""
    if jax.process_index() != 0:
        return
    step_dir = pathlib.Path(manager.directory) / str(step)
    files = {
        name: {"bytes": p.stat().st_size, "sha256": _sha256(p)}
        for name, p in _step_files(step_dir).items()
    }
    write_json_atomic(step_dir / MANIFEST_NAME, {"step": int(step), "files": files})


def verify_step(manager: ocp.CheckpointManager, step: int) -> str | None:
    """What is wrong with a saved step's files per its manifest (None: all match). A step
    without a manifest cannot be verified, so it is not read (its problem says why)."""
    step_dir = pathlib.Path(manager.directory) / str(step)
    path = step_dir / MANIFEST_NAME
    if not step_dir.is_dir():
        return "removed (rotated away by a training that saves)"
    if not path.is_file():
        return (
            f"no {MANIFEST_NAME} to verify its files against (saved by a version without "
            "manifests, or stopped between saving and verifying), so it is not loaded"
        )
    try:
        files = json.loads(path.read_text())["files"]
    except (OSError, ValueError, KeyError, TypeError) as err:
        return f"unreadable {MANIFEST_NAME} ({err})"
    on_disk = _step_files(step_dir)
    for name, want in files.items():
        p = on_disk.get(name)
        if p is None:
            return f"{name} is missing"
        if p.stat().st_size != want["bytes"]:
            return f"{name} has {p.stat().st_size} bytes, {want['bytes']} were saved"
        if _sha256(p) != want["sha256"]:
            return f"{name} differs from what was saved (sha256)"
    return None


def saved_step(workdir: str | os.PathLike) -> int | None:
    """The newest step saved under <workdir>/checkpoints (from the directory names; None if
    none), without opening any checkpoint."""
    path = pathlib.Path(workdir) / CHECKPOINT_DIR
    if not path.is_dir():
        return None
    steps = [int(p.name) for p in path.iterdir() if p.is_dir() and p.name.isdigit()]
    return max(steps) if steps else None


def resume_files(workdir: str | os.PathLike) -> list[pathlib.Path]:
    """The files a resume of ``workdir`` on another machine needs: config.json, dataset.json
    and metrics.jsonl (where present) and every file of the newest saved step and of the newest
    best step (not older steps, TensorBoard events or figures). [] without a checkpoint."""
    workdir = pathlib.Path(workdir)
    step = saved_step(workdir)
    if step is None:
        return []
    files = [workdir / n for n in (CONFIG_NAME, DATASET_RECORD, JSONL_NAME)]
    files = [f for f in files if f.is_file()]
    steps = [workdir / CHECKPOINT_DIR / str(step)]
    best = workdir / BEST_DIR
    if best.is_dir() and (kept := [int(p.name) for p in best.iterdir() if p.name.isdigit()]):
        steps.append(best / str(max(kept)))
    for d in steps:
        files += sorted(p for p in d.rglob("*") if p.is_file())
    return files


def has_checkpoint(workdir: str | os.PathLike) -> bool:
    path = pathlib.Path(workdir) / CHECKPOINT_DIR
    return path.is_dir() and any(p.name.isdigit() for p in path.iterdir())


# --- the run's config --------------------------------------------------------------------------


def config_to_dict(config: ml_collections.ConfigDict) -> dict:
    """JSON-compatible dict of a config (tuples become lists)."""
    return json.loads(config.to_json())


def save_config(workdir: str | os.PathLike, config: ml_collections.ConfigDict) -> pathlib.Path:
    """Write ``<workdir>/config.json`` atomically (unique temp file, fsync, rename)."""
    path = pathlib.Path(workdir) / CONFIG_NAME
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_text_atomic(
        path, json.dumps(config_to_dict(config), indent=2, sort_keys=True) + "\n"
    )


def record_dataset(workdir: str | os.PathLike, dataset: str | os.PathLike) -> pathlib.Path:
    """Write ``<workdir>/dataset.json``: where the run's dataset is (relative when it is inside
    the workdir, so the two move together), so that ``load_dataset(workdir)`` finds it."""
    workdir, dataset = pathlib.Path(workdir), pathlib.Path(dataset).absolute()
    try:
        where = dataset.relative_to(workdir.absolute())
    except ValueError:
        where = dataset
    return write_json_atomic(workdir / DATASET_RECORD, {"path": str(where)})


def _read_config_json(path: pathlib.Path) -> dict:
    """A config.json's dict; ValueError naming the file if it is not a JSON object."""
    try:
        tree = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(
            f"{path} is not valid JSON ({err}); it is the run's config: restore it from a copy, "
            "or use another --workdir"
        ) from None
    if not isinstance(tree, dict):
        raise ValueError(f"{path} does not hold a config (a JSON object)")
    missing = [k for k in ("model", "train") if not isinstance(tree.get(k), dict)]
    if missing:
        raise ValueError(
            f"{path} holds no run config (no {' or '.join(missing)} section); it is the run's "
            "config: restore it from a copy, or use another --workdir"
        )
    return tree


def load_config(workdir: str | os.PathLike) -> ml_collections.ConfigDict:
    """The config a workdir was trained with (lists in it stay lists; shapes compare as values)."""
    path = pathlib.Path(workdir) / CONFIG_NAME
    if not path.is_file():
        raise FileNotFoundError(f"no {CONFIG_NAME} in {workdir}: not a training workdir")
    return ml_collections.ConfigDict(_tuplify(_read_config_json(path)))


def config_from_json(text: str) -> ml_collections.ConfigDict:
    """ConfigDict from JSON (lists become tuples, as configs hold shapes and feature lists)."""
    return ml_collections.ConfigDict(_tuplify(json.loads(text)))


def _tuplify(tree):
    """Lists -> tuples (configs use tuples for shapes and feature lists)."""
    if isinstance(tree, dict):
        return {k: _tuplify(v) for k, v in tree.items()}
    if isinstance(tree, list):
        return tuple(_tuplify(v) for v in tree)
    return tree


def config_differences(
    old: dict, new: dict, ignore: tuple[str, ...] = (), prefix: str = ""
) -> list[str]:
    """Dotted keys whose values differ between two config dicts (``ignore``: dotted keys)."""
    diffs = []
    for key in sorted(set(old) | set(new)):
        dotted = f"{prefix}{key}"
        if dotted in ignore:
            continue
        a, b = old.get(key, "<missing>"), new.get(key, "<missing>")
        if isinstance(a, dict) and isinstance(b, dict):
            diffs += config_differences(a, b, ignore, dotted + ".")
        elif a != b:
            diffs.append(f"{dotted}: {a!r} -> {b!r}")
    return diffs


def with_resume_defaults(tree: dict) -> dict:
    """A copy of a config dict with each RESUME_DEFAULTS key that it leaves out filled in."""
    tree = json.loads(json.dumps(tree))
    for dotted, value in RESUME_DEFAULTS.items():
        *sections, key = dotted.split(".")
        node = tree
        for section in sections:
            node = node.get(section) if isinstance(node, dict) else None
        if isinstance(node, dict):
            node.setdefault(key, value)
    return tree


def has_saved_run(workdir: str | os.PathLike) -> bool:
    """Whether a workdir holds anything a resume would continue (a checkpoint or best step)."""
    best = pathlib.Path(workdir) / BEST_DIR
    return has_checkpoint(workdir) or (
        best.is_dir() and any(p.name.isdigit() for p in best.iterdir())
    )


def check_resume_config(
    workdir: str | os.PathLike, config: ml_collections.ConfigDict, total_steps: int | None = None
) -> bool:
    """True if workdir holds a run to resume. ValueError if its config differs (unless
    config.train.allow_config_change) in a key outside RESUME_MUTABLE_KEYS (a RESUME_DEFAULTS
    key left out counts as its default); ResumeError if it was saved past ``total_steps``
    (default config.train.steps when > 0) unless config.train.allow_finished.

    A config.json with no checkpoint beside it (a run that failed before its first save) binds
    nothing: the run starts afresh with the new config (a warning says so)."""
    path = pathlib.Path(workdir) / CONFIG_NAME
    if not path.is_file():
        if has_saved_run(workdir):
            raise ResumeError(
                f"workdir {workdir} holds checkpoints but no {CONFIG_NAME}, so it cannot be "
                f"resumed: put its {CONFIG_NAME} back, or use another --workdir"
            )
        return False
    old = with_resume_defaults(_read_config_json(path))
    new = with_resume_defaults(config_to_dict(config))
    if not has_saved_run(workdir):
        if config_differences(old, new, ignore=RESUME_MUTABLE_KEYS):
            logging.warning(
                "%s holds no checkpoint: starting afresh with the new config (its %s is replaced)",
                workdir,
                CONFIG_NAME,
            )
        return False
    diffs = config_differences(old, new, ignore=RESUME_MUTABLE_KEYS)
    if diffs and not config.train.get("allow_config_change", False):
        shown = "\n  ".join(diffs[:20])
        layout = any(d.startswith("train.flat_optimizer:") for d in diffs)
        raise ValueError(
            f"workdir {workdir} holds a run with a different config:\n  {shown}\n"
            + (LAYOUT_HINT.format(workdir=workdir) if layout else "")
            + "Use another --workdir, or set --config.train.allow_config_change=True to resume "
            "with the new config anyway."
        )
    if total_steps is None and int(config.train.get("steps", 0) or 0) > 0:
        total_steps = int(config.train.steps)
    check_not_past(workdir, total_steps, config)
    return True


def check_not_past(
    workdir: str | os.PathLike, total_steps: int | None, config: ml_collections.ConfigDict
) -> None:
    """ResumeError if ``workdir`` was saved at a step past ``total_steps`` (None: no check),
    unless config.train.allow_finished (then the saved model is used as it is)."""
    saved = saved_step(workdir)
    if total_steps is None or saved is None or saved <= total_steps:
        return
    if config.train.get("allow_finished", False):
        logging.warning(
            "%s was trained to step %d, past train.steps=%d: using it as it is",
            workdir,
            saved,
            total_steps,
        )
        return
    raise ResumeError(
        f"workdir {workdir} holds a run trained to step {saved}, past the requested "
        f"train.steps={total_steps}; it would return the step-{saved} model, not a "
        f"{total_steps}-step one. Use another --workdir for a shorter run, or pass "
        "--config.train.allow_finished=True to use the trained model as it is."
    )
