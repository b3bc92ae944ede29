"""The training loop of every training (training/run.py builds its hooks).

Each step's metrics are checked one step late, so the host never stalls the device; a log,
evaluation or checkpoint boundary checks at once. A non-finite step raises NonFiniteLossError
before anything is saved after it, so the last good checkpoint stays in place.

SIGTERM (a preemption, a scheduler's stop) and SIGINT (Ctrl-C) do not kill the loop: it
finishes the step under way, checks it, saves a checkpoint of it and raises TrainingInterrupted,
so the run resumes exactly there. A second Ctrl-C while that happens raises KeyboardInterrupt
at once (nothing more is saved). Only in a single-process run (several processes would have to
agree on the step), and only when the loop runs in the main thread (where Python delivers
signals).

``CollapseDetector`` watches the logged and validation metrics (``LoopHooks.watch``) and warns,
naming the step, when training looks collapsed: a validation error no better than predicting
the training set's mean everywhere, or a gradient norm below a threshold.
"""

from __future__ import annotations

import contextlib
import dataclasses
import signal
import threading
import time
from collections.abc import Callable, Iterator, Mapping

import jax
import ml_collections
import numpy as np
from absl import logging

from dmbn_jax.training import sharding
from dmbn_jax.training.reporting import announce_first_call, progress_bar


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
def stop_on_signal(
    signums: tuple[int, ...] = (signal.SIGTERM, signal.SIGINT),
) -> Iterator[StopRequest]:
    """``with stop_on_signal() as stop:`` the signals only set ``stop.signum`` while the block
    runs (a second SIGINT raises KeyboardInterrupt: Ctrl-C twice stops at once); the previous
    handlers are put back after. A no-op outside the main thread and in a multi-process run."""
    request = StopRequest()
    if threading.current_thread() is not threading.main_thread() or jax.process_count() > 1:
        yield request
        return

    def handler(signum, frame):
        del frame
        if signum == signal.SIGINT and request.signum is not None:
            raise KeyboardInterrupt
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


@dataclasses.dataclass
class CollapseDetector:
    """Warns (absl logging.warning, and kept in ``warnings``) when training looks collapsed.

    constant: validation metric -> its value for a constant prediction (the training set's mean
    frame / vector at every step): every evaluation after step 0 where some validation error is
    >= tolerance x its level warns once, naming the step and those metrics. min_grad_norm > 0:
    the first logged gradient norm below it warns. ``prefix`` names the run (e.g. a seed).
    """

    constant: Mapping[str, float]
    tolerance: float = 1.0
    min_grad_norm: float = 0.0
    prefix: str = ""
    warnings: list = dataclasses.field(default_factory=list)

    def _warn(self, step: int, key: str, message: str) -> None:
        self.warnings.append((step, key, message))
        logging.warning("%straining may have collapsed at step %d: %s", self.prefix, step, message)

    def __call__(self, split: str, step: int, metrics: Mapping[str, float] | None) -> None:
        if not metrics:
            return
        if split == "train" and self.min_grad_norm > 0 and "grad_norm" in metrics:
            g = float(metrics["grad_norm"])
            if g < self.min_grad_norm and not any(k == "grad_norm" for _, k, _ in self.warnings):
                self._warn(step, "grad_norm", f"gradient norm {g:.3g} < {self.min_grad_norm:.3g}")
        if split != "val" or step <= 0:
            return
        flat = [
            f"{key} {float(metrics[key]):.4g} >= {level:.4g}"
            for key, level in self.constant.items()
            if key in metrics and level > 0 and float(metrics[key]) >= self.tolerance * level
        ]
        if flat:  # one line per evaluation, naming every metric at the constant level
            self._warn(
                step,
                "val",
                "validation errors no better than predicting the training mean everywhere: "
                + ", ".join(flat),
            )


