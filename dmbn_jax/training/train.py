"""`train_and_evaluate(config, workdir)`: the DMBN training loop.

Order of work: validate the config, check a resumed workdir's config, resolve and validate the
dataset, then (only then) build and compile. The loop runs the fused sample+step function,
checks each step's metrics one step late (so the host never stalls the device), logs, evaluates
on the validation split, checkpoints (last N + best by val loss) and resumes automatically.

It is data parallel over every device (parallel.py): state replicated, the global batch
sharded over the mesh's 'data' axis; one device is the mesh of one. In a multi-process run
every process runs this same function; only process 0 writes logs, config and figures.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import pathlib
from collections.abc import Callable

import jax
import ml_collections
import numpy as np
import optax
from absl import logging

from dmbn_jax.analysis.quickstart_figure import write_quickstart_figure
from dmbn_jax.model import DMBN, dummy_inputs
from dmbn_jax.model.modalities import modality_specs_from_config
from dmbn_jax.training import checkpoint as ckpt_lib
from dmbn_jax.training import data_source, parallel
from dmbn_jax.training.evaluate import (
    constant_prediction_errors,
    evaluate_trajectories,
    make_eval_chunk,
)
from dmbn_jax.training.logging import MetricLogger
from dmbn_jax.training.loop import check_metrics, collapse_detector, run_hooks, run_loop
from dmbn_jax.training.sampler import (
    SamplerConfig,
    TrajectoryData,
    gather_batch,
    sample_indices_jit,
)
from dmbn_jax.training.train_state import TrainState, create_train_state, make_optimizer
from dmbn_jax.training.train_step import (
    make_batch_step,
    make_sample_and_step,
    make_sample_and_step_fn,
)
from dmbn_jax.training.validation import validate_config

# Keys that may change between an interrupted run and its resumption (length, bookkeeping and
# speed knobs; everything that changes what is learnt must match).
RESUME_MUTABLE_KEYS = (
    "train.steps",
    "train.allow_config_change",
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


@dataclasses.dataclass
class TrainResult:
    """What a run returns: final state, the last and the initial validation metrics, and the
    collapse detector's warnings [(step, metric, message)]."""

    state: TrainState
    eval_metrics: dict[str, float]
    initial_eval_metrics: dict[str, float] | None
    workdir: pathlib.Path
    collapse_warnings: list = dataclasses.field(default_factory=list)


def sampler_config(config: ml_collections.ConfigDict, names: tuple[str, ...]) -> SamplerConfig:
    t = config.train
    return SamplerConfig(
        batch_size=int(t.batch_size),
        obs_max=int(t.obs_max),
        num_targets=int(t.num_targets),
        modalities=names,
        availability=str(t.availability),
        drop_prob=float(t.drop_prob),
        dirichlet_alpha=float(t.dirichlet_alpha),
        target_sampling=str(t.get("target_sampling", "all") or "all"),
    )


def check_resume_config(workdir: pathlib.Path, config: ml_collections.ConfigDict) -> bool:
    """True if workdir holds a run to resume; ValueError if its config differs (unless allowed)."""
    if not (workdir / ckpt_lib.CONFIG_NAME).is_file():
        return False
    old = json.loads((workdir / ckpt_lib.CONFIG_NAME).read_text())
    diffs = ckpt_lib.config_differences(
        old, ckpt_lib.config_to_dict(config), ignore=RESUME_MUTABLE_KEYS
    )
    if diffs and not config.train.get("allow_config_change", False):
        shown = "\n  ".join(diffs[:20])
        raise ValueError(
            f"workdir {workdir} holds a run with a different config:\n  {shown}\n"
            "Use another --workdir, or set --config.train.allow_config_change=True to resume "
            "with the new config anyway."
        )
    return True


# config.train keys that change the compiled train step (the rest only steer the loop).
PROGRAM_KEYS = (
    "batch_size",
    "obs_max",
    "num_targets",
    "availability",
    "drop_prob",
    "dirichlet_alpha",
    "learning_rate",
    "grad_clip_norm",
    "debug_nan_step",
    "debug_nan_modality",
    "target_sampling",
    "lr_schedule",
    "warmup_steps",
    "final_lr_fraction",
)


@dataclasses.dataclass(frozen=True)
class ModelPrograms:
    """The model of one config.model and its jitted init and evaluation."""

    model: DMBN
    specs: dict
    init: Callable  # key -> params
    eval_chunk: Callable

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.specs)


