"""The training loop shared by DMBN (training/train.py) and the MVAE baseline (mvae_train.py).

Each step's metrics are checked one step late, so the host never stalls the device; a log,
evaluation or checkpoint boundary checks at once. A non-finite step raises NonFiniteLossError
before anything is saved after it, so the last good checkpoint stays in place.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Callable

import jax
import ml_collections
import numpy as np


class NonFiniteLossError(FloatingPointError):
    """Training hit a non-finite loss or gradient; the last good checkpoint is kept."""


def check_metrics(step: int, metrics: dict, ckpt, loss_prefix: str, what: str = "loss") -> dict:
    """Host copy of a step's metrics; NonFiniteLossError if that step was not finite.

    metrics: device scalars incl. 'finite' (1.0 when the loss and gradient were finite) and one
    '<loss_prefix><modality>' per modality, used to name the offending modalities.
    """
    metrics = {k: float(v) for k, v in jax.device_get(metrics).items()}
    if metrics["finite"] >= 1.0:
        return metrics
    losses = {k: v for k, v in metrics.items() if k.startswith(loss_prefix)}
    bad = [k[len(loss_prefix) :] for k, v in losses.items() if not np.isfinite(v)]
    where = f"modalities {bad}" if bad else "the gradient (all losses finite)"
    last = ckpt.latest_step()
    kept = f"last good checkpoint: step {last}" if last is not None else "no checkpoint saved"
    raise NonFiniteLossError(
        f"non-finite {what} at training step {step} in {where}: {losses}; training stopped, "
        f"the state was not updated and nothing was saved after it ({kept})"
    )


@dataclasses.dataclass(frozen=True)
class LoopHooks:
    """What differs between trainers.

    step: (state, step index) -> (state, device metrics); check: (step, metrics) -> host
    metrics (raises on a non-finite step); evaluate: params -> validation metrics; best_value:
    validation metrics -> the float the best checkpoint is chosen by (the same on every
    process); main: whether this process shows progress.
    """

    step: Callable
    check: Callable
    evaluate: Callable
    best_value: Callable
    main: bool = True


def run_loop(config: ml_collections.ConfigDict, state, total: int, hooks: LoopHooks, ckpt, logger):
    """Train from state.step to ``total``; returns (state, last val metrics, step-0 val metrics
    or None). config.train gives the log / eval / checkpoint cadence; config.eval.at_start."""
    tc = config.train
    start = int(state.step)
    initial = None
    if start == 0 and config.eval.get("at_start", True):
        initial = hooks.evaluate(state.params)
        logger.write(0, initial, split="val")
    eval_metrics: dict[str, float] = dict(initial or {})
    progress = progress_bar(tc, start, total) if hooks.main else None
    pending, last_metrics = None, {}  # pending: (step, device metrics) checked one step late
    window_start, window_steps = time.perf_counter(), 0
    for step in range(start, total):
        state, metrics = hooks.step(state, step)
        if pending is not None:
            last_metrics = hooks.check(*pending)
        pending, done = (step, metrics), step + 1
        window_steps += 1
        log = done % tc.log_every == 0
        do_eval = done % tc.eval_every == 0 or done == total
        save = done % tc.checkpoint_every == 0 or done == total
        if log or do_eval or save:
            last_metrics, pending = hooks.check(*pending), None
        if log:
            rate = window_steps / max(time.perf_counter() - window_start, 1e-9)
            logger.write(done, {**last_metrics, "steps_per_s": rate}, split="train")
            window_start, window_steps = time.perf_counter(), 0
        if progress is not None:
            progress.update(1)
            if last_metrics:
                progress.set_postfix(loss=f"{last_metrics['loss']:.4g}", refresh=False)
        if do_eval:
            eval_metrics = hooks.evaluate(state.params)
            logger.write(done, eval_metrics, split="val")
            ckpt.save_best(done, state.params, hooks.best_value(eval_metrics))
        if save:
            ckpt.save(state)
    if pending is not None:
        hooks.check(*pending)
    if progress is not None:
        progress.close()
    if start >= total and not eval_metrics:
        eval_metrics = hooks.evaluate(state.params)
    logger.flush()
    return state, eval_metrics, initial


def progress_bar(tc: ml_collections.ConfigDict, start: int, total: int):
    """A tqdm bar over the steps left (None when config.train.progress is off or none are)."""
    if not tc.get("progress", True) or start >= total:
        return None
    from tqdm import tqdm

    interactive = sys.stderr.isatty()
    return tqdm(
        total=total,
        initial=start,
        unit="step",
        dynamic_ncols=True,
        smoothing=0.1,
        mininterval=0.5 if interactive else 30.0,  # logs: a line every 30 s, not every step
    )
