"""Seed studies: the vmapped study equals separate runs, its workdirs, resume, bad input.

Same tiny config as test_train.py (so the separate runs reuse its compiled programs when both
files run in one session). Seeds spread over a 'seed' mesh axis of several devices are tested
in test_parallel.py (simulated devices need a fresh process).
"""

import json

import jax
import numpy as np
import pytest
from learnable_data import write_learnable_dataset

from dmbn_jax import inference
from dmbn_jax.training import checkpoint as ckpt_lib
from dmbn_jax.training.dmbn.multi_seed import (
    SUMMARY_NAME,
    parse_seeds,
    seed_config,
    seed_workdir,
    train_seeds,
    train_seeds_sequential,
)
from dmbn_jax.training.dmbn.trainer import train_and_evaluate
from dmbn_jax.training.logging import read_jsonl
from experiments.configs.tiny import tiny_train_config

SEEDS = (0, 3)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "synthetic"
    return write_learnable_dataset(path, num_episodes=4, image_size=32, lengths=(10, 16))


PARAM_TOL = 1e-4  # vmapped vs separate runs after 10-15 Adam steps of lr 3e-3


def _config(dataset, steps=10):
    return tiny_train_config(dataset, image_size=16, steps=steps)


def _max_diff(a, b) -> float:
    return max(
        float(np.max(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64))))
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
    )


def _seed_params(stacked, i):
    return jax.tree.map(lambda x: np.asarray(x)[i], stacked)


@pytest.fixture(scope="module")
def study(dataset, tmp_path_factory):
    return train_seeds(_config(dataset), tmp_path_factory.mktemp("study"), dataset, SEEDS)


@pytest.fixture(scope="module")
def separate(dataset, tmp_path_factory):
    """train_and_evaluate once per seed, same config."""
    runs = {}
    for s in SEEDS:
        runs[s] = train_and_evaluate(
            seed_config(_config(dataset), s), tmp_path_factory.mktemp(f"sep{s}"), dataset
        )
    return runs


def test_vmapped_study_equals_separate_runs(study, separate):
    assert study.seeds == SEEDS
    assert np.asarray(study.states.step).tolist() == [10, 10]
    for i, s in enumerate(SEEDS):
        run = separate[s]
        # vmap batches the convolutions: equal up to float rounding, not bit for bit. Adam
        # (lr 3e-3) turns rounding-level gradient differences into parameter differences of a
        # small fraction of one step; different seeds differ by > 1e-2 (below).
        assert _max_diff(_seed_params(study.states.params, i), run.state.params) < PARAM_TOL
        for k, v in run.eval_metrics.items():
            assert study.eval_metrics[s][k] == pytest.approx(v, rel=1e-4, abs=1e-6), k
    # Different seeds really train different models.
    assert _max_diff(separate[0].state.params, separate[3].state.params) > 1e-2


def test_gemm_conv_study_equals_separate_runs(dataset, separate, tmp_path):
    """config.model.conv_op='gemm' (ungrouped under the seed vmap): each seed is its separate
    'xla' run up to float rounding, as the 'xla' study is."""
    config = _config(dataset)
    config.model.conv_op = "gemm"
    study = train_seeds(config, tmp_path / "gemm", dataset, SEEDS)
    for i, s in enumerate(SEEDS):
        assert _max_diff(_seed_params(study.states.params, i), separate[s].state.params) < PARAM_TOL
        for k, v in separate[s].eval_metrics.items():
            assert study.eval_metrics[s][k] == pytest.approx(v, rel=1e-4, abs=1e-6), k


def test_study_writes_one_train_workdir_per_seed(study):
    summary = json.loads((study.workdir / SUMMARY_NAME).read_text())
    assert summary["seeds"] == list(SEEDS)
    losses = [study.eval_metrics[s]["loss"] for s in SEEDS]
    assert summary["mean"]["loss"] == pytest.approx(np.mean(losses))
    assert summary["std"]["loss"] == pytest.approx(np.std(losses))
    for i, s in enumerate(SEEDS):
        wd = seed_workdir(study.workdir, s)
        assert ckpt_lib.load_config(wd).train.seed == s
        assert ckpt_lib.Checkpointer(wd).all_steps() == [10]
        steps = [r["step"] for r in read_jsonl(wd) if r["split"] == "train"]
        assert steps == [5, 10]
        config, params = inference.restore(wd, which="latest")
        assert config.train.seed == s
        assert _max_diff(params, _seed_params(study.states.params, i)) == 0.0


