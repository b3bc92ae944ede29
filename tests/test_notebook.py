"""experiments/explore.py (the notebook's source) runs on a tiny trained run, and
experiments/explore.ipynb holds the same cells."""

from __future__ import annotations

import pathlib
import runpy

import jax
import numpy as np
import pytest
from jax.experimental.compilation_cache import compilation_cache

REPO = pathlib.Path(__file__).resolve().parents[1]
SCRIPT = REPO / "experiments" / "explore.py"
NOTEBOOK = REPO / "experiments" / "explore.ipynb"


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A DMBN trained for a few steps with the training code, and its dataset."""
    from learnable_data import write_learnable_dataset

    from experiments import cli
    from experiments.configs import experiments as experiments_config

    names = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs")
    old = {n: getattr(jax.config, n) for n in names}
    jax.config.update(names[0], str(tmp_path_factory.getbasetemp() / "jax_cache"))
    jax.config.update(names[1], 0.0)
    compilation_cache.reset_cache()
    root = tmp_path_factory.mktemp("notebook")
    data = write_learnable_dataset(
        root / "data",
        num_episodes=6,
        image_size=32,
        lengths=(8, 12),
        splits={"train": [0, 1, 2], "val": [3], "test": [4, 5]},
    )
    config = experiments_config.get_config("tiny")
    common = cli.Common(workdir=root, config=config)
    cli.train_model(cli.run_config(common, "dmbn", data), root / "dmbn")
    yield root / "dmbn", data
    for n, v in old.items():
        jax.config.update(n, v)
    compilation_cache.reset_cache()


def test_explore_runs_and_writes_gif(tiny_run, tmp_path, monkeypatch):
    import imageio.v2 as imageio

    from dmbn_jax.data import load_dataset

    workdir, data = tiny_run
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("DMBN_WORKDIR", str(workdir))
    monkeypatch.setenv("DMBN_DATA", data)
    monkeypatch.setenv("DMBN_EPISODES", "1,0")
    monkeypatch.setenv("DMBN_OUT", str(tmp_path / "out"))
    namespace = runpy.run_path(str(SCRIPT), run_name="__main__")
    ds = load_dataset(data)
    lengths = ds.lengths[ds.split_indices("test")]
    assert namespace["EPISODES"] == [1, 0]
    # The vmapped query gave a whole trajectory per chosen episode.
    assert namespace["pred_image"].shape[:2] == (2, lengths.max())
    assert namespace["pred_joint"].shape == (2, lengths.max(), 7)
    for name in ("joints.png", "frames.png", "imagined_vs_true.gif"):
        assert (tmp_path / "out" / name).is_file()
    frames = imageio.mimread(tmp_path / "out" / "imagined_vs_true.gif")
    assert len(frames) == lengths[1]  # the first chosen episode is test episode 1
    assert frames[0].shape[:2] == (32 * 4, (2 * 32 + 2) * 4)
    assert np.isfinite(namespace["image_mse"]).all() and np.isfinite(namespace["joint_mse"]).all()


def test_notebook_matches_script():
    jupytext = pytest.importorskip("jupytext")
    script, notebook = jupytext.read(SCRIPT), jupytext.read(NOTEBOOK)

    def cells(nb):
        return [(c.cell_type, c.source.strip()) for c in nb.cells]

    assert cells(notebook) == cells(script), (
        "experiments/explore.ipynb is out of date: run `jupytext --to ipynb experiments/explore.py`"
    )
    assert len(cells(script)) > 10
