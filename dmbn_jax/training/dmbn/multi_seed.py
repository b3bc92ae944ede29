"""Seed studies: several seeds of one config trained at once, vmapped over seeds.

The seeds' training states are stacked on a leading seed axis and one vmapped sample-and-step
updates all of them per call, over one shared device-resident dataset. On one device the seeds
are vmapped; on a mesh with a 'seed' axis of k devices (``seed_devices``, which divides the
number of seeds) each device holds S/k of them, and the other axis, 'data', splits every seed's
batch as in training (sharding.py). Each seed follows exactly the run `train_and_evaluate`
would make with config.train.seed = s (same init, same batches), up to float rounding. Like
`train_and_evaluate` it takes an already-resolved dataset (experiments/datasets.py).

Each seed s writes ``<workdir>/seed_<s>/`` laid out as a `train_and_evaluate` workdir
(config.json with train.seed = s, checkpoints/, best/, metrics.jsonl, tensorboard/), so
``dmbn_jax.inference.restore(<workdir>/seed_<s>)`` loads it and rerunning the study resumes it.
``<workdir>/seed_study.json`` holds the last validation metrics per seed and their mean / std.
The study locks ``<workdir>`` and every seed's workdir (dmbn_jax/io/locks.py); a resume restores the
newest step every seed can read (damaged ones are set aside) and repairs each metrics.jsonl.
Not done here: the quickstart figure (config.figure), and host-resident datasets.

``train_seeds_sequential`` runs the same study one seed after another (``train_and_evaluate``
per seed, one compile for all of them), with the same workdirs and summary; it locks each seed's
workdir while that seed trains and the study's only while writing the summary, so processes may
train disjoint seeds of one study at once (the last to finish writes its seeds' summary). It is
the one to use on one device: there, vmapping the convolutions over seeds turns them into
grouped convolutions, which run several times slower per seed (the 2-core CPU, quickstart
config, 10 seeds: 0.29 seed-steps/s vmapped against ~1.5 steps/s for one seed alone; see
`run_seed_study` for a GPU).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import math
import os
import pathlib
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from absl import logging

from dmbn_jax.data import Dataset
from dmbn_jax.io import locks
from dmbn_jax.io.atomic import write_text_atomic
from dmbn_jax.training import checkpoint as ckpt_lib
from dmbn_jax.training import input_pipeline, sharding
from dmbn_jax.training.dmbn.settings import validate_config
from dmbn_jax.training.dmbn.trainer import (
    check_fits,
    evaluate,
    initial_state,
    placement,
    programs,
    train_and_evaluate,
)
from dmbn_jax.training.evaluate import constant_prediction_errors, load_eval_split
from dmbn_jax.training.logging import MetricLogger
from dmbn_jax.training.loop import LoopHooks, NonFiniteLossError, collapse_detector, run_loop
from dmbn_jax.training.reporting import log_start
from dmbn_jax.training.train_state import TrainState

SUMMARY_NAME = "seed_study.json"


@dataclasses.dataclass
class SeedStudyResult:
    """seeds; states: the stacked TrainState [S, ...]; eval_metrics: seed -> last val metrics;
    collapse_warnings: seed -> the collapse detector's [(step, metric, message)]."""

    seeds: tuple[int, ...]
    states: TrainState
    eval_metrics: dict[int, dict[str, float]]
    workdir: pathlib.Path
    collapse_warnings: dict[int, list] = dataclasses.field(default_factory=dict)


def parse_seeds(text: str | Sequence[int]) -> tuple[int, ...]:
    """'0,1,2' (or a sequence of ints) -> (0, 1, 2); ValueError if empty, negative or repeated."""
    if isinstance(text, str):
        parts = [p.strip() for p in text.split(",") if p.strip()]
        try:
            seeds = tuple(int(p) for p in parts)
        except ValueError:
            raise ValueError(f"seeds must be comma-separated integers, got {text!r}") from None
    else:
        seeds = tuple(int(s) for s in text)
    if not seeds:
        raise ValueError("a seed study needs at least one seed")
    if min(seeds) < 0:
        raise ValueError(f"seeds must be >= 0, got {seeds}")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"repeated seeds: {seeds}")
    return seeds


def seed_workdir(workdir: str | os.PathLike, seed: int) -> pathlib.Path:
    return pathlib.Path(workdir) / f"seed_{seed}"


def seed_config(config: ml_collections.ConfigDict, seed: int) -> ml_collections.ConfigDict:
    """A copy of ``config`` with train.seed = seed."""
    out = config.copy_and_resolve_references()
    out.train.seed = int(seed)
    return out


