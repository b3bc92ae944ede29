"""Training tasks by ``config.model.name``, and one training run as the commands make it.

`train(config, workdir)`: the library's one training setup (dmbn_jax/training/run.py: config
check, workdir lock, resume check, then data) with the model's task, handed what the library
does not know: the data source, resolved under the lock after the resume check
(experiments/datasets.py: a path, the published data, a simulated set), and, when
``config.figure.enabled``, ``eval_images`` (the figure and a predicted-vs-true frame strip at
each evaluation, for TensorBoard) and the quickstart figure once training has finished.
"""

from __future__ import annotations

import functools
import os
import pathlib
from collections.abc import Callable

import ml_collections
from absl import logging

from dmbn_jax.data import Dataset
from dmbn_jax.figures.quickstart import quickstart_images, write_quickstart_figure
from dmbn_jax.training import checkpoint as ckpt_lib
from dmbn_jax.training import sharding
from dmbn_jax.training.dmbn.trainer import DMBNTask
from dmbn_jax.training.mvae.trainer import MVAETask
from dmbn_jax.training.run import Task, run
from dmbn_jax.training.train_state import TrainResult
from experiments import datasets

TASKS: dict[str, Callable[[], Task]] = {"dmbn": DMBNTask, "mvae": MVAETask}


def get_task(name: str) -> Task:
    """A new training task of model ``name`` (ValueError if unknown)."""
    if name not in TASKS:
        raise ValueError(f"unknown model name {name!r}; registered: {sorted(TASKS)}")
    return TASKS[name]()


def model_name(config: ml_collections.ConfigDict) -> str:
    return str(config.model.get("name", "dmbn"))


def train(config: ml_collections.ConfigDict, workdir: str | os.PathLike) -> TrainResult:
    """One run of ``config`` in ``workdir`` (resuming it if it holds one); see module doc."""
    workdir = pathlib.Path(workdir)
    task = get_task(model_name(config))
    figure = figure_enabled(config)
    return run(
        config,
        workdir,
        lambda: datasets.resolve_dataset(config.data, workdir),
        task,
        images=functools.partial(eval_images, config) if figure else None,
        after=functools.partial(write_figure, config, workdir) if figure else None,
    )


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
