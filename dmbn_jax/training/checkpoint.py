"""Checkpoints with orbax: the last N training states, and the best parameters by a val metric.

Layout under the workdir:
    checkpoints/<step>/{params, state}   last ``keep`` full states (state = step, rng, opt_state)
    best/<step>/{params}                 parameters with the lowest validation metric so far
    config.json                          the run's config (written once, compared on resume)
"""

from __future__ import annotations

import json
import os
import pathlib
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import orbax.checkpoint as ocp

CHECKPOINT_DIR = "checkpoints"
BEST_DIR = "best"
CONFIG_NAME = "config.json"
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


def _manager(directory: pathlib.Path, items: tuple[str, ...], **options) -> ocp.CheckpointManager:
    opts = ocp.CheckpointManagerOptions(create=True, enable_async_checkpointing=False, **options)
    return ocp.CheckpointManager(directory.absolute(), options=opts, item_names=items)


class Checkpointer:
    """Saves and restores training states and best parameters of one workdir."""

    def __init__(self, workdir: str | os.PathLike, keep: int = 3):
        if keep < 1:
            raise ValueError(f"keep must be >= 1, got {keep}")
        self.workdir = pathlib.Path(workdir)
        self._last = _manager(self.workdir / CHECKPOINT_DIR, ("params", "state"), max_to_keep=keep)
        self._best = _manager(
            self.workdir / BEST_DIR,
            ("params",),
            max_to_keep=1,
            best_fn=lambda m: m["value"],
            best_mode="min",
        )

    def latest_step(self) -> int | None:
        return self._last.latest_step()

    def best_step(self) -> int | None:
        return self._best.best_step()

    def all_steps(self) -> list[int]:
        return list(self._last.all_steps())

    def save(self, state) -> None:
        """Save a TrainState (params, opt_state, step, rng) at its step."""
        step = int(jax.device_get(state.step))
        if step in self._last.all_steps():
            return
        self._last.save(
            step,
            args=ocp.args.Composite(
                params=ocp.args.StandardSave(state.params),
                state=ocp.args.StandardSave(_state_tree(state)),
            ),
        )
        self._last.wait_until_finished()

    def save_best(self, step: int, params: Any, value: float) -> bool:
        """Keep ``params`` if ``value`` (lower is better) beats the best so far; True if kept."""
        if not np.isfinite(value):
            return False
        best = self._best.best_step()
        if best is not None:
            best_value = self._best_value()
            if best_value is not None and value >= best_value:
                return False
        if step in self._best.all_steps():
            return False
        self._best.save(
            int(step),
            args=ocp.args.Composite(params=ocp.args.StandardSave(params)),
            metrics={"value": float(value)},
        )
        self._best.wait_until_finished()
        return True

    def best_value(self) -> float | None:
        return self._best_value()

    def _best_value(self) -> float | None:
        step = self._best.best_step()
        if step is None:
            return None
        metrics = self._best.metrics(step)
        return None if metrics is None else float(metrics["value"])

    def restore(self, template, step: int | None = None):
        """Restore a full TrainState shaped like ``template`` (latest step by default)."""
        step = self.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint under {self.workdir / CHECKPOINT_DIR}")
        restored = self._last.restore(
            step,
            args=ocp.args.Composite(
                params=ocp.args.StandardRestore(_abstract(template.params)),
                state=ocp.args.StandardRestore(_abstract(_state_tree(template))),
            ),
        )
        tree = _like(_state_tree(template), restored["state"])
        return template.replace(
            params=_like(template.params, restored["params"]),
            opt_state=tree["opt_state"],
            step=tree["step"],
            rng=tree["rng"],
        )

    def restore_params(self, template_params, which: str = "best"):
        """(step, params): ``which`` = 'best' (falls back to latest if none) or 'latest'."""
        if which not in ("best", "latest"):
            raise ValueError(f"which must be 'best' or 'latest', got {which!r}")
        manager, step = self._last, self._last.latest_step()
        if which == "best" and self._best.best_step() is not None:
            manager, step = self._best, self._best.best_step()
        if step is None:
            raise FileNotFoundError(f"no checkpoint under {self.workdir}")
        restored = manager.restore(
            step,
            args=ocp.args.Composite(params=ocp.args.StandardRestore(_abstract(template_params))),
        )
        return step, restored["params"]

    def close(self) -> None:
        self._last.close()
        self._best.close()


