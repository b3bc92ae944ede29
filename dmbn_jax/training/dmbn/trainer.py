"""`train_and_evaluate(config, workdir, dataset)`: DMBN training, `DMBNTask` in the one
training setup (training/run.py: lock, resume, dataset checks, checkpoints, logs, loop).

What the task adds: the typed settings (settings.py: every config check) and the mesh; before
anything is loaded, what a step needs of the dataset (`check_fits`: obs_max within the shortest
episode, the step's memory estimate within one device); the training split on the devices
(replicated or sharded by episode) for the fused sample+step function, or on the host for
per-step gathered batches; the validation metrics (val loss picks the best checkpoint).

``dataset`` is already resolved (a dataset directory or a loaded Dataset): which data to use
(a path, the published data, a simulated set) and the quickstart figure after training are
the entry points' business (experiments/datasets.py, experiments/trainers.py).

It is data parallel over every device (training/sharding.py): state replicated, the global
batch sharded over the mesh's 'data' axis; one device is the mesh of one. In a multi-process
run every process runs this same function; only process 0 writes logs and the config.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from collections.abc import Callable

import jax
import numpy as np
import optax
from absl import logging

from dmbn_jax.data import Dataset
from dmbn_jax.model import DMBN, DMBNConfig, ModalitySpec, dummy_inputs
from dmbn_jax.training import input_pipeline, sharding
from dmbn_jax.training import run as run_lib
from dmbn_jax.training.dmbn import memory
from dmbn_jax.training.dmbn.eval_program import LOSS_KEY, make_eval_chunk
from dmbn_jax.training.dmbn.sampler import gather_batch, sample_indices_jit
from dmbn_jax.training.dmbn.settings import Settings, validate_config
from dmbn_jax.training.dmbn.train_step import (
    make_batch_step,
    make_sample_and_step,
    make_sample_and_step_fn,
)
from dmbn_jax.training.evaluate import evaluate_trajectories
from dmbn_jax.training.train_state import (
    TrainResult,
    TrainState,
    create_train_state,
    make_optimizer,
)


@dataclasses.dataclass(frozen=True)
class ModelPrograms:
    """The model of one DMBNConfig and its jitted init and evaluation."""

    model: DMBN
    specs: dict[str, ModalitySpec]
    init: Callable  # seed -> variables
    eval_chunk: Callable

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.specs)


@dataclasses.dataclass(frozen=True)
class Programs(ModelPrograms):
    """ModelPrograms plus the optimizer and jitted train steps of one run's Settings."""

    settings: Settings = None
    tx: optax.GradientTransformation = None
    fused_step: Callable = None
    batch_step: Callable = None
    fused_step_fn: Callable = None  # fused_step before jit (to vmap: seed studies)

    @property
    def sampler_cfg(self):
        return self.settings.sampler


def build_programs(config, mesh: jax.sharding.Mesh | None = None) -> Programs:
    """Programs of a run's config (a ConfigDict, checked here, or its Settings), cached per
    process on the typed settings: runs with equal settings (resuming, tests, sweeps) reuse
    the compiled functions; evaluation and init are shared per model config.
    mesh: train steps data parallel over it (sharding.py); None: plain jit."""
    settings = config if isinstance(config, Settings) else validate_config(config)
    return programs(settings, mesh)


@functools.lru_cache(maxsize=8)
def model_programs(model_config: DMBNConfig) -> ModelPrograms:
    model = DMBN(model_config)
    # The init key is an 'rbg' key: the threefry hash inlined for every parameter makes the
    # init program several times slower to compile on CPU. Deterministic per platform.
    init = jax.jit(lambda seed: model.init(_init_key(seed), *dummy_inputs(model_config)))
    specs = model_config.specs
    return ModelPrograms(model, specs, init, make_eval_chunk(model, specs))


def _init_key(seed: jax.Array) -> jax.Array:
    return jax.random.key(seed, impl="rbg")


@functools.lru_cache(maxsize=8)
def programs(settings: Settings, mesh: jax.sharding.Mesh | None) -> Programs:
    base = model_programs(settings.model)
    step, sampler = settings.step, settings.sampler
    nan = (step.debug_nan_step, step.debug_nan_modality)
    model, specs = base.model, base.specs
    return Programs(
        **{f.name: getattr(base, f.name) for f in dataclasses.fields(ModelPrograms)},
        settings=settings,
        tx=make_optimizer(step.schedule(), step.grad_clip_norm, step.flat_optimizer),
        fused_step=make_sample_and_step(model, specs, sampler, *nan, mesh),
        batch_step=make_batch_step(model, specs, sampler, *nan, mesh),
        fused_step_fn=make_sample_and_step_fn(model, specs, sampler, *nan, mesh),
    )


def initial_state(config, programs: Programs) -> TrainState:
    """Step-0 state: params from config.train.seed, run key (threefry, uint32 [2]) from seed + 1."""
    seed = int(config.train.seed)
    params = programs.init(seed)["params"]
    run_key = jax.random.PRNGKey(seed + 1)
    return create_train_state(params, programs.model.apply, programs.tx, run_key)


PLACED = {"replicated": "on every device", "episode": "sharded by episode", "host": "on the host"}


