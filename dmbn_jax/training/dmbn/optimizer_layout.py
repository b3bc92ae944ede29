"""A DMBN training workdir converted between the two optimizer layouts of train.flat_optimizer.

The tree layout (the default) keeps Adam's moments mu and nu as trees shaped like the
parameters; the flat layout (``optax.flatten``, train_state.make_optimizer) keeps each as one
vector: the parameter leaves in ``jax.tree.flatten`` order, each raveled row-major and
concatenated. ``jax.flatten_util.ravel_pytree`` lays a tree out exactly so (for leaves of one
dtype, as the parameters all are float32), so raveling and unraveling the moments with it is
exact: a converted state is bit for bit the one a run in the other layout would hold, and a
resumed run continues as a run trained in that layout from the converted step would. Everything
else of a checkpoint (params, step, rng, Adam's count) is copied as it is.

`convert_workdir(workdir, flat, out=None)` converts every checkpoint step (a step that does
not verify or read is left out, with a warning naming it), copies the rest of the run (best
parameters, which hold no optimizer state, metrics, logs, figures; the dataset files the run
records inside its workdir are hard-linked where the filesystem allows), and sets
train.flat_optimizer in its config.json, so that the resume check accepts a config of the new
layout. ``out`` None: the workdir is replaced by its converted copy; else the copy goes to
``out`` and the workdir is left as it is. Either way the copy is built in a hidden sibling of
the output and renamed into place when complete (io/atomic.py), under the locks of both
directories (no training may run there meanwhile). Bad input is one error before any work:
not a training workdir, not a DMBN run, already in the asked layout, no checkpoint, an
existing ``out`` without ``overwrite``.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import shutil
from collections.abc import Sequence

import jax
import ml_collections
from absl import logging
from jax.flatten_util import ravel_pytree

from dmbn_jax.data.reader import recorded_dataset
from dmbn_jax.data.schema import DatasetError
from dmbn_jax.io import locks
from dmbn_jax.io.atomic import TMP_TAG, clean_leftovers, fsync_dir, replace_dir, sibling
from dmbn_jax.training import checkpoint as ckpt_lib
from dmbn_jax.training.dmbn.trainer import build_programs, initial_state
from dmbn_jax.training.train_state import TrainState

LAYOUTS = {False: "tree", True: "flat"}
# Left out of the copy: rebuilt (checkpoints), or old-layout steps set aside as damaged.
NOT_COPIED = (ckpt_lib.CHECKPOINT_DIR, ckpt_lib.DAMAGED_DIR)


@dataclasses.dataclass(frozen=True)
class Conversion:
    """What `convert_workdir` did: the steps converted, the problems of those left out, the
    best step copied (None: none)."""

    workdir: pathlib.Path
    out: pathlib.Path
    flat: bool
    steps: tuple[int, ...]
    skipped: tuple[str, ...]
    best_step: int | None


def is_flat(config: ml_collections.ConfigDict) -> bool:
    """The optimizer layout of a run's config (absent: the tree layout)."""
    return bool(config.train.get("flat_optimizer", False))


def convert_opt_state(opt_state, target, params, flat: bool):
    """``opt_state`` in the other layout, shaped like ``target`` (that layout's state, arrays or
    jax.ShapeDtypeStruct): each subtree shaped like ``params`` (mu, nu) raveled into one vector
    (``flat``) or each vector of that length unraveled into such a tree, the rest as it is.
    ValueError if the result is not shaped like ``target``."""
    shape = jax.tree.structure(params)
    unravel = ravel_pytree(params)[1]

    def is_moments(tree) -> bool:
        return jax.tree.structure(tree) == shape

    # The flat layout's tree is a prefix of the tree layout's: map over it.
    try:
        if flat:
            out = jax.tree.map(
                lambda _, s: ravel_pytree(s)[0] if is_moments(s) else s, target, opt_state
            )
        else:
            out = jax.tree.map(lambda s, t: unravel(s) if is_moments(t) else s, opt_state, target)
    except (ValueError, TypeError) as err:
        layout = LAYOUTS[flat]
        raise ValueError(f"the optimizer state does not fit the {layout} layout: {err}") from None
    _check_like(out, target, LAYOUTS[flat])
    return out


def _check_like(tree, target, layout: str) -> None:
    got = jax.tree.map(lambda x: (tuple(x.shape), str(x.dtype)), tree)
    want = jax.tree.map(lambda x: (tuple(x.shape), str(x.dtype)), target)
    if got != want:
        raise ValueError(f"the converted optimizer state does not fit the {layout} layout")


def convert_state(state: TrainState, target: TrainState, flat: bool) -> TrainState:
    """``state`` with its optimizer state in ``target``'s layout (params, step, rng kept)."""
    opt_state = convert_opt_state(state.opt_state, target.opt_state, state.params, flat)
    return state.replace(opt_state=opt_state, tx=target.tx)


def state_template(config: ml_collections.ConfigDict) -> TrainState:
    """The shapes of a run's step-0 state (jax.ShapeDtypeStruct leaves; nothing is compiled)."""
    programs = build_programs(config)
    return jax.eval_shape(lambda: initial_state(config, programs))


