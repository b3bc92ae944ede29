"""The shared training loop (dmbn_jax/training/loop.py), with fake steps and stores."""

import dataclasses

import ml_collections
import numpy as np
import pytest

from dmbn_jax.training.loop import (
    CollapseDetector,
    LoopHooks,
    NonFiniteLossError,
    check_metrics,
    collapse_detector,
    run_loop,
)


@dataclasses.dataclass
class State:
    step: int = 0
    params: float = 0.0


class Store:
    """Stands in for the Checkpointer and the MetricLogger: records what was saved/written."""

    def __init__(self, latest=None):
        self.saved, self.best, self.rows, self.latest = [], [], [], latest

    def latest_step(self):
        return self.latest

    def save(self, state):
        self.saved.append(state.step)

    def save_best(self, step, params, value):
        self.best.append((step, value))

    def write(self, step, metrics, split):
        self.rows.append((split, step, dict(metrics)))


def config(log_every=2, eval_every=3, checkpoint_every=4, at_start=True):
    return ml_collections.ConfigDict(
        {
            "train": dict(
                log_every=log_every,
                eval_every=eval_every,
                checkpoint_every=checkpoint_every,
                progress=False,
            ),
            "eval": dict(at_start=at_start),
        }
    )


def hooks(checked, store, bad_step=None):
    def step(state, i):
        assert i == state.step
        loss = np.nan if i == bad_step else float(i)
        return State(state.step + 1, state.params + 1), {
            "loss": loss,
            "finite": float(i != bad_step),
            "nll_a": loss,
        }

    def check(i, metrics):
        checked.append(i)
        return check_metrics(i, metrics, Store(latest=3), "nll_")

    def log(i, metrics, rate):
        store.write(i, {**metrics, "steps_per_s": rate}, "train")

    def evaluate(state, i, record):  # as training/run.py: logged, best kept after step 0
        metrics = {"val": -state.params}
        if record:
            store.write(i, metrics, "val")
            if i > 0:
                store.save_best(i, state.params, metrics["val"])
        return metrics

    return LoopHooks(step, check, log, evaluate, store.save)


def test_run_loop_cadence_and_late_checks():
    store, checked = Store(), []
    state, final, initial = run_loop(config(), State(), 0, 7, hooks(checked, store))
    assert state.step == 7 and state.params == 7
    assert initial == {"val": 0.0} and final == {"val": -7.0}
    assert sorted(checked) == list(range(7))  # every step checked exactly once
    assert store.saved == [4, 7]  # every 4 steps and at the end
    assert store.best == [(3, -3.0), (6, -6.0), (7, -7.0)]
    train_rows = [(s, m["loss"]) for split, s, m in store.rows if split == "train"]
    assert train_rows == [(2, 1.0), (4, 3.0), (6, 5.0)]


def test_run_loop_resumes_from_state_step():
    store, checked = Store(), []
    state, _, initial = run_loop(config(), State(step=5, params=5), 5, 7, hooks(checked, store))
    assert state.step == 7 and initial is None and sorted(checked) == [5, 6]


def test_non_finite_step_stops_before_saving():
    store, checked = Store(), []
    with pytest.raises(NonFiniteLossError, match=r"step 3 in modalities \['a'\].*step 3\)"):
        run_loop(config(checkpoint_every=4), State(), 0, 8, hooks(checked, store, bad_step=3))
    assert store.saved == []  # step 4's checkpoint was never written


def test_check_metrics_names_the_gradient_when_losses_are_finite():
    with pytest.raises(NonFiniteLossError, match="the gradient.*no checkpoint saved"):
        check_metrics(9, {"finite": 0.0, "nll_a": 1.0}, Store(), "nll_")
    assert check_metrics(9, {"finite": 1.0, "nll_a": 1.0}, Store(), "nll_") == {
        "finite": 1.0,
        "nll_a": 1.0,
    }


def test_collapse_detector_warns_naming_the_step(caplog):
    """Validation at the constant-prediction level warns at every evaluation where it holds;
    a gradient norm under the threshold warns once, at its first logged step."""
    store, checked = Store(), []
    base = hooks(checked, store)
    # Evaluations at steps 3, 6 and 7 give val = 6 - step: 3 >= the constant level 2 warns,
    # 0 and -1 do not.
    detector = CollapseDetector({"val": 2.0}, tolerance=1.0, min_grad_norm=2.5)

    def evaluate(state, step, record):
        return {"val": 6.0 - state.params}

    def log(step, metrics, rate):
        metrics["grad_norm"] = float(step)  # logged at 2, 4, 6: 2 < 2.5 warns at step 2 only

    watched = dataclasses.replace(base, evaluate=evaluate, log=log, watch=detector)
    with caplog.at_level("WARNING"):
        run_loop(config(), State(), 0, 7, watched)
    assert [(s, k) for s, k, _ in detector.warnings] == [(2, "grad_norm"), (3, "val")]
    assert "collapsed at step 3" in caplog.text and "val 3 >= 2" in caplog.text
    assert "collapsed at step 2: gradient norm 2 < 2.5" in caplog.text
    # Step 0 is never judged (nothing trained yet); step 7 (val -1) is below the level.
    assert all(s > 0 for s, _, _ in detector.warnings)


def test_collapse_detector_from_config():
    cfg = config().train
    assert collapse_detector(cfg, {"x": 1.0}).tolerance == 1.0  # default on
    cfg.collapse_tolerance, cfg.collapse_grad_norm = 0.0, 0.0
    assert collapse_detector(cfg, {"x": 1.0}) is None
    cfg.collapse_grad_norm = 1e-3
    d = collapse_detector(cfg, {"x": 1.0})
    assert d.constant == {} and d.min_grad_norm == 1e-3


def test_time_limit_stops_early_with_an_evaluation_and_a_checkpoint(monkeypatch):
    import dmbn_jax.training.loop as loop_lib

    clock = iter(np.arange(0.0, 1e4, 1.0))  # one "second" per perf_counter call
    monkeypatch.setattr(loop_lib.time, "perf_counter", lambda: float(next(clock)))
    store, checked = Store(), []
    cfg = config(log_every=2, eval_every=100, checkpoint_every=100)
    cfg.train.time_limit_s = 8.0
    state, final, _ = run_loop(cfg, State(), 0, 1000, hooks(checked, store))
    assert 0 < state.step < 1000 and state.step % 2 == 0  # stopped at a log boundary
    assert store.saved == [state.step]  # saved where it stopped ...
    assert final == {"val": -state.step}  # ... and evaluated there
    cfg.train.time_limit_s = 0.0  # off: runs to the end
    state, _, _ = run_loop(cfg, State(), 0, 10, hooks([], Store()))
    assert state.step == 10
