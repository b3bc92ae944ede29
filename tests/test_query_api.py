"""The documented query API: `dmbn_jax` exports, and the README's restore -> predict example run
as written on a small trained workdir."""

from __future__ import annotations

import contextlib
import importlib.metadata
import pathlib
import re
import subprocess
import sys
import tomllib

import numpy as np
import pytest

import dmbn_jax

REPO = pathlib.Path(__file__).resolve().parents[1]


def test_exports_and_version():
    from dmbn_jax import data, inference

    assert dmbn_jax.restore is inference.restore
    assert dmbn_jax.predict is inference.predict
    assert dmbn_jax.predict_batch is inference.predict_batch
    assert dmbn_jax.load_dataset is data.load_dataset
    assert set(dmbn_jax.__all__) <= set(dir(dmbn_jax))
    assert re.fullmatch(r"\d+\.\d+\.\d+", dmbn_jax.__version__)
    pyproject = tomllib.loads((REPO / "pyproject.toml").read_text())
    assert pyproject["tool"]["setuptools"]["dynamic"]["version"]["attr"] == "dmbn_jax.__version__"
    with contextlib.suppress(importlib.metadata.PackageNotFoundError):  # installed: the same
        assert importlib.metadata.version("dmbn-jax") == dmbn_jax.__version__
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        dmbn_jax.nope  # noqa: B018


def test_importing_the_data_package_stays_light():
    """The exports are lazy: `import dmbn_jax.data` loads neither JAX nor orbax."""
    code = "import sys, dmbn_jax.data; print('jax' in sys.modules, 'orbax' in sys.modules)"
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True
    )
    assert out.stdout.split() == ["False", "False"]


def readme_query_example() -> str:
    text = (REPO / "README.md").read_text()
    section = text.split("## Querying a trained model", 1)[1]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_readme_query_example_runs(tmp_path, monkeypatch):
    """The README's snippet as written, on the main job's workdir of a fresh machine (its data
    simulated into runs/quickstart/sim; here a small set put where the collector writes it, so
    nothing is simulated): restore and load_dataset find the run's own data."""
    from learnable_data import write_learnable_dataset

    from experiments import trainers
    from experiments.configs.tiny import tiny_train_config

    monkeypatch.chdir(tmp_path)
    data = write_learnable_dataset(
        tmp_path / "runs" / "quickstart" / "sim" / "dataset",
        num_episodes=5,
        image_size=16,
        lengths=(8, 10),
        splits={"train": [0, 1, 2], "val": [3], "test": [4]},
    )
    trainers.train(tiny_train_config("simulate", steps=2), "runs/quickstart")
    code = readme_query_example()
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)  # noqa: S102
    length = int(dmbn_jax.load_dataset(data).lengths[4])
    assert namespace["frames"].shape == (length, 16, 16, 3)
    assert namespace["frames_std"].shape == (length, 16, 16, 3)
    assert namespace["joints"].shape == (length, 7) and namespace["joints_std"].shape == (length, 7)
    assert namespace["frames"].min() >= 0.0 and namespace["frames"].max() <= 1.0
    assert np.all(namespace["joints_std"] > 0)