def _state_tree(state) -> dict:
    return {"step": state.step, "rng": state.rng, "opt_state": state.opt_state}


def _like(template, restored):
    """Restored leaves with the template's dtypes, as uncommitted arrays like a fresh state's,
    so that jitted functions see identical argument types and do not recompile."""
    return jax.tree.map(lambda t, r: jnp.asarray(np.asarray(r), dtype=t.dtype), template, restored)


def _abstract(tree):
    """Restore targets: shape, dtype and sharding of each leaf. A leaf without a sharding (e.g.
    from jax.eval_shape) gets this process's first device, never the saving run's devices,
    which may not exist here (another device count, or process count)."""
    local = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])

    def target(x):
        x = ocp.utils.to_shape_dtype_struct(x)
        if getattr(x, "sharding", None) is None:
            x = jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=local)
        return x

    return jax.tree.map(target, tree)


def has_checkpoint(workdir: str | os.PathLike) -> bool:
    path = pathlib.Path(workdir) / CHECKPOINT_DIR
    return path.is_dir() and any(p.name.isdigit() for p in path.iterdir())


# --- the run's config --------------------------------------------------------------------------


def config_to_dict(config: ml_collections.ConfigDict) -> dict:
    """JSON-compatible dict of a config (tuples become lists)."""
    return json.loads(config.to_json())


def save_config(workdir: str | os.PathLike, config: ml_collections.ConfigDict) -> pathlib.Path:
    """Write ``<workdir>/config.json`` atomically."""
    path = pathlib.Path(workdir) / CONFIG_NAME
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(config_to_dict(config), indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)
    return path


def load_config(workdir: str | os.PathLike) -> ml_collections.ConfigDict:
    """The config a workdir was trained with (lists in it stay lists; shapes compare as values)."""
    path = pathlib.Path(workdir) / CONFIG_NAME
    if not path.is_file():
        raise FileNotFoundError(f"no {CONFIG_NAME} in {workdir}: not a training workdir")
    return config_from_json(path.read_text())


def config_from_json(text: str) -> ml_collections.ConfigDict:
    """ConfigDict from JSON (lists become tuples, as configs hold shapes and feature lists)."""
    return ml_collections.ConfigDict(_tuplify(json.loads(text)))


def _tuplify(tree):
    """Lists -> tuples (configs use tuples for shapes and feature lists)."""
    if isinstance(tree, dict):
        return {k: _tuplify(v) for k, v in tree.items()}
    if isinstance(tree, list):
        return tuple(_tuplify(v) for v in tree)
    return tree


def config_differences(
    old: dict, new: dict, ignore: tuple[str, ...] = (), prefix: str = ""
) -> list[str]:
    """Dotted keys whose values differ between two config dicts (``ignore``: dotted keys)."""
    diffs = []
    for key in sorted(set(old) | set(new)):
        dotted = f"{prefix}{key}"
        if dotted in ignore:
            continue
        a, b = old.get(key, "<missing>"), new.get(key, "<missing>")
        if isinstance(a, dict) and isinstance(b, dict):
            diffs += config_differences(a, b, ignore, dotted + ".")
        elif a != b:
            diffs.append(f"{dotted}: {a!r} -> {b!r}")
    return diffs


def check_resume_config(workdir: str | os.PathLike, config: ml_collections.ConfigDict) -> bool:
    """True if workdir holds a run to resume; ValueError if its config differs (unless
    config.train.allow_config_change) in a key outside RESUME_MUTABLE_KEYS."""
    path = pathlib.Path(workdir) / CONFIG_NAME
    if not path.is_file():
        return False
    old = json.loads(path.read_text())
    diffs = config_differences(old, config_to_dict(config), ignore=RESUME_MUTABLE_KEYS)
    if diffs and not config.train.get("allow_config_change", False):
        shown = "\n  ".join(diffs[:20])
        raise ValueError(
            f"workdir {workdir} holds a run with a different config:\n  {shown}\n"
            "Use another --workdir, or set --config.train.allow_config_change=True to resume "
            "with the new config anyway."
        )
    return True