def with_layout(config: ml_collections.ConfigDict, flat: bool) -> ml_collections.ConfigDict:
    config = ml_collections.ConfigDict(config.to_dict())
    config.train.flat_optimizer = bool(flat)
    return config


def check_conversion(
    workdir: str | os.PathLike, flat: bool, out: str | os.PathLike | None, overwrite: bool
) -> tuple[ml_collections.ConfigDict, pathlib.Path]:
    """(the run's config, the output directory) if the conversion may start; else the one
    error that says why not (FileNotFoundError, FileExistsError, ValueError)."""
    workdir = pathlib.Path(workdir)
    if not workdir.is_dir():
        raise FileNotFoundError(f"{workdir} is not a training workdir (no such directory)")
    config = ckpt_lib.load_config(workdir)  # 'not a training workdir' without its config.json
    name = str(config.model.get("name", "dmbn"))
    if name != "dmbn":
        raise ValueError(f"{workdir} holds a {name!r} run; only DMBN runs have two layouts")
    if is_flat(config) == bool(flat):
        raise ValueError(
            f"{workdir} is already in the {LAYOUTS[bool(flat)]} layout "
            f"(train.flat_optimizer={bool(flat)}): nothing to convert"
        )
    if not ckpt_lib.has_checkpoint(workdir):
        raise FileNotFoundError(
            f"no checkpoint under {workdir / ckpt_lib.CHECKPOINT_DIR}: nothing to convert"
        )
    target = workdir if out is None else pathlib.Path(out)
    here, there = workdir.resolve(), target.resolve()
    if there != here:
        if there.is_relative_to(here) or here.is_relative_to(there):
            raise ValueError(f"the output {target} must not be inside {workdir} or hold it")
        if target.exists() and not overwrite:
            raise FileExistsError(
                f"{target} already exists; pass overwrite=True to replace it, or choose another "
                "output"
            )
    build_programs(config)  # its config errors, before any work
    return config, target


def convert_workdir(
    workdir: str | os.PathLike,
    flat: bool,
    out: str | os.PathLike | None = None,
    overwrite: bool = False,
) -> Conversion:
    """Convert a training workdir to the flat (``flat``) or tree layout; see the module doc."""
    workdir = pathlib.Path(workdir)
    target = workdir if out is None else pathlib.Path(out)
    held = [locks.acquire(workdir, "workdir")]
    try:
        if target.resolve() != workdir.resolve():
            held.append(locks.acquire(target, "output"))
        clean_leftovers(target, "converted workdir")  # what a killed conversion left beside it
        config, target = check_conversion(workdir, flat, out, overwrite)
        staging = sibling(target, TMP_TAG)
        try:
            done = _convert_into(workdir, config, bool(flat), staging)
            if target.exists():
                replace_dir(staging, target)
            else:
                os.rename(staging, target)
                fsync_dir(target.parent)
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
    finally:
        for key in held:
            locks.release(key)
    return dataclasses.replace(done, out=target)


def _convert_into(
    workdir: pathlib.Path, config: ml_collections.ConfigDict, flat: bool, staging: pathlib.Path
) -> Conversion:
    """The converted run, written into the new directory ``staging``."""
    copy_run(workdir, staging, NOT_COPIED)
    converted = with_layout(config, flat)
    source_template, target_template = state_template(config), state_template(converted)
    source = ckpt_lib.Checkpointer(workdir)
    steps = sorted(source.all_steps())
    dest = ckpt_lib.Checkpointer(staging, keep=max(len(steps), 1))
    done, skipped = [], []
    try:
        for step in steps:
            try:
                state = source.restore(source_template, step=step)
            except ckpt_lib.CheckpointError as err:
                logging.warning("step %d is not converted: %s", step, err)
                skipped.append(str(err))
                continue
            dest.save(convert_state(state, target_template, flat))
            done.append(step)
        best = dest.best_step()
    finally:
        source.close()
        dest.close()
    if not done:
        raise ckpt_lib.CheckpointError(
            f"no readable checkpoint in {workdir}: {'; '.join(skipped)}; nothing was written"
        )
    ckpt_lib.save_config(staging, converted)
    return Conversion(workdir, staging, flat, tuple(done), tuple(skipped), best)


def copy_run(src: pathlib.Path, dest: pathlib.Path, leave_out: Sequence[str] = ()) -> None:
    """Copy the training workdir ``src`` to the new ``dest`` without its top-level entries
    ``leave_out``. The files of the dataset it records inside itself are hard-linked (datasets
    are written once, never changed in place), copied where links are not possible."""
    try:
        dataset = recorded_dataset(src)
    except DatasetError:  # a broken record: its files are copied like any others
        dataset = None
    inside = dataset is not None and dataset.resolve().is_relative_to(src.resolve())
    linked = dataset.resolve() if inside else None

    def copy(a: str, b: str) -> str:
        if linked is not None and pathlib.Path(a).resolve().is_relative_to(linked):
            try:
                os.link(a, b)
                return b
            except OSError:
                pass
        return shutil.copy2(a, b)

    def ignore(directory: str, names: list[str]) -> list[str]:
        return [n for n in names if n in leave_out] if pathlib.Path(directory) == src else []

    shutil.copytree(src, dest, symlinks=True, ignore=ignore, copy_function=copy)
