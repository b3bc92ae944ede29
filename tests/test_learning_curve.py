"""The learning-curve command writes its tables (validation errors against training time beside
pixel-NN and latent-NN), refuses a workdir that already holds a curve, and the quickstart's
simulated dataset has a validation split of at least 10 episodes."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

from dmbn_jax.data.splits import make_splits
from experiments import datasets
from experiments.configs import quickstart

REPO = pathlib.Path(__file__).resolve().parents[1]


def _run(*args: str, cwd: pathlib.Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO), "MUJOCO_GL": "egl"}
    return subprocess.run(
        [sys.executable, "-m", "experiments.learning_curve", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )


def test_learning_curve_command_writes_its_table(tmp_path):
    from learnable_data import write_learnable_dataset

    data = write_learnable_dataset(
        tmp_path / "data", num_episodes=8, image_size=16, lengths=(8, 10)
    )
    workdir = tmp_path / "curve"
    args = [
        f"--config=experiments/configs/tiny.py:{data}",
        f"--workdir={workdir}",
        "--points=2",
        "--config.train.steps=10",
    ]
    run = _run(*args, cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-3000:]
    table = (workdir / "learning_curve.md").read_text()
    assert "CPU s / " in table and "pixel-NN image" in table and "latent-NN joint" in table
    assert "### data: image only (2 episodes)" in table and "### data: all" in table
    assert table in run.stdout
    out = json.loads((workdir / "learning_curve.json").read_text())
    points = out["curves"]["data"]
    assert [p["step"] for p in points] == [0, 5, 10]
    assert points[0]["cpu_s"] == 0.0 and points[-1]["cpu_s"] > 0.0  # step 0: the clocks' zero
    assert all(b["wall_s"] >= a["wall_s"] for a, b in zip(points, points[1:], strict=False))
    last = points[-1]
    for model in ("DMBN", "pixel-NN", "latent-NN"):
        for modality in ("image", "joint"):
            assert last[f"image only/{model}/{modality}_mse"] >= 0.0
    assert 0.0 <= last["image only/DMBN/image_mse_wins"] <= 2
    assert last["observed_image_mse"] > 0.0
    assert out["final"]["data"]["step"] == 10
    kept = json.loads((workdir / "data" / "curve_points.json").read_text())["points"]
    assert [p["step"] for p in kept] == [0, 5, 10]  # the points so far, after each evaluation
    # pixel-NN does not depend on the model: the same at every point.
    values = {p["image only/pixel-NN/image_mse"] for p in points}
    assert len(values) == 1
    again = _run(*args, cwd=tmp_path)  # a curve times a fresh run: refused, one line
    assert again.returncode == 2
    assert again.stderr.strip().splitlines()[-1].startswith("error: ")
    assert "already holds a run" in again.stderr


def test_quickstart_simulated_data_has_ten_validation_episodes():
    config = quickstart.get_config()
    collect = datasets.simulate_config(config.data)
    n = collect.num_episodes
    labels = [collect.actions[i % len(collect.actions)] for i in range(n)]
    splits = make_splits(n, dict(collect.splits), int(collect.split_seed), stratify_by=labels)
    assert len(splits[config.data.eval_split]) >= 10
    assert len(splits[config.data.train_split]) >= 8 * len(splits[config.data.eval_split]) // 2
