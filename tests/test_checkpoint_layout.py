"""Checkpoints converted between the optimizer layouts of train.flat_optimizer
(dmbn_jax/training/dmbn/optimizer_layout.py, experiments/convert_checkpoint.py).

The tiny config of test_train.py, 10 steps in the tree layout (A), converted to the flat layout
(B) and back (C); then A, B and C each resumed to 20 in their layout. The converted state is
exactly the raveled one, B continues as A does to float rounding (the two layouts' arithmetic
agrees only to that), C is bit for bit A, and old (tree) runs restore as before.
"""

import json
import pathlib
import shutil
import subprocess
import sys

import jax
import numpy as np
import optax
import pytest
from absl import flags
from jax.flatten_util import ravel_pytree
from learnable_data import write_learnable_dataset

import dmbn_jax
from dmbn_jax.io import locks
from dmbn_jax.io.locks import WorkdirInUseError
from dmbn_jax.training import checkpoint as ckpt_lib
from dmbn_jax.training.dmbn import optimizer_layout as layout
from dmbn_jax.training.dmbn.trainer import train_and_evaluate
from dmbn_jax.training.logging import read_jsonl
from experiments.configs.tiny import tiny_train_config

REPO = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module", autouse=True)
def parsed_flags():
    if not flags.FLAGS.is_parsed():
        flags.FLAGS.mark_as_parsed()


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "synthetic"
    return write_learnable_dataset(path, num_episodes=4, image_size=32, lengths=(10, 16))


def _config(dataset, steps, flat=None):
    config = tiny_train_config(dataset, image_size=16, steps=steps)
    if flat is not None:  # left out: the tree layout, as every run saved before the option
        config.train.flat_optimizer = flat
    return config


def _train(config, workdir):
    return train_and_evaluate(config, workdir, config.data.source)


def _restore(dataset, workdir, step, flat):
    template = layout.state_template(_config(dataset, 20, flat))
    checkpointer = ckpt_lib.Checkpointer(workdir)
    try:
        return checkpointer.restore(template, step=step)
    finally:
        checkpointer.close()


def _same(a, b) -> bool:
    leaves_a, leaves_b = jax.tree.leaves(a), jax.tree.leaves(b)
    return jax.tree.structure(a) == jax.tree.structure(b) and all(
        np.asarray(x).dtype == np.asarray(y).dtype and np.array_equal(x, y)
        for x, y in zip(leaves_a, leaves_b, strict=True)
    )


@pytest.fixture(scope="module")
def runs(dataset, tmp_path_factory):
    root = tmp_path_factory.mktemp("layout")
    a, b, c = root / "tree", root / "flat", root / "back"
    _train(_config(dataset, 10), a)
    states = {"a10": _restore(dataset, a, 10, False)}
    layout.convert_workdir(a, True, out=b)
    layout.convert_workdir(b, False, out=c)
    for name, path in (("a", a), ("b", b), ("c", c)):  # before any resume saves a best step
        checkpointer = ckpt_lib.Checkpointer(path)
        states[f"{name}_best"] = (checkpointer.best_step(), dmbn_jax.restore(path)[1])
        checkpointer.close()
    states["b10"] = _restore(dataset, b, 10, True)
    states["c10"] = _restore(dataset, c, 10, False)
    states["a20"] = _train(_config(dataset, 20), a).state
    states["b20"] = _train(_config(dataset, 20, flat=True), b).state
    states["c20"] = _train(_config(dataset, 20), c).state  # no key in the config, False saved
    return root, states


def test_the_converted_state_is_the_raveled_one(runs):
    _, s = runs
    a, b = s["a10"], s["b10"]
    assert _same(a.params, b.params) and _same(a.rng, b.rng) and int(b.step) == 10
    adam_a, adam_b = a.opt_state[0], b.opt_state[0]
    assert adam_b.mu.shape == adam_b.nu.shape == ravel_pytree(a.params)[0].shape
    assert _same(adam_b.mu, ravel_pytree(adam_a.mu)[0])
    assert _same(adam_b.nu, ravel_pytree(adam_a.nu)[0])
    assert _same(adam_b.count, adam_a.count) and int(adam_b.count) == 10
    assert float(np.max(np.abs(adam_b.mu))) > 0  # moments that training filled


def test_the_converted_run_resumes_like_the_tree_run(runs, dataset):
    root, s = runs
    a20, a10 = jax.tree.leaves(s["a20"].params), jax.tree.leaves(s["a10"].params)
    moved = max(float(np.max(np.abs(x - y))) for x, y in zip(a20, a10, strict=True))
    assert moved > 1e-3  # steps 10 to 20 moved the parameters far beyond the tolerance below
    for x, y in zip(
        jax.tree.leaves(s["b20"].params), jax.tree.leaves(s["a20"].params), strict=True
    ):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-6)
    flat = root / "flat"
    assert json.loads((flat / "config.json").read_text())["train"]["flat_optimizer"] is True
    steps = [r["step"] for r in read_jsonl(flat) if r["split"] == "train"]
    assert steps == [5, 10, 15, 20]  # the tree run's log, continued
    with pytest.raises(ValueError, match="(?s)flat_optimizer.*convert_checkpoint"):
        _train(_config(dataset, 30), flat)  # the tree layout's config no longer fits


def test_converting_back_is_bit_identical_and_resumes_as_the_unconverted_run(runs):
    _, s = runs
    assert _same(s["c10"].params, s["a10"].params)
    assert _same(s["c10"].opt_state, s["a10"].opt_state)
    assert _same(s["c10"].rng, s["a10"].rng) and _same(s["c10"].step, s["a10"].step)
    assert _same(s["c20"].params, s["a20"].params)
    assert _same(s["c20"].opt_state, s["a20"].opt_state)