@dataclasses.dataclass(frozen=True)
class Programs(ModelPrograms):
    """ModelPrograms plus the optimizer and jitted train steps of one (model, train) config."""

    sampler_cfg: SamplerConfig = None
    tx: optax.GradientTransformation = None
    fused_step: Callable = None
    batch_step: Callable = None
    fused_step_fn: Callable = None  # fused_step before jit (to vmap: seed studies)


def _json_key(tree) -> str:
    return json.dumps(tree, sort_keys=True)


def build_programs(
    config: ml_collections.ConfigDict, mesh: jax.sharding.Mesh | None = None
) -> Programs:
    """Programs for ``config``, cached per process: runs with equal configs (resuming, tests,
    sweeps) reuse the compiled functions; evaluation and init are shared per model config.
    mesh: train steps data parallel over it (parallel.py); None: plain jit."""
    model_key = _json_key(ckpt_lib.config_to_dict(config.model))
    train = {k: config.train.get(k) for k in PROGRAM_KEYS}
    if config.train.get("lr_schedule", "constant") not in (None, "constant"):
        train["steps"] = int(config.train.steps)  # the decay's horizon is in the optimizer
    train_key = _json_key(train)
    return _programs(model_key, train_key, mesh)


@functools.lru_cache(maxsize=8)
def _model_programs(model_key: str) -> ModelPrograms:
    model_config = ckpt_lib.config_from_json(model_key)
    model = DMBN(model_config)
    specs = modality_specs_from_config(model_config)
    # The init key is an 'rbg' key: the threefry hash inlined for every parameter makes the
    # init program several times slower to compile on CPU. Deterministic per platform.
    init = jax.jit(lambda seed: model.init(_init_key(seed), *dummy_inputs(model_config)))
    return ModelPrograms(model, specs, init, make_eval_chunk(model, specs))


def _init_key(seed: jax.Array) -> jax.Array:
    return jax.random.key(seed, impl="rbg")


@functools.lru_cache(maxsize=8)
def _programs(model_key: str, train_key: str, mesh: jax.sharding.Mesh | None) -> Programs:
    base = _model_programs(model_key)
    train = ml_collections.ConfigDict(json.loads(train_key))
    config = ml_collections.ConfigDict({"train": train})
    sampler_cfg = sampler_config(config, base.names)
    nan_step = -1 if train.debug_nan_step is None else int(train.debug_nan_step)
    nan_mod = str(train.debug_nan_modality or "")
    model, specs = base.model, base.specs
    return Programs(
        **{f.name: getattr(base, f.name) for f in dataclasses.fields(ModelPrograms)},
        sampler_cfg=sampler_cfg,
        tx=make_optimizer(train),
        fused_step=make_sample_and_step(model, specs, sampler_cfg, nan_step, nan_mod, mesh),
        batch_step=make_batch_step(model, specs, nan_step, nan_mod, mesh),
        fused_step_fn=make_sample_and_step_fn(model, specs, sampler_cfg, nan_step, nan_mod, mesh),
    )


def init_params(config: ml_collections.ConfigDict, seed: int):
    """Fresh float32 parameters of config.model for a seed (one jitted init)."""
    programs = _model_programs(_json_key(ckpt_lib.config_to_dict(config.model)))
    return programs.init(seed)["params"]


def initial_state(config: ml_collections.ConfigDict, programs: Programs) -> TrainState:
    """Step-0 state: params from seed, run key (threefry, uint32 [2]) from seed + 1."""
    seed = int(config.train.seed)
    params = programs.init(seed)["params"]
    run_key = jax.random.PRNGKey(seed + 1)
    return create_train_state(params, programs.model.apply, programs.tx, run_key)


def _placement(nbytes: int, config: ml_collections.ConfigDict, mesh) -> str:
    """'replicated' | 'episode' | 'host' per config.data.on_device (parallel.choose_placement)."""
    return parallel.choose_placement(
        str(config.data.get("on_device", "auto")),
        nbytes,
        mesh,
        parallel.device_bytes_limit(mesh),
        float(config.data.get("device_fraction", 0.5)),
    )


def _fits_on_device(data: TrajectoryData, config: ml_collections.ConfigDict) -> bool:
    """For single-device trainers (the MVAE baseline): whether ``data`` goes on the device."""
    size = sum(np.asarray(a).nbytes for a in jax.tree.leaves(data))
    return _placement(size, config, parallel.make_mesh(devices=jax.devices()[:1])) != "host"


def _resolve_dataset(config: ml_collections.ConfigDict, workdir: pathlib.Path):
    """The dataset; process 0 first when it is imported into the workdir ('reference')."""
    if str(config.data.source) != "reference" or jax.process_count() == 1:
        return data_source.resolve_dataset(config.data, workdir)
    main = parallel.is_main_process()
    dataset = data_source.resolve_dataset(config.data, workdir) if main else None
    parallel.sync("dataset_imported")
    return dataset if main else data_source.resolve_dataset(config.data, workdir)