def auto_seed_devices(num_seeds: int, num_devices: int) -> int:
    """Devices on the 'seed' axis when not given: as many as divide both counts."""
    return math.gcd(num_seeds, num_devices)


# --- stacked states ----------------------------------------------------------------------------


def stack_states(states: Sequence[TrainState], mesh) -> TrainState:
    """Per-seed states -> one state with a leading seed axis, split over 'seed'."""
    host = [jax.device_get(s) for s in states]
    stacked = jax.tree.map(lambda *xs: np.stack(xs), *host)
    return jax.device_put(stacked, sharding.seed_sharding(mesh))


@functools.lru_cache(maxsize=8)
def make_take(mesh):
    """Jitted (stacked, i) -> the i-th seed's tree, replicated (for checkpoints and eval)."""
    return jax.jit(
        lambda tree, i: jax.tree.map(lambda x: x[i], tree),
        out_shardings=sharding.replicated(mesh),
    )


@functools.lru_cache(maxsize=8)
def make_seed_step(step, mesh):
    """vmap a (state, data) -> (state, metrics) step over stacked states (data shared) and jit
    it with the seed axis split over 'seed' (state donated). Cached: reruns reuse the compile."""
    vstep = jax.vmap(step, in_axes=(0, None), spmd_axis_name=sharding.SEED_AXIS)
    return sharding.jit_step(vstep, mesh, seeds=True)


def _check(step: int, metrics: dict, seeds: tuple[int, ...], names) -> list[dict]:
    """Per-seed host metrics; NonFiniteLossError naming the seeds whose step was not finite."""
    host = {k: np.asarray(v, np.float64) for k, v in jax.device_get(metrics).items()}
    per_seed = [{k: float(v[i]) for k, v in host.items()} for i in range(len(seeds))]
    bad = [s for s, m in zip(seeds, per_seed, strict=True) if m["finite"] < 1.0]
    if bad:
        nlls = {s: {f"nll_{n}": per_seed[seeds.index(s)][f"nll_{n}"] for n in names} for s in bad}
        raise NonFiniteLossError(
            f"non-finite loss at training step {step} for seed(s) {bad}: {nlls}; the study "
            "stopped, states were not updated and nothing was saved after the last checkpoint"
        )
    return per_seed


def _common_restore_steps(ckpts: dict) -> list[int]:
    """Steps every seed has a checkpoint of, newest first; [] if no seed has any."""
    steps = {s: set(c.all_steps()) for s, c in ckpts.items()}
    if not any(steps.values()):
        return []
    common = set.intersection(*steps.values())
    if not common:
        have = {s: sorted(v) for s, v in steps.items()}
        raise ValueError(
            f"cannot resume the seed study: its seeds have no checkpoint step in common {have}; "
            "use a new --workdir (or the same seeds as before)"
        )
    return sorted(common, reverse=True)


def _restore_common(ckpts: dict, states: list, seeds) -> tuple[list, int | None]:
    """The states at the newest common step every seed can read (a step damaged in one seed
    is skipped with a warning); (states, step), or (states unchanged, None) with no
    checkpoint."""
    steps = _common_restore_steps(ckpts)
    problems = []
    for step in steps:
        try:
            return [
                ckpts[s].restore(st, step=step) for s, st in zip(seeds, states, strict=True)
            ], step
        except ckpt_lib.CheckpointError as err:
            problems.append(str(err))
            logging.warning("seed study: step %d cannot be read (%s)", step, err)
    if steps:
        raise ckpt_lib.CheckpointError("no step every seed can read: " + "; ".join(problems))
    return states, None


def _write_summary(
    workdir: pathlib.Path, metrics: dict[int, dict[str, float]], warnings: dict | None = None
) -> None:
    keys = sorted(set.intersection(*(set(m) for m in metrics.values()))) if metrics else []
    table = {k: np.array([metrics[s][k] for s in metrics], np.float64) for k in keys}
    summary = {
        "seeds": list(metrics),
        "final": {str(s): m for s, m in metrics.items()},
        "mean": {k: float(v.mean()) for k, v in table.items()},
        "std": {k: float(v.std()) for k, v in table.items()},
        "collapse_warnings": {
            str(s): [{"step": st, "metric": k, "message": m} for st, k, m in w]
            for s, w in (warnings or {}).items()
        },
    }
    text = json.dumps(summary, indent=2, sort_keys=True) + "\n"
    write_text_atomic(workdir / SUMMARY_NAME, text)


# --- the study ---------------------------------------------------------------------------------