def placement(config, dataset: Dataset, specs, mesh) -> str:
    """'replicated' | 'episode' | 'host' for the training split (input_pipeline.choose_placement
    per config.data.on_device / device_fraction)."""
    return input_pipeline.choose_placement(
        str(config.data.get("on_device", "auto")),
        input_pipeline.split_nbytes(dataset, config.data.train_split, specs),
        mesh,
        input_pipeline.device_bytes_limit(mesh),
        float(config.data.get("device_fraction", 0.5)),
    )


def check_fits(settings: Settings, dataset: Dataset, split: str, mesh, seeds_per_device=1):
    """ValueError('invalid config: ...') before anything is loaded or compiled if a train step
    cannot be drawn from ``split`` (train.obs_max above its shortest episode) or cannot fit one
    device (memory.py's estimate; ``seeds_per_device``: stacked seeds of a seed study)."""
    lengths = np.asarray(dataset.lengths)[np.asarray(dataset.split_indices(split), np.int64)]
    shortest = int(lengths.min()) if lengths.size else 0
    if settings.sampler.obs_max > shortest:
        raise ValueError(
            f"invalid config: train.obs_max {settings.sampler.obs_max} is more than the shortest "
            f"episode of split {split!r} ({shortest} steps); at most {shortest} observations "
            "can be drawn from it"
        )
    limit = input_pipeline.device_bytes_limit(mesh)
    limit = None if limit is None else limit // max(seeds_per_device, 1)
    memory.check_step_memory(settings, limit, data_devices=sharding.data_devices(mesh))


def train_and_evaluate(
    config,
    workdir: str | os.PathLike,
    dataset: Dataset | str | os.PathLike,
    mesh: jax.sharding.Mesh | None = None,
    eval_images: Callable | None = None,
) -> TrainResult:
    """Train DMBN per ``config`` in ``workdir`` (resuming if it holds a run) on ``dataset``
    (a directory or a loaded Dataset): `run.run` with a `DMBNTask`.

    mesh: the devices to train on (default ``sharding.make_mesh()``: all of them);
    eval_images: (step, params) -> name -> uint8 [H, W, 3] images for TensorBoard at each
    evaluation (process 0; params are a single-device copy)."""
    images = None if eval_images is None else lambda _: eval_images
    return run_lib.run(config, workdir, dataset, DMBNTask(mesh), images)


class DMBNTask(run_lib.Task):
    """DMBN training (run.Task): the fused sample-and-step on a device-resident training
    split, or host-gathered batches (config.data.on_device)."""

    seeds_per_device = 1  # stacked seeds a device holds (a seed study: more)

    def __init__(self, mesh: jax.sharding.Mesh | None = None):
        self.mesh = mesh

    def validate(self, config):
        self.settings = validate_config(config)
        self.mesh = sharding.make_mesh() if self.mesh is None else self.mesh
        sharding.check_batch_size(self.settings.sampler.batch_size, self.mesh)
        return self.settings.model.specs

    def load(self, config, dataset: Dataset):
        settings, mesh, split = self.settings, self.mesh, config.data.train_split
        specs = settings.model.specs
        check_fits(settings, dataset, split, mesh, self.seeds_per_device)
        where = placement(config, dataset, specs, mesh)
        local, lengths = input_pipeline.load_split(dataset, split, specs, mesh, where)
        self.on_device = where != "host"
        self.data = local
        if self.on_device:
            self.data = input_pipeline.place_dataset(local, lengths, mesh, where)
        logging.info("training on %s; training split %s", sharding.describe(mesh), PLACED[where])
        self.programs = programs(settings, mesh)
        self.rows = sharding.process_batch_rows(settings.sampler.batch_size, mesh)
        self.config = config
        return local

    def init(self, config) -> TrainState:
        return sharding.replicate(initial_state(config, self.programs), self.mesh)

    def stack(self, states):
        return sharding.replicate(states[0], self.mesh)

    def step(self, state, step: int):
        if self.on_device:
            return self.programs.fused_step(state, self.data)
        return self.programs.batch_step(state, self._host_batch(state, step))

    def _host_batch(self, state, step: int):
        """The step's global batch, this process's rows of it gathered on the host."""
        data, trainer, mesh = self.data, self.programs, self.mesh
        batch_size = trainer.settings.sampler.batch_size
        key = jax.random.fold_in(state.rng, step)
        idx = sample_indices_jit(key, data.lengths, tmax=data.t.shape[1], cfg=trainer.sampler_cfg)
        idx = jax.tree.map(lambda x: x[self.rows], jax.device_get(idx))
        return sharding.global_batch(gather_batch(data, idx, trainer.names), batch_size, mesh)

    def evaluate(self, params, eval_data, cond) -> dict[str, float]:
        return evaluate(self.programs, params, eval_data, cond, self.config)


def evaluate(programs: ModelPrograms, params, eval_data, cond, config) -> dict[str, float]:
    """Validation metrics, computed on one device of this process (the same on every process;
    one compile serves every mesh)."""
    return evaluate_trajectories(
        programs.eval_chunk,
        sharding.local_copy(params),
        eval_data,
        cond,
        int(config.eval.chunk_episodes),
        loss_key=LOSS_KEY,
    )
