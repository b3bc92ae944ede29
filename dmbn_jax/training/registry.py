"""Trainers by ``config.model.name``; imported lazily so a baseline's deps load only when used."""

from __future__ import annotations

import importlib
from collections.abc import Callable

# name -> "module:function"; each function is train_and_evaluate(config, workdir).
TRAINERS: dict[str, str] = {
    "dmbn": "dmbn_jax.training.train:train_and_evaluate",
    "mvae": "dmbn_jax.baselines.mvae_train:train_and_evaluate",
}


def get_trainer(name: str) -> Callable:
    """The train_and_evaluate function registered for ``name`` (ValueError if unknown)."""
    if name not in TRAINERS:
        raise ValueError(f"unknown model name {name!r}; registered: {sorted(TRAINERS)}")
    module_name, func_name = TRAINERS[name].split(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as e:
        raise ValueError(f"trainer for {name!r} ({TRAINERS[name]}) cannot be imported: {e}") from e
    return getattr(module, func_name)