def train_seeds(
    config: ml_collections.ConfigDict,
    workdir: str | os.PathLike,
    dataset: Dataset | str | os.PathLike,
    seeds: str | Sequence[int],
    seed_devices: int = 0,
) -> SeedStudyResult:
    """Train ``config`` once per seed on ``dataset``, all seeds at once (see module doc).

    seed_devices: devices on the mesh's 'seed' axis (0 = `auto_seed_devices`); the rest split
    each seed's batch (config.train.batch_size must be divisible by their number).
    """
    workdir = pathlib.Path(workdir)
    seeds = parse_seeds(seeds)
    settings = validate_config(config)
    main = sharding.is_main_process()
    with contextlib.ExitStack() as held:
        for path in (workdir, *(seed_workdir(workdir, s) for s in seeds)):
            held.enter_context(locks.locked(path, "workdir", enabled=main))
        return _train_seeds(config, settings, workdir, dataset, seeds, seed_devices)


def _train_seeds(config, settings, workdir, dataset, seeds, seed_devices) -> SeedStudyResult:
    specs = settings.model.specs
    n_dev = len(jax.devices())
    k = seed_devices or auto_seed_devices(len(seeds), n_dev)
    if len(seeds) % k:
        raise ValueError(f"seed_devices={k} must divide the number of seeds ({len(seeds)})")
    mesh = sharding.make_mesh(k)
    sharding.check_batch_size(settings.sampler.batch_size, mesh)
    configs = {s: seed_config(config, s) for s in seeds}
    for s in seeds:
        ckpt_lib.check_resume_config(seed_workdir(workdir, s), configs[s])

    dataset = input_pipeline.open_dataset(dataset)
    input_pipeline.check_dataset(dataset, specs, (config.data.train_split, config.data.eval_split))
    split = config.data.train_split
    check_fits(settings, dataset, split, mesh, seeds_per_device=len(seeds) // k)
    where = placement(config, dataset, specs, mesh)
    if where == "host":
        raise ValueError(
            "a seed study needs the training split on the devices (config.data.on_device "
            "'always', 'sharded' or 'auto' with enough device memory); train the seeds one by "
            "one with experiments/train.py instead"
        )
    local, lengths = input_pipeline.load_split(dataset, split, specs, mesh, where)
    data = input_pipeline.place_dataset(local, lengths, mesh, where)
    eval_data, cond = load_eval_split(
        dataset, config.data.eval_split, specs, config.eval, int(config.eval.max_episodes)
    )
    constant = constant_prediction_errors(local, eval_data, specs)
    del local
    detectors = {s: collapse_detector(config.train, constant, f"seed {s}: ") for s in seeds}
    logging.info("seed study %s on %s (%s data)", seeds, sharding.describe(mesh), where)

    study = programs(settings, mesh)
    keep = int(config.train.keep_checkpoints)
    ckpts = {s: ckpt_lib.Checkpointer(seed_workdir(workdir, s), keep=keep) for s in seeds}
    loggers = {}
    try:
        take = make_take(mesh)
        states = [sharding.replicate(initial_state(configs[s], study), mesh) for s in seeds]
        states, step0 = _restore_common(ckpts, states, seeds)
        if step0 is not None and jax.process_count() == 1:
            for c in ckpts.values():
                c.set_aside_damaged()
        log_start(workdir, step0)
        if sharding.is_main_process():
            for s in seeds:
                ckpt_lib.save_config(seed_workdir(workdir, s), configs[s])
                loggers[s] = MetricLogger(seed_workdir(workdir, s), start_step=step0 or 0)
        sharding.sync("seed_study_configs")
        stacked = stack_states(states, mesh)
        del states
        step_fn = make_seed_step(study.fused_step_fn, mesh)
        context = _Context(config, study, ckpts, loggers, take, eval_data, cond, seeds, detectors)
        stacked, final = _loop(context, stacked, data, step_fn)
        warnings = {s: [] if d is None else list(d.warnings) for s, d in detectors.items()}
        if sharding.is_main_process():
            _write_summary(workdir, final, warnings)
        return SeedStudyResult(seeds, stacked, final, workdir, warnings)
    finally:
        for logger in loggers.values():
            logger.close()
        for c in ckpts.values():
            c.close()


def train_seeds_sequential(
    config: ml_collections.ConfigDict,
    workdir: str | os.PathLike,
    dataset: Dataset | str | os.PathLike,
    seeds: str | Sequence[int],
) -> SeedStudyResult:
    """``train_seeds`` one seed at a time (see the module doc); ``states`` is then a tuple of
    the seeds' final states."""
    workdir = pathlib.Path(workdir)
    seeds = parse_seeds(seeds)
    validate_config(config)
    dataset = input_pipeline.open_dataset(dataset)
    # Each seed's run locks its own workdir; the study's is locked only for its summary, so
    # processes may train disjoint seeds of one study at once (e.g. sharing one GPU).
    results = {
        s: train_and_evaluate(seed_config(config, s), seed_workdir(workdir, s), dataset)
        for s in seeds
    }
    final = {s: r.eval_metrics for s, r in results.items()}
    warnings = {s: list(r.collapse_warnings) for s, r in results.items()}
    if sharding.is_main_process():
        with locks.locked(workdir, "workdir"):
            _write_summary(workdir, final, warnings)
    states = tuple(r.state for r in results.values())
    return SeedStudyResult(seeds, states, final, workdir, warnings)


STUDY_MODES = ("auto", "vmap", "sequential")


def run_seed_study(
    config: ml_collections.ConfigDict,
    workdir: str | os.PathLike,
    dataset: Dataset | str | os.PathLike,
    seeds: str | Sequence[int],
    mode: str = "auto",
    seed_devices: int = 0,
) -> SeedStudyResult:
    """``train_seeds`` ('vmap') or ``train_seeds_sequential`` ('sequential'). 'auto' vmaps
    only where every device holds one seed (as many devices as seeds, more than one):
    vmapping seeds turns the convolutions into grouped ones, which run far slower per seed
    (paper model, 3 seeds on one H200: 8.8 vmapped steps/s = 26 seed-steps/s against ~255
    steps/s for one seed alone; the quickstart on the 2-core CPU: 0.29 against ~1.5)."""
    if mode not in STUDY_MODES:
        raise ValueError(f"seed study mode must be one of {STUDY_MODES}, got {mode!r}")
    if mode == "auto":
        n_dev, n_seeds = len(jax.devices()), len(parse_seeds(seeds))
        mode = "vmap" if 1 < n_dev == n_seeds else "sequential"
    if mode == "sequential":
        return train_seeds_sequential(config, workdir, dataset, seeds)
    return train_seeds(config, workdir, dataset, seeds, seed_devices)


@dataclasses.dataclass
class _Context:
    config: ml_collections.ConfigDict
    programs: object
    ckpts: dict
    loggers: dict
    take: object
    eval_data: object
    cond: np.ndarray
    seeds: tuple[int, ...]
    detectors: dict = dataclasses.field(default_factory=dict)

    def watch(self, split: str, step: int, metrics) -> None:
        """Each seed's collapse detector: train metrics come as a list, val as seed -> dict."""
        per_seed = dict(zip(self.seeds, metrics, strict=True)) if split == "train" else metrics
        for s, m in (per_seed or {}).items():
            if self.detectors.get(s) is not None:
                self.detectors[s](split, step, m)

    def evaluate(self, stacked: TrainState, step: int, record: bool) -> dict[int, dict]:
        """Validation metrics per seed; when ``record``: logged, and the best parameters kept
        per seed (step > 0)."""
        out = {}
        for i, s in enumerate(self.seeds):
            params = self.take(stacked.params, jnp.int32(i))
            # one device of this process, as train.py
            metrics = evaluate(self.programs, params, self.eval_data, self.cond, self.config)
            if record and s in self.loggers:
                self.loggers[s].write(step, metrics, split="val")
            if record and step > 0:
                best = float(metrics[self.config.eval.best_metric])
                self.ckpts[s].save_best(step, params, float(sharding.broadcast_from_main(best)))
            out[s] = metrics
        return out

    def save(self, stacked: TrainState) -> None:
        for i, s in enumerate(self.seeds):
            self.ckpts[s].save(self.take(stacked, jnp.int32(i)))

    def log(self, step: int, per_seed: list[dict], rate: float) -> None:
        for s, metrics in zip(self.seeds, per_seed, strict=True):
            if s in self.loggers:
                self.loggers[s].write(step, {**metrics, "steps_per_s": rate}, split="train")


def _loop(ctx: _Context, stacked: TrainState, data, step_fn):
    """The study's loop (loop.run_loop, per seed); returns (stacked, seed -> last val metrics)."""
    names = ctx.programs.names
    hooks = LoopHooks(
        step=lambda stacked, step: step_fn(stacked, data),
        check=lambda step, metrics: _check(step, metrics, ctx.seeds, names),
        log=ctx.log,
        evaluate=ctx.evaluate,
        save=ctx.save,
        loss=lambda per_seed: None,
        main=sharding.is_main_process(),
        watch=ctx.watch,
    )
    start = int(jax.device_get(stacked.step)[0])
    stacked, final, _ = run_loop(ctx.config, stacked, start, int(ctx.config.train.steps), hooks)
    return stacked, final
