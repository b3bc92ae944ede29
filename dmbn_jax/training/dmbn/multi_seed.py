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
The study is `SeedStudyTask` in the one training setup (training/run.py, a member per seed):
it locks ``<workdir>`` and every seed's workdir; a resume restores the newest step every seed
can read (damaged ones are set aside) and repairs each metrics.jsonl.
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

from dmbn_jax.data import Dataset
from dmbn_jax.io import locks
from dmbn_jax.io.atomic import write_text_atomic
from dmbn_jax.training import input_pipeline, sharding
from dmbn_jax.training import run as run_lib
from dmbn_jax.training.dmbn.settings import validate_config
from dmbn_jax.training.dmbn.trainer import DMBNTask, placement, train_and_evaluate
from dmbn_jax.training.loop import NonFiniteLossError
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
    """Train ``config`` once per seed on ``dataset``, all seeds at once (see module doc):
    `run.run` with a `SeedStudyTask`.

    seed_devices: devices on the mesh's 'seed' axis (0 = `auto_seed_devices`); the rest split
    each seed's batch (config.train.batch_size must be divisible by their number).
    """
    return run_lib.run(config, workdir, dataset, SeedStudyTask(seeds, seed_devices))


class SeedStudyTask(DMBNTask):
    """The seeds of one config as one run.Task: a member per seed (``<workdir>/seed_<s>``),
    their states stacked on a leading seed axis and trained by one vmapped step."""

    def __init__(self, seeds: str | Sequence[int], seed_devices: int = 0):
        super().__init__()
        self.seeds = parse_seeds(seeds)
        self.seed_devices = seed_devices

    def validate(self, config):
        k = self.seed_devices or auto_seed_devices(len(self.seeds), len(jax.devices()))
        if len(self.seeds) % k:
            raise ValueError(
                f"seed_devices={k} must divide the number of seeds ({len(self.seeds)})"
            )
        self.mesh, self.seeds_per_device = sharding.make_mesh(k), len(self.seeds) // k
        return super().validate(config)

    def members(self, config, workdir):
        return tuple(
            run_lib.Member(seed_config(config, s), seed_workdir(workdir, s), f"seed {s}: ")
            for s in self.seeds
        )

    def load(self, config, dataset: Dataset):
        if placement(config, dataset, self.settings.model.specs, self.mesh) == "host":
            raise ValueError(
                "a seed study needs the training split on the devices (config.data.on_device "
                "'always', 'sharded' or 'auto' with enough device memory); train the seeds one "
                "by one with experiments/train.py instead"
            )
        local = super().load(config, dataset)
        self.seed_step = make_seed_step(self.programs.fused_step_fn, self.mesh)
        self.take_seed = make_take(self.mesh)
        return local

    def stack(self, states):
        return stack_states(states, self.mesh)

    def take(self, tree, index: int):
        return self.take_seed(tree, jnp.int32(index))

    def step(self, state, step: int):
        return self.seed_step(state, self.data)

    def check(self, step: int, metrics, ckpts) -> dict[int, dict]:
        """Per-seed host metrics; NonFiniteLossError naming the seeds whose step was not
        finite."""
        host = {k: np.asarray(v, np.float64) for k, v in jax.device_get(metrics).items()}
        per_seed = {i: {k: float(v[i]) for k, v in host.items()} for i in range(len(self.seeds))}
        bad = [i for i, m in per_seed.items() if m["finite"] < 1.0]
        if bad:
            names = self.programs.names
            nlls = {
                self.seeds[i]: {f"nll_{n}": per_seed[i][f"nll_{n}"] for n in names} for i in bad
            }
            raise NonFiniteLossError(
                f"non-finite loss at training step {step} for seed(s) {list(nlls)}: {nlls}; the "
                "study stopped, states were not updated and nothing was saved after the last "
                "checkpoint"
            )
        return per_seed

    def result(self, workdir, state, final, initial, warnings) -> SeedStudyResult:
        final = {s: final[i] for i, s in enumerate(self.seeds)}
        warnings = dict(zip(self.seeds, warnings, strict=True))
        if sharding.is_main_process():
            _write_summary(workdir, final, warnings)
        return SeedStudyResult(self.seeds, state, final, workdir, warnings)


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