def train_and_evaluate(
    config: ml_collections.ConfigDict, workdir, mesh: jax.sharding.Mesh | None = None
) -> TrainResult:
    """Train DMBN per ``config`` in ``workdir`` (resuming if it holds a run). See module doc.

    mesh: the devices to train on (default ``parallel.make_mesh()``: all of them)."""
    workdir = pathlib.Path(workdir)
    specs = validate_config(config)
    mesh = parallel.make_mesh() if mesh is None else mesh
    parallel.check_batch_size(int(config.train.batch_size), mesh)
    resuming = check_resume_config(workdir, config)
    dataset = _resolve_dataset(config, workdir)
    data_source.check_dataset(dataset, specs, (config.data.train_split, config.data.eval_split))
    split = config.data.train_split
    placement = _placement(parallel.split_nbytes(dataset, split, specs), config, mesh)
    train_data, lengths = parallel.load_split(dataset, split, specs, mesh, placement)
    eval_data, cond = data_source.load_eval_split(
        dataset, config.data.eval_split, specs, config.eval, int(config.eval.max_episodes)
    )

    # This process's training episodes: the constant-prediction level of the collapse check.
    watch = collapse_detector(
        config.train, constant_prediction_errors(train_data, eval_data, specs)
    )
    logging.info("training on %s, dataset %s", parallel.describe(mesh), placement)
    trainer = build_programs(config, mesh)
    ckpt = ckpt_lib.Checkpointer(workdir, keep=int(config.train.keep_checkpoints))
    state = parallel.replicate(initial_state(config, trainer), mesh)
    if resuming and ckpt.latest_step() is not None:
        state = parallel.replicate(ckpt.restore(state), mesh)
        logging.info("resumed %s at step %d", workdir, int(state.step))
    if parallel.is_main_process():
        ckpt_lib.save_config(workdir, config)

    on_device = placement != "host"
    data = parallel.place_dataset(train_data, lengths, mesh, placement) if on_device else train_data
    logger = MetricLogger(workdir, enabled=parallel.is_main_process())
    try:
        state, final, initial = _loop(
            config, trainer, ckpt, logger, state, data, on_device, eval_data, cond, mesh, watch
        )
        if config.get("figure") is not None and config.figure.get("enabled", False):
            _, best = ckpt.restore_params(state.params, which="best")
            if parallel.is_main_process():
                best = parallel.local_copy(best)
                path = write_quickstart_figure(workdir, params=best, config=config, overwrite=True)
                logging.info("wrote %s", path)
        warnings = [] if watch is None else list(watch.warnings)
        return TrainResult(state, final, initial, workdir, warnings)
    finally:
        logger.close()
        ckpt.close()


def _evaluate(trainer, params, eval_data, cond, config) -> dict[str, float]:
    """Validation metrics, computed on one device of this process (the same on every process;
    one compile serves every mesh)."""
    params = parallel.local_copy(params)
    return evaluate_trajectories(
        trainer.eval_chunk, params, eval_data, cond, int(config.eval.chunk_episodes)
    )


def _loop(config, trainer, ckpt, logger, state, data, on_device, eval_data, cond, mesh, watch):
    """The training loop (loop.run_loop); returns (state, last val metrics, step-0 or None)."""
    names = trainer.names
    batch_size = int(config.train.batch_size)
    rows = parallel.process_batch_rows(batch_size, mesh)  # this process's rows of each batch

    def host_batch(state, step: int):
        key = jax.random.fold_in(state.rng, step)
        idx = sample_indices_jit(key, data.lengths, tmax=data.t.shape[1], cfg=trainer.sampler_cfg)
        idx = jax.tree.map(lambda x: x[rows], jax.device_get(idx))
        return parallel.global_batch(gather_batch(data, idx, names), batch_size, mesh)

    def train_step(state, step: int):
        if on_device:
            return trainer.fused_step(state, data)
        return trainer.batch_step(state, host_batch(state, step))

    hooks = run_hooks(
        train_step,
        check=lambda step, metrics: check_metrics(step, metrics, ckpt, "nll_"),
        evaluate=lambda params: _evaluate(trainer, params, eval_data, cond, config),
        best_value=lambda m: float(parallel.broadcast_from_main(m[config.eval.best_metric])),
        ckpt=ckpt,
        logger=logger,
        main=parallel.is_main_process(),
        watch=watch,
    )
    return run_loop(config, state, int(state.step), int(config.train.steps), hooks)
