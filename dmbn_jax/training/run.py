"""`run(config, workdir, dataset, task)`: the one setup around every training loop.

In order: the task checks the config (`Task.validate`); the workdir is locked with every
member's workdir (dmbn_jax/io/locks.py: a second process fails at once); each member's saved
config and step are checked (a resume); the dataset is resolved, opened and checked for the
task's modalities; the task checks what a step needs of it, loads the training split and
compiles (`Task.load`); the validation split is loaded. States start from `Task.init`, or from
the newest checkpoint step every member can read (damaged ones are set aside, checkpoint.py);
then the start line, each member's config.json, dataset.json and MetricLogger (metrics.jsonl
repaired up to that step, logging.py), and loop.run_loop with hooks made of the task's
``step``, ``check`` and ``evaluate``: metrics per member, the last N checkpoints plus the best
by validation metric, the collapse check.

A member is one workdir with its own config, checkpoints and metrics: a run has one, a seed
study one per seed (their states stacked by `Task.stack`, one member's picked by `Task.take`).
Only process 0 of a multi-process run locks and writes configs and logs.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import pathlib
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import ml_collections
from absl import logging

from dmbn_jax.data import Dataset
from dmbn_jax.io import locks
from dmbn_jax.training import checkpoint as ckpt_lib
from dmbn_jax.training import input_pipeline, sharding
from dmbn_jax.training.evaluate import constant_prediction_errors, load_eval_split
from dmbn_jax.training.logging import MetricLogger
from dmbn_jax.training.loop import LoopHooks, check_metrics, collapse_detector, run_loop
from dmbn_jax.training.reporting import announce_first_call, log_start
from dmbn_jax.training.train_state import TrainResult


@dataclasses.dataclass(frozen=True)
class Member:
    """One workdir of a run, with its config; ``prefix`` goes before its collapse warnings."""

    config: ml_collections.ConfigDict
    workdir: pathlib.Path
    prefix: str = ""


class Task:
    """What one kind of training supplies to `run`; the defaults are those of a run of one
    member. A task object serves one call of `run` (``load`` keeps the data and programs).

    A task defines validate(config) -> the modalities by name that the dataset must hold,
    after every config check (ValueError 'invalid config: ...'); load(config, dataset) -> this
    process's training split as host TrajectoryData (the collapse check's constant level),
    after checking what a step needs of the dataset (before loading anything); init(member
    config) -> its step-0 state; step(state, step index) -> (state, device metrics);
    evaluate(params, eval_data, cond) -> one member's validation metrics.
    """

    collapse_check = True  # warn when validation errors reach a constant prediction's
    loss_prefix = "nll_"  # per-modality losses, named when a step is not finite
    loss_name = "loss"

    def members(self, config, workdir: pathlib.Path) -> tuple[Member, ...]:
        return (Member(config, workdir),)

    def total_steps(self, config) -> int:
        return int(config.train.steps)

    def stack(self, states: Sequence):
        """The members' states -> the state the loop trains."""
        return states[0]

    def take(self, tree, index: int):
        """Member ``index``'s part of the loop's state (or of its params)."""
        return tree

    def check(self, step: int, metrics, ckpts: Sequence) -> dict[int, dict]:
        """Member index -> host metrics; NonFiniteLossError if the step was not finite."""
        return {0: check_metrics(step, metrics, ckpts[0], self.loss_prefix, self.loss_name)}

    def result(self, workdir, state, final: dict, initial: dict | None, warnings: list):
        """What `run` returns; final, initial: member index -> validation metrics (initial:
        at step 0, None when not evaluated there)."""
        first = None if initial is None else initial[0]
        return TrainResult(state, final[0], first, workdir, warnings[0])


def run(
    config: ml_collections.ConfigDict,
    workdir: str | os.PathLike,
    dataset: Dataset | str | os.PathLike | Callable[[], Dataset | str | os.PathLike],
    task: Task,
    images: Callable[[Dataset], Callable] | None = None,
    after: Callable[[Any, Dataset], Any] | None = None,
):
    """Train ``task`` per ``config`` in ``workdir`` (resuming it if it holds a run); see the
    module doc. Returns ``task.result(...)``.

    dataset: a directory, a loaded Dataset, or a callable returning one, called under the lock
    after the resume checks (the entry points resolve a data source there); images: dataset ->
    (step, params) -> name -> uint8 [H, W, 3] images for TensorBoard at each evaluation
    (process 0; params are a single-device copy); after: (result, dataset) -> None, called
    under the lock when training has finished (the entry points' quickstart figure)."""
    workdir = pathlib.Path(workdir)
    specs = task.validate(config)
    members = task.members(config, workdir)
    main = sharding.is_main_process()
    with contextlib.ExitStack() as held:
        for path in dict.fromkeys((workdir, *(m.workdir for m in members))):
            held.enter_context(locks.locked(path, "workdir", enabled=main))
        resuming = [ckpt_lib.check_resume_config(m.workdir, m.config) for m in members]
        dataset = input_pipeline.open_dataset(dataset() if callable(dataset) else dataset)
        splits = (config.data.train_split, config.data.eval_split)
        input_pipeline.check_dataset(dataset, specs, splits)
        result = _train(config, workdir, dataset, task, specs, members, resuming, images)
        if after is not None:
            after(result, dataset)
        return result


