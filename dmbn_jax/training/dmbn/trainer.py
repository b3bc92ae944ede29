"""`train_and_evaluate(config, workdir, dataset)`: the DMBN training loop.

Order of work: build the typed settings (settings.py: every config check), lock the workdir
(dmbn_jax/io/locks.py: a second process fails at once), check a resumed workdir's config and step,
open and validate the dataset and what a step would need of it (`check_fits`: obs_max within
the shortest episode, the step's memory estimate within one device), then (only then) build
and compile. Resuming restores the newest readable checkpoint (damaged ones are set aside,
checkpoint.py) and repairs metrics.jsonl up to its step (logging.py). The loop
(training/loop.py) runs the fused sample+step function, checks each step's metrics one step
late (so the host never stalls the device), logs, evaluates on the validation split,
checkpoints (last N + best by val loss) and resumes automatically.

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
import pathlib
from collections.abc import Callable

import jax
import numpy as np
import optax
from absl import logging

from dmbn_jax.data import Dataset
from dmbn_jax.io import locks
from dmbn_jax.model import DMBN, DMBNConfig, ModalitySpec, dummy_inputs
from dmbn_jax.training import checkpoint as ckpt_lib
from dmbn_jax.training import input_pipeline, sharding
from dmbn_jax.training.dmbn import memory
from dmbn_jax.training.dmbn.eval_program import LOSS_KEY, make_eval_chunk
from dmbn_jax.training.dmbn.sampler import gather_batch, sample_indices_jit
from dmbn_jax.training.dmbn.settings import Settings, validate_config
from dmbn_jax.training.dmbn.train_step import (
    make_batch_step,
    make_sample_and_step,
    make_sample_and_step_fn,
)
from dmbn_jax.training.evaluate import (
    constant_prediction_errors,
    evaluate_trajectories,
    load_eval_split,
)
from dmbn_jax.training.logging import MetricLogger
from dmbn_jax.training.loop import check_metrics, collapse_detector, run_hooks, run_loop
from dmbn_jax.training.reporting import log_start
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
        tx=make_optimizer(step.schedule(), step.grad_clip_norm),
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
    (a directory or a loaded Dataset). See module doc.

    mesh: the devices to train on (default ``sharding.make_mesh()``: all of them);
    eval_images: (step, params) -> name -> uint8 [H, W, 3] images for TensorBoard at each
    evaluation (process 0; params are a single-device copy)."""
    workdir = pathlib.Path(workdir)
    settings = validate_config(config)
    with locks.locked(workdir, "workdir", enabled=sharding.is_main_process()):
        return _train(config, settings, workdir, dataset, mesh, eval_images)


def _train(
    config, settings: Settings, workdir: pathlib.Path, dataset, mesh, eval_images
) -> TrainResult:
    specs = settings.model.specs
    mesh = sharding.make_mesh() if mesh is None else mesh
    sharding.check_batch_size(settings.sampler.batch_size, mesh)
    resuming = ckpt_lib.check_resume_config(workdir, config)
    dataset = input_pipeline.open_dataset(dataset)
    input_pipeline.check_dataset(dataset, specs, (config.data.train_split, config.data.eval_split))
    check_fits(settings, dataset, config.data.train_split, mesh)
    where = placement(config, dataset, specs, mesh)
    train_data, lengths = input_pipeline.load_split(
        dataset, config.data.train_split, specs, mesh, where
    )
    eval_data, cond = load_eval_split(
        dataset, config.data.eval_split, specs, config.eval, int(config.eval.max_episodes)
    )
    # This process's training episodes: the constant-prediction level of the collapse check.
    watch = collapse_detector(
        config.train, constant_prediction_errors(train_data, eval_data, specs)
    )

    logging.info("training on %s; training split %s", sharding.describe(mesh), PLACED[where])
    trainer = programs(settings, mesh)
    ckpt = ckpt_lib.Checkpointer(workdir, keep=int(config.train.keep_checkpoints))
    state = sharding.replicate(initial_state(config, trainer), mesh)
    resumed = None
    if resuming and ckpt.latest_step() is not None:
        state = sharding.replicate(ckpt.restore(state), mesh)
        resumed = int(state.step)
        if jax.process_count() == 1:
            ckpt.set_aside_damaged()
    log_start(workdir, resumed)
    if sharding.is_main_process():
        ckpt_lib.save_config(workdir, config)
        ckpt_lib.record_dataset(workdir, dataset.path)

    on_device = where != "host"
    if on_device:
        data = input_pipeline.place_dataset(train_data, lengths, mesh, where)
    else:
        data = train_data
    logger = MetricLogger(
        workdir, enabled=sharding.is_main_process(), start_step=int(jax.device_get(state.step))
    )
    logger.write_hparams(config, metrics=hparam_metrics(config))
    images = None
    if eval_images is not None:
        images = lambda step, params: eval_images(step, sharding.local_copy(params))  # noqa: E731
    try:
        state, final, initial = _loop(
            config,
            trainer,
            ckpt,
            logger,
            state,
            data,
            on_device,
            eval_data,
            cond,
            mesh,
            images,
            watch,
        )
        warnings = [] if watch is None else list(watch.warnings)
        return TrainResult(state, final, initial, workdir, warnings)
    finally:
        logger.close()
        ckpt.close()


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


def hparam_metrics(config) -> list[str]:
    """The scalars TensorBoard's HParams dashboard shows beside the config."""
    return sorted({"val/loss", f"val/{config.eval.best_metric}"})


def _loop(
    config, trainer, ckpt, logger, state, data, on_device, eval_data, cond, mesh, images, watch
):
    """The training loop (loop.run_loop); returns (state, last val metrics, step-0 or None)."""
    names = trainer.names
    batch_size = trainer.settings.sampler.batch_size
    rows = sharding.process_batch_rows(batch_size, mesh)  # this process's rows of each batch

    def host_batch(state, step: int):
        key = jax.random.fold_in(state.rng, step)
        idx = sample_indices_jit(key, data.lengths, tmax=data.t.shape[1], cfg=trainer.sampler_cfg)
        idx = jax.tree.map(lambda x: x[rows], jax.device_get(idx))
        return sharding.global_batch(gather_batch(data, idx, names), batch_size, mesh)

    def train_step(state, step: int):
        if on_device:
            return trainer.fused_step(state, data)
        return trainer.batch_step(state, host_batch(state, step))

    hooks = run_hooks(
        train_step,
        check=lambda step, metrics: check_metrics(step, metrics, ckpt, "nll_"),
        evaluate=lambda params: evaluate(trainer, params, eval_data, cond, config),
        best_value=lambda m: float(sharding.broadcast_from_main(m[config.eval.best_metric])),
        ckpt=ckpt,
        logger=logger,
        main=sharding.is_main_process(),
        images=images,
        watch=watch,
    )
    return run_loop(config, state, int(state.step), int(config.train.steps), hooks)