def collapse_detector(
    train_config: ml_collections.ConfigDict, constant: Mapping[str, float], prefix: str = ""
) -> CollapseDetector | None:
    """The detector ``config.train`` asks for: ``collapse_tolerance`` (default 1.0; 0 = no
    validation check) and ``collapse_grad_norm`` (default 0 = no gradient check); None if both
    are off."""
    tolerance = float(train_config.get("collapse_tolerance", 1.0))
    grad = float(train_config.get("collapse_grad_norm", 0.0))
    if tolerance <= 0 and grad <= 0:
        return None
    levels = dict(constant) if tolerance > 0 else {}
    return CollapseDetector(levels, tolerance, grad, prefix)


@dataclasses.dataclass(frozen=True)
class LoopHooks:
    """What differs between trainers (one run, or a seed study of stacked states).

    step: (state, step index) -> (state, device metrics); check: (step, device metrics) -> host
    metrics (raises on a non-finite step); log: (step, host metrics, steps/s) -> None;
    evaluate: (state, step, record) -> validation metrics, which it logs and keeps the best
    parameters by when ``record`` (and step > 0); save: state -> None (a checkpoint); loss:
    host metrics -> the float the progress bar shows (None: nothing); main: whether this
    process shows progress; watch: (split 'train' | 'val', step, metrics) -> None, called with
    every logged and every validation record (e.g. a ``CollapseDetector``).
    """

    step: Callable
    check: Callable
    log: Callable
    evaluate: Callable
    save: Callable
    loss: Callable = dataclasses.field(default=lambda metrics: metrics.get("loss"))
    main: bool = True
    watch: Callable = dataclasses.field(default=lambda split, step, metrics: None)


def _out_of_time(began: float, limit: float) -> bool:
    """Whether ``limit`` s have passed since ``began``, as process 0 sees it (all stop together)."""
    late = np.asarray(time.perf_counter() - began > limit)
    return bool(sharding.broadcast_from_main(late))


def run_loop(config: ml_collections.ConfigDict, state, start: int, total: int, hooks: LoopHooks):
    """Train from step ``start`` to ``total``; returns (state, last val metrics, step-0 val
    metrics or None). config.train gives the log / eval / checkpoint cadence and
    ``time_limit_s`` (absent or 0: none): a wall budget from the call (compiles included),
    checked at log boundaries (process 0 decides), after which the run evaluates, saves and
    stops early; config.eval.at_start whether step 0 is evaluated."""
    tc = config.train
    limit, began = float(tc.get("time_limit_s", 0) or 0), time.perf_counter()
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
            out_of_time = log and limit > 0 and _out_of_time(began, limit) and done < total
            signalled = stop.signum is not None
            do_eval = done % tc.eval_every == 0 or done == total or out_of_time
            save = done % tc.checkpoint_every == 0 or done == total or out_of_time or signalled
            if log or do_eval or save:
                last_metrics, pending = hooks.check(*pending), None
            if log:
                rate = window_steps / max(time.perf_counter() - window_start, 1e-9)
                hooks.log(done, last_metrics, rate)
                hooks.watch("train", done, last_metrics)
                window_start, window_steps = time.perf_counter(), 0
            if progress is not None:
                progress.update(1)
                loss = None if last_metrics is None else hooks.loss(last_metrics)
                if loss is not None:
                    progress.set_postfix(loss=f"{loss:.4g}", refresh=False)
            if do_eval:
                eval_metrics = hooks.evaluate(state, done, True)
                hooks.watch("val", done, eval_metrics)
            if save:
                hooks.save(state)
            if signalled:
                if progress is not None:
                    progress.close()
                raise TrainingInterrupted(done, stop.signum)
            if out_of_time:
                logging.warning(
                    "time_limit_s=%g reached: stopped at step %d of %d", limit, done, total
                )
                break
    if pending is not None:
        hooks.check(*pending)
    if progress is not None:
        progress.close()
    if eval_metrics is None:  # nothing to train and no step-0 evaluation
        eval_metrics = hooks.evaluate(state, start, False)
    return state, eval_metrics, initial