def _train(config, workdir, dataset, task, specs, members, resuming, images):
    train = task.load(config, dataset)
    total = task.total_steps(config)
    for member, resumes in zip(members, resuming, strict=True):
        if resumes:  # the length may follow the data (the MVAE's epochs)
            ckpt_lib.check_not_past(member.workdir, total, member.config)
    ec = config.eval
    eval_data, cond = load_eval_split(
        dataset, config.data.eval_split, specs, ec, int(ec.max_episodes)
    )
    detectors = [None] * len(members)
    if task.collapse_check:
        constant = constant_prediction_errors(train, eval_data, specs)
        detectors = [collapse_detector(config.train, constant, m.prefix) for m in members]
    del train

    main = sharding.is_main_process()
    keep = int(config.train.keep_checkpoints)
    ckpts = [ckpt_lib.Checkpointer(m.workdir, keep=keep) for m in members]
    loggers = []
    try:
        states = [task.init(m.config) for m in members]
        states, start = restore(ckpts, states, resuming)
        if start is not None and jax.process_count() == 1:
            for ckpt in ckpts:
                ckpt.set_aside_damaged()
        log_start(workdir, start)
        hparams = sorted({"val/loss", f"val/{ec.best_metric}"})
        for m in members:
            if main:
                ckpt_lib.save_config(m.workdir, m.config)
                ckpt_lib.record_dataset(m.workdir, dataset.path)
            loggers.append(MetricLogger(m.workdir, enabled=main, start_step=start or 0))
            loggers[-1].write_hparams(m.config, metrics=hparams)
        sharding.sync("run_configs")
        state = task.stack(states)
        del states
        make = None if images is None else images(dataset)
        hooks = _hooks(task, members, ckpts, loggers, (eval_data, cond), make, detectors, ec)
        state, final, initial = run_loop(config, state, start or 0, total, hooks)
        warnings = [[] if d is None else list(d.warnings) for d in detectors]
        return task.result(workdir, state, final, initial, warnings)
    finally:
        for logger in loggers:
            logger.close()
        for ckpt in ckpts:
            ckpt.close()


def restore(ckpts: Sequence, states: list, resuming: Sequence[bool]) -> tuple[list, int | None]:
    """The members' states at the newest step every member can read: (states, that step), or
    (states unchanged, None) when there is no checkpoint. One member: its newest readable
    step (damaged newer ones skipped with a warning, checkpoint.py); several: the newest step
    they all have that all read (a step damaged in one is skipped with a warning)."""
    if len(ckpts) == 1:
        if not resuming[0] or ckpts[0].latest_step() is None:
            return states, None
        state = ckpts[0].restore(states[0])
        return [state], int(jax.device_get(state.step))
    steps = _common_steps(ckpts)
    problems = []
    for step in steps:
        try:
            return [c.restore(s, step=step) for c, s in zip(ckpts, states, strict=True)], step
        except ckpt_lib.CheckpointError as err:
            problems.append(str(err))
            logging.warning("step %d cannot be read in every workdir (%s)", step, err)
    if steps:
        raise ckpt_lib.CheckpointError("no step every seed can read: " + "; ".join(problems))
    return states, None


def _common_steps(ckpts: Sequence) -> list[int]:
    """Steps every member has a checkpoint of, newest first; [] if none has any."""
    steps = [set(c.all_steps()) for c in ckpts]
    if not any(steps):
        return []
    common = set.intersection(*steps)
    if not common:
        have = {str(c.workdir): sorted(s) for c, s in zip(ckpts, steps, strict=True)}
        raise ValueError(
            f"cannot resume: its workdirs have no checkpoint step in common {have}; use a new "
            "--workdir (or the same seeds as before)"
        )
    return sorted(common, reverse=True)


def _hooks(task, members, ckpts, loggers, eval_split, images, detectors, eval_config):
    """LoopHooks over the members (metrics as member index -> metrics): metrics to their
    loggers, checkpoints to their ckpts."""
    main = sharding.is_main_process()
    evaluate = announce_first_call(lambda p: task.evaluate(p, *eval_split), "the evaluation")

    def log(step, per_member, rate):
        for logger, metrics in zip(loggers, per_member.values(), strict=True):
            logger.write(step, {**metrics, "steps_per_s": rate}, split="train")

    def evaluate_state(state, step, record):
        out = {}
        for i, (member, logger, ckpt) in enumerate(zip(members, loggers, ckpts, strict=True)):
            params = task.take(state.params, i)
            began = time.perf_counter()
            metrics = evaluate(params)
            if "loss" in metrics:
                took = (member.prefix, step, metrics["loss"], time.perf_counter() - began)
                logging.info("%sstep %d: validation loss %.6g (%.1f s)", *took)
            if record:
                logger.write(step, metrics, split="val")
                if images is not None and main:
                    logger.write_images(step, images(step, sharding.local_copy(params)))
                if step > 0:
                    best = sharding.broadcast_from_main(metrics[eval_config.best_metric])
                    ckpt.save_best(step, params, float(best))
            out[i] = metrics
        return out

    def save(state):
        for i, ckpt in enumerate(ckpts):
            ckpt.save(task.take(state, i))

    def watch(split, step, per_member):
        for i, detector in enumerate(detectors):
            if detector is not None and per_member:
                detector(split, step, per_member.get(i))

    return LoopHooks(
        step=task.step,
        check=lambda step, metrics: task.check(step, metrics, ckpts),
        log=log,
        evaluate=evaluate_state,
        save=save,
        loss=lambda per_member: per_member[0].get("loss") if len(per_member) == 1 else None,
        main=main,
        watch=watch,
    )