def test_best_parameters_are_copied(runs):
    _, s = runs
    step, params = s["a_best"]
    assert step == 10
    for name in ("b", "c"):
        assert s[f"{name}_best"][0] == step and _same(s[f"{name}_best"][1], params)


def test_old_tree_runs_restore_and_resume_as_before(runs, dataset):
    root, s = runs
    config, params = dmbn_jax.restore(root / "tree", which="latest")
    assert "flat_optimizer" not in config.train  # a config of before the option
    assert _same(params, s["a20"].params)
    _, flat_params = dmbn_jax.restore(root / "flat", which="latest")  # params only: any layout
    assert _same(flat_params, s["b20"].params)
    # an absent train.flat_optimizer is the tree layout: a config that spells it resumes too
    assert ckpt_lib.check_resume_config(root / "tree", _config(dataset, 20, flat=False))
    with pytest.raises(ValueError, match="flat_optimizer"):
        ckpt_lib.check_resume_config(root / "tree", _config(dataset, 20, flat=True))


def _command(*args: str) -> subprocess.CompletedProcess:
    """The command in its own process (its absl flags would clash with other commands' in the
    test process)."""
    return subprocess.run(
        [sys.executable, "-m", "experiments.convert_checkpoint", *args],
        cwd=REPO, capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip


def test_the_command_converts_in_place(runs, dataset, tmp_path):
    root, s = runs
    work = tmp_path / "run"
    shutil.copytree(root / "tree", work)
    log = (work / "metrics.jsonl").read_text()
    done = _command(f"--workdir={work}", "--flat_optimizer=true")
    assert done.returncode == 0, done.stderr
    assert "steps 10, 20 in the flat layout" in done.stdout
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no staging left beside it
    assert (work / "metrics.jsonl").read_text() == log
    assert layout.is_flat(ckpt_lib.load_config(work))
    adam = _restore(dataset, work, 20, True).opt_state[0]
    assert _same(adam.mu, ravel_pytree(s["a20"].opt_state[0].mu)[0])
    again = _command(f"--workdir={work}", "--flat_optimizer=true")
    assert again.returncode == 2 and "already in the flat layout" in again.stderr
    taken = _command(f"--workdir={work}", "--flat_optimizer=false", f"--out={root / 'flat'}")
    assert taken.returncode == 2 and "--overwrite" in taken.stderr


def test_bad_input_is_one_error_before_any_work(runs, tmp_path):
    root, _ = runs
    with pytest.raises(FileNotFoundError, match="not a training workdir"):
        layout.convert_workdir(tmp_path / "missing", True)
    with pytest.raises(FileNotFoundError, match="not a training workdir"):
        layout.convert_workdir(tmp_path, True)
    with pytest.raises(ValueError, match="already in the tree layout"):
        layout.convert_workdir(root / "tree", False, out=tmp_path / "out")
    empty = tmp_path / "no_checkpoint"
    empty.mkdir()
    shutil.copy(root / "tree" / "config.json", empty)
    with pytest.raises(FileNotFoundError, match="no checkpoint under"):
        layout.convert_workdir(empty, True)
    before = sorted(p.name for p in (root / "flat").iterdir())
    with pytest.raises(FileExistsError, match="already exists"):
        layout.convert_workdir(root / "tree", True, out=root / "flat")
    assert sorted(p.name for p in (root / "flat").iterdir()) == before
    with pytest.raises(ValueError, match="must not be inside"):
        layout.convert_workdir(root / "tree", True, out=root / "tree" / "flat")
    with locks.locked(root / "tree"), pytest.raises(WorkdirInUseError):  # as while it trains
        layout.convert_workdir(root / "tree", True, out=tmp_path / "out")
    assert not (tmp_path / "out").exists() and not (root / "tree" / "flat").exists()


def test_the_moments_follow_optax_flatten_order():
    """One Adam update of both layouts from moments converted one way: the same update and
    state (so the vector is in the order optax.flatten concatenates in); a state of other
    parameters is refused."""
    keys = jax.random.split(jax.random.PRNGKey(0), 4)
    params = {"b": jax.random.normal(keys[0], (3, 2)), "a": {"w": jax.random.normal(keys[1], (4,))}}
    grads = jax.tree.map(lambda p: p * 0.5 + 0.1, params)
    tree_tx, flat_tx = optax.adam(1e-2), optax.flatten(optax.adam(1e-2))
    tree_state = tree_tx.init(params)
    for _ in range(3):  # moments that differ per element
        _, tree_state = tree_tx.update(jax.tree.map(lambda g: g * g, grads), tree_state, params)
    flat_state = layout.convert_opt_state(tree_state, flat_tx.init(params), params, flat=True)
    tree_updates, tree_next = tree_tx.update(grads, tree_state, params)
    flat_updates, flat_next = flat_tx.update(grads, flat_state, params)
    for x, y in zip(jax.tree.leaves(flat_updates), jax.tree.leaves(tree_updates), strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-6)
    back = layout.convert_opt_state(flat_next, tree_next, params, flat=False)
    for x, y in zip(jax.tree.leaves(back), jax.tree.leaves(tree_next), strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-6)
    assert _same(layout.convert_opt_state(flat_state, tree_state, params, flat=False), tree_state)
    other = {"c": params["b"]}
    with pytest.raises(ValueError, match="does not fit the flat layout"):
        layout.convert_opt_state(tree_state, flat_tx.init(other), other, flat=True)
