"""The training loop shared by DMBN (training/dmbn/train.py) and the MVAE (training/mvae/train.py).

Each step's metrics are checked one step late, so the host never stalls the device; a log,
evaluation or checkpoint boundary checks at once. A non-finite step raises NonFiniteLossError
before anything is saved after it, so the last good checkpoint stays in place.

SIGTERM (a preemption, a scheduler's stop) does not kill the loop: it finishes the step under
way, checks it, saves a checkpoint of it and raises TrainingInterrupted, so the run resumes
exactly there. Only in a single-process run (several processes would have to agree on the
step), and only when the loop runs in the main thread (where Python delivers signals).
"""

from __future__ import annotations

import contextlib
import dataclasses
import signal
import threading
import time
from collections.abc import Callable, Iterator

import jax
import ml_collections
import numpy as np
from absl import logging

from dmbn_jax.training.progress import announce_first_call, progress_bar


class NonFiniteLossError(FloatingPointError):
    """Training hit a non-finite loss or gradient; the last good checkpoint is kept."""


class TrainingInterrupted(Exception):
    """A signal stopped training after a checkpoint of the last finished step was saved."""

    def __init__(self, step: int, signum: int):
        self.step, self.signum = step, signum
        name = signal.Signals(signum).name
        super().__init__(
            f"training stopped by {name} after step {step}; a checkpoint of step {step} was "
            "saved: run the same command again to resume"
        )


@dataclasses.dataclass
class StopRequest:
    """Set by a handled signal: the signal's number (None while none came)."""

    signum: int | None = None


@contextlib.contextmanager
def stop_on_signal(signums: tuple[int, ...] = (signal.SIGTERM,)) -> Iterator[StopRequest]:
    """``with stop_on_signal() as stop:`` the signals only set ``stop.signum`` while the block
    runs; the previous handlers are put back after. A no-op outside the main thread and in a
    multi-process run."""
    request = StopRequest()
    if threading.current_thread() is not threading.main_thread() or jax.process_count() > 1:
        yield request
        return

    def handler(signum, frame):
        del frame
        request.signum = signum

    previous = {s: signal.signal(s, handler) for s in signums}
    try:
        yield request
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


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
    """What differs between trainers (one run, or a seed study of stacked states).

    step: (state, step index) -> (state, device metrics); check: (step, device metrics) -> host
    metrics (raises on a non-finite step); log: (step, host metrics, steps/s) -> None;
    evaluate: (state, step, record) -> validation metrics, which it logs and keeps the best
    parameters by when ``record`` (and step > 0); save: state -> None (a checkpoint); loss:
    host metrics -> the float the progress bar shows (None: nothing); main: whether this
    process shows progress.
    """

    step: Callable
    check: Callable
    log: Callable
    evaluate: Callable
    save: Callable
    loss: Callable = dataclasses.field(default=lambda metrics: metrics.get("loss"))
    main: bool = True


def run_hooks(
    step, check, evaluate, best_value, ckpt, logger, main: bool = True, images=None
) -> LoopHooks:
    """LoopHooks of one run: metrics to ``logger``, checkpoints to ``ckpt`` (a Checkpointer).

    evaluate: params -> validation metrics; best_value: those metrics -> the float the best
    checkpoint is chosen by (the same on every process); images: (step, params) -> name ->
    uint8 [H, W, 3], logged to TensorBoard at each recorded evaluation by the main process
    (drawn by the caller: training draws nothing itself).
    """

    def log(step, metrics, rate):
        logger.write(step, {**metrics, "steps_per_s": rate}, split="train")

    evaluate = announce_first_call(evaluate, "the evaluation")

    def evaluate_state(state, step, record):
        start = time.perf_counter()
        metrics = evaluate(state.params)
        took = time.perf_counter() - start
        if "loss" in metrics:
            logging.info("step %d: validation loss %.6g (%.1f s)", step, metrics["loss"], took)
        if record:
            logger.write(step, metrics, split="val")
            if images is not None and main:
                logger.write_images(step, images(step, state.params))
            if step > 0:
                ckpt.save_best(step, state.params, best_value(metrics))
        return metrics

    return LoopHooks(step, check, log, evaluate_state, ckpt.save, main=main)


def run_loop(config: ml_collections.ConfigDict, state, start: int, total: int, hooks: LoopHooks):
    """Train from step ``start`` to ``total``; returns (state, last val metrics, step-0 val
    metrics or None). config.train gives the log / eval / checkpoint cadence; config.eval
    .at_start whether step 0 is evaluated."""
    tc = config.train
    step_fn = announce_first_call(hooks.step, "the train step")
    initial = None
    if start == 0 and config.eval.get("at_start", True):
        initial = hooks.evaluate(state, 0, True)
    eval_metrics = None if initial is None else dict(initial)
    progress = progress_bar(tc, start, total) if hooks.main else None
    pending, last_metrics = None, None  # pending: (step, device metrics) checked one step late
    window_start, window_steps = time.perf_counter(), 0
    with stop_on_signal() as stop:
        for step in range(start, total):
            state, metrics = step_fn(state, step)
            if pending is not None:
                last_metrics = hooks.check(*pending)
            pending, done = (step, metrics), step + 1
            window_steps += 1
            log = done % tc.log_every == 0
            do_eval = done % tc.eval_every == 0 or done == total
            save = done % tc.checkpoint_every == 0 or done == total
            if log or do_eval or save or stop.signum is not None:
                last_metrics, pending = hooks.check(*pending), None
            if log:
                rate = window_steps / max(time.perf_counter() - window_start, 1e-9)
                hooks.log(done, last_metrics, rate)
                window_start, window_steps = time.perf_counter(), 0
            if progress is not None:
                progress.update(1)
                loss = None if last_metrics is None else hooks.loss(last_metrics)
                if loss is not None:
                    progress.set_postfix(loss=f"{loss:.4g}", refresh=False)
            if do_eval:
                eval_metrics = hooks.evaluate(state, done, True)
            if save or stop.signum is not None:
                hooks.save(state)
            if stop.signum is not None:
                if progress is not None:
                    progress.close()
                raise TrainingInterrupted(done, stop.signum)
    if pending is not None:
        hooks.check(*pending)
    if progress is not None:
        progress.close()
    if eval_metrics is None:  # nothing to train and no step-0 evaluation
        eval_metrics = hooks.evaluate(state, start, False)
    return state, eval_metrics, initial