def test_study_resumes_like_separate_runs(dataset, study, separate):
    resumed = train_seeds(_config(dataset, steps=15), study.workdir, dataset, SEEDS)
    assert np.asarray(resumed.states.step).tolist() == [15, 15]
    for i, s in enumerate(SEEDS):
        assert ckpt_lib.Checkpointer(seed_workdir(study.workdir, s)).all_steps() == [10, 15]
        config = seed_config(_config(dataset, steps=15), s)
        run = train_and_evaluate(config, separate[s].workdir, dataset)
        assert _max_diff(_seed_params(resumed.states.params, i), run.state.params) < PARAM_TOL


def test_sequential_study_is_the_separate_runs(dataset, separate, tmp_path):
    seq = train_seeds_sequential(_config(dataset), tmp_path, dataset, SEEDS)
    summary = json.loads((tmp_path / SUMMARY_NAME).read_text())
    assert summary["seeds"] == list(SEEDS) and set(summary["collapse_warnings"]) == {"0", "3"}
    for s, state in zip(SEEDS, seq.states, strict=True):
        assert _max_diff(state.params, separate[s].state.params) == 0.0  # same programs
        assert seq.eval_metrics[s] == separate[s].eval_metrics
        assert ckpt_lib.load_config(seed_workdir(tmp_path, s)).train.seed == s


def test_sequential_study_locks_its_dir_only_for_the_summary(dataset, tmp_path, monkeypatch):
    """Each seed's run locks its own workdir, the study's dir only while the summary is written:
    so processes may train disjoint seeds of one study at once (experiments/mirror_train.py)."""
    from dmbn_jax.io import locks
    from dmbn_jax.training.dmbn import multi_seed as seed_study

    held = []

    def run(config, workdir, data):
        held.append((locks.is_locked_here(tmp_path), locks.is_locked_here(workdir)))
        return train_and_evaluate(config, workdir, data)

    monkeypatch.setattr(seed_study, "train_and_evaluate", run)
    train_seeds_sequential(_config(dataset, steps=2), tmp_path, dataset, SEEDS)
    assert held == [(False, False), (False, False)]  # the run itself takes its seed's lock
    assert json.loads((tmp_path / SUMMARY_NAME).read_text())["seeds"] == list(SEEDS)


def test_parse_seeds():
    assert parse_seeds("0, 1,2") == (0, 1, 2)
    assert parse_seeds([4, 2]) == (4, 2)
    for bad, match in [("", "at least one"), ("1,x", "integers"), ("1,1", "repeated")]:
        with pytest.raises(ValueError, match=match):
            parse_seeds(bad)
    with pytest.raises(ValueError, match=">= 0"):
        parse_seeds("-1")


def test_bad_input_is_refused_before_any_work(dataset, tmp_path):
    config = _config(dataset)
    with pytest.raises(ValueError, match="must divide the number of seeds"):
        train_seeds(config, tmp_path, dataset, "0,1,2", seed_devices=2)
    config.data.on_device = "never"
    with pytest.raises(ValueError, match="needs the training split on the devices"):
        train_seeds(config, tmp_path, dataset, "0,1")
    assert not list(tmp_path.iterdir())


def test_run_seed_study_dispatch(monkeypatch):
    """'auto' vmaps only with one device per seed; bad modes are refused before any work."""
    from dmbn_jax.training.dmbn import multi_seed as seed_study

    calls = []
    monkeypatch.setattr(seed_study, "train_seeds", lambda *a, **k: calls.append("vmap"))
    monkeypatch.setattr(
        seed_study, "train_seeds_sequential", lambda *a, **k: calls.append("sequential")
    )
    n = len(jax.devices())
    for mode, seeds in [("auto", "0,1"), ("auto", "0"), ("vmap", "0,1"), ("sequential", "0")]:
        seed_study.run_seed_study(None, "w", "d", seeds, mode)
    auto_two = "vmap" if n == 2 else "sequential"
    assert calls == [auto_two, "sequential", "vmap", "sequential"]
    with pytest.raises(ValueError, match="seed study mode"):
        seed_study.run_seed_study(None, "w", "d", "0", "grouped")
