"""Trainers by ``config.model.name``, and one training run as the commands make it.

`train(config, workdir)`: check the config, lock the workdir (a second process on it fails at
once), check a resumed workdir's config (before any data work), resolve the dataset
(experiments/datasets.py: a path, the published data, a simulated set), call the trainer's
``train_and_evaluate(config, workdir, dataset, eval_images=...)``, then write the quickstart
figure when ``config.figure.enabled``. With the figure enabled the trainer is also handed
``eval_images``, which draws the figure and a predicted-vs-true frame strip at each evaluation
for TensorBoard. The library's trainers know nothing of data sources, registries or figures.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
from collections.abc import Callable
from typing import Any

import ml_collections
from absl import logging

from dmbn_jax.data import Dataset
from dmbn_jax.figures.quickstart import quickstart_images, write_quickstart_figure
from dmbn_jax.io import locks
from dmbn_jax.training import checkpoint as ckpt_lib
from dmbn_jax.training import sharding
from dmbn_jax.training.dmbn import settings as dmbn_settings
from dmbn_jax.training.dmbn import trainer as dmbn_train
from dmbn_jax.training.mvae import trainer as mvae_train
from dmbn_jax.training.train_state import TrainResult
from experiments import datasets


@dataclasses.dataclass(frozen=True)
class Trainer:
    """validate: config -> typed settings (ValueError 'invalid config: ...');
    train_and_evaluate: (config, workdir, dataset) -> TrainResult."""

    validate: Callable[[ml_collections.ConfigDict], Any]
    train_and_evaluate: Callable[..., TrainResult]


TRAINERS: dict[str, Trainer] = {
    "dmbn": Trainer(dmbn_settings.validate_config, dmbn_train.train_and_evaluate),
    "mvae": Trainer(mvae_train.validate_config, mvae_train.train_and_evaluate),
}


def get_trainer(name: str) -> Trainer:
    """The trainer registered for ``name`` (ValueError if unknown)."""
    if name not in TRAINERS:
        raise ValueError(f"unknown model name {name!r}; registered: {sorted(TRAINERS)}")
    return TRAINERS[name]


def model_name(config: ml_collections.ConfigDict) -> str:
    return str(config.model.get("name", "dmbn"))


def train(config: ml_collections.ConfigDict, workdir: str | os.PathLike) -> TrainResult:
    """One run of ``config`` in ``workdir`` (resuming it if it holds one); see module doc."""
    workdir = pathlib.Path(workdir)
    trainer = get_trainer(model_name(config))
    trainer.validate(config)
    with locks.locked(workdir, "workdir", enabled=sharding.is_main_process()):
        ckpt_lib.check_resume_config(workdir, config)
        dataset = datasets.resolve_dataset(config.data, workdir)
        images = eval_images(config, dataset) if figure_enabled(config) else None
        result = trainer.train_and_evaluate(config, workdir, dataset, eval_images=images)
        if figure_enabled(config):
            write_figure(config, workdir, result, dataset)
    return result


def eval_images(config: ml_collections.ConfigDict, dataset: Dataset) -> Callable:
    """The trainer's evaluation hook: (step, params) -> {'quickstart': the figure, 'frames':
    predicted-vs-true frames} as uint8 arrays for TensorBoard."""
    return lambda step, params: quickstart_images(params, config, dataset, step)


def figure_enabled(config: ml_collections.ConfigDict) -> bool:
    return config.get("figure") is not None and bool(config.figure.get("enabled", False))


def write_figure(
    config: ml_collections.ConfigDict,
    workdir: pathlib.Path,
    result: TrainResult,
    dataset: Dataset,
) -> pathlib.Path | None:
    """The quickstart figure of a finished DMBN run from its best parameters (every process
    restores them together; process 0 draws). Returns its path on process 0."""
    ckpt = ckpt_lib.Checkpointer(workdir, keep=int(config.train.keep_checkpoints))
    try:
        _, best = ckpt.restore_params(result.state.params, which="best")
    finally:
        ckpt.close()
    if not sharding.is_main_process():
        return None
    best = sharding.local_copy(best)
    path = write_quickstart_figure(workdir, dataset, params=best, config=config, overwrite=True)
    logging.info("wrote %s", path)
    return path
