"""The mirror study with the published data as the robot's own experience (config.source
'published'): the tiny study runs and writes its tables beside the domain gap, in one process
and from its shards; the judge's library is labelled from the published tracks; a bad source
is refused before any work."""

from __future__ import annotations

import json
import math
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest
from absl import flags
from absl.testing import flagsaver

from dmbn_jax.analysis.results import read_csv
from dmbn_jax.mirror import shards as mirror_shards
from experiments.configs import mirror as mirror_config

REPO = pathlib.Path(__file__).resolve().parents[1]
SRC = REPO.parent / "shared" / "reference_data" / "data2020"
needs_published = pytest.mark.skipif(
    not SRC.is_dir(), reason="needs ../shared/reference_data/data2020"
)


@pytest.fixture(scope="module", autouse=True)
def parsed_flags():
    if not flags.FLAGS.is_parsed():
        flags.FLAGS.mark_as_parsed()


def published_config():
    config = mirror_config.get_config("tiny")
    config.source = "published"
    config.reference_src = str(SRC)
    config.seeds = "0"  # one seed per model: the test's time
    return config


def run(module, workdir: pathlib.Path, **flag_values) -> None:
    with flagsaver.flagsaver(config=published_config(), workdir=str(workdir), **flag_values):
        module.main(["prog"])


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> pathlib.Path:
    if not SRC.is_dir():
        pytest.skip(f"published dataset not found at {SRC}")
    from experiments import exp_mirror

    path = tmp_path_factory.mktemp("mirror_published")
    run(exp_mirror, path)
    return path


@needs_published
def test_the_published_study_writes_its_tables_beside_the_domain_gap(workdir, capsys):
    out = workdir / "results" / "mirror_published"
    assert not (workdir / "results" / "mirror").exists()  # the twin source's results untouched
    # the models trained on the published data, in its own folder
    recorded = json.loads((workdir / "published" / "image_joint" / "seed_0" / "dataset.json")
                          .read_text())  # fmt: skip
    assert "published" in json.dumps(recorded)
    gate = read_csv(out / "gate.csv")
    assert len(gate) == 2 and {g["gate"] for g in gate} == {"failed"}  # 3 steps: not answerable
    assert {int(g["test_episodes"]) for g in gate} == {10}  # the published test split
    table1 = read_csv(out / "tab_my-table.csv")
    assert {r["case"] for r in table1} == {"case 1", "case 2"}
    gap = read_csv(out / "domain_gap.csv")
    assert [(r["model"], r["seed"]) for r in gap] == [("image + joint", "0"), ("image only", "0")]
    for r in gap:
        assert int(r["published episodes"]) == 10 and int(r["twin episodes"]) == 2
        own, twin = float(r["published image_mse"]), float(r["twin image_mse"])
        assert 0 < own < 1 and 0 < twin < 1
        assert math.isclose(float(r["image_mse twin / published"]), twin / own, rel_tol=1e-6)
        joint = float(r["published joint_mse"])
        assert math.isnan(joint) if r["model"] == "image only" else joint > 0
    info = json.loads((out / "info.json").read_text())
    assert info["training_trajectories"] == 80
    assert info["training_trajectories_left_out"]["episodes"] == []
    assert set(info["domain_gap"]) == {"published", "twin"}


@needs_published
def test_library_labels_are_the_published_tracks_labels(workdir):
    from dmbn_jax.data import load_dataset
    from dmbn_jax.mirror import labels as mirror_labels
    from dmbn_jax.mirror import study as mirror_study
    from dmbn_jax.training.dmbn.settings import validate_config
    from envs.scene import SceneConfig
    from experiments import mirror_setup

    config = published_config()
    dataset = load_dataset(workdir / "published" / "data")
    scene = SceneConfig()
    args = (scene.object_half_height, scene.self_base[2])
    labels = mirror_labels.dataset_labels(dataset, *args)
    specs = validate_config(mirror_setup.kind_config(config, "image_joint", dataset)).model.specs
    lib = mirror_study.library(dataset, specs, "train", labels)
    truth = {(r["demo"], r["action"]): r for r in mirror_labels.published_labels(SRC, *args)}
    assert len(lib.indices) == 80
    for action, theta, e in zip(lib.actions, lib.thetas, lib.indices, strict=True):
        want = truth[(dataset.infos[int(e)]["demo"], action)]
        assert want["demo"] < 40  # the training demos only
        got = math.degrees(float(mirror_labels.execution.wrap(theta)))
        assert abs(got - want["angle_deg"]) < 1e-3, (e, got, want)
    # an episode without an angle is left out of the library, and named
    thetas = labels.thetas.copy()
    gone = int(dataset.split_indices("train")[3])
    thetas[gone] = np.nan
    holed = mirror_labels.Labels(labels.actions, thetas)
    assert holed.unlabelled(dataset.split_indices("train")).tolist() == [gone]
    lib = mirror_study.library(dataset, specs, "train", holed)
    assert len(lib.indices) == 79 and gone not in lib.indices
    assert lib.images.shape[0] == lib.lengths.shape[0] == 79


@needs_published
def test_published_shards_merge_into_the_tables_of_one_process(workdir):
    """The published source's shards (named published-...), merged: the same tables as the
    one-process study, domain gap included (the models already trained, so only read)."""
    from dmbn_jax.io import shards
    from experiments import mirror_merge, mirror_shard

    out = workdir / "results" / "mirror_published"
    tables = ("gate", "tab_my-table", "chance", "summary", "judgements", "domain_gap")
    one = {t: (out / f"{t}.csv").read_text() for t in tables}
    run(mirror_shard, workdir)
    every = mirror_shard.study(published_config())
    assert all(s.name.startswith("published-") for s in every)
    found, missing = shards.read_shards(workdir, every)
    assert len(found) == 3 and not missing  # the baseline + 2 kinds x 1 seed
    with flagsaver.flagsaver(overwrite=True):
        run(mirror_merge, workdir)
    for t in tables:
        assert (out / f"{t}.csv").read_text() == one[t], t
    assert json.loads((out / "info.json").read_text())["source"] == "published"


def test_the_fingerprint_covers_the_source():
    config = mirror_config.get_config("tiny")
    twin = mirror_shards.fingerprint(config)
    assert mirror_shards.fingerprint(config, "twin") == twin  # the twin's shard files stay valid
    assert mirror_shards.fingerprint(config, "published") != twin
    names = [
        s.name for s in mirror_shards.study_shards(config, ("image_joint",), (0,), "published")
    ]
    assert names == ["published-mean", "published-image_joint-seed0"]
    with pytest.raises(ValueError, match="source"):
        mirror_shards.study_shards(config, ("image_joint",), (0,), "mars")


@pytest.mark.parametrize(
    "module, source, match",
    [("experiments.mirror_shard", "mars", "config.source must be one of"),
     ("experiments.exp_generalization", "published", "runs on config.source")],
)  # fmt: skip
def test_a_bad_source_is_refused_in_one_line_before_any_work(tmp_path, module, source, match):
    work = tmp_path / "w"
    args = ["--config=experiments/configs/mirror.py:tiny", f"--config.source={source}",
            f"--config.reference_src={SRC}", f"--workdir={work}"]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(REPO), "MUJOCO_GL": "egl"}
    proc = subprocess.run(
        [sys.executable, "-m", module, *args], cwd=REPO, env=env, capture_output=True, text=True
    )
    lines = [line for line in (proc.stdout + proc.stderr).splitlines() if line.strip()]
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and lines[0].startswith("error: ") and match in lines[0], lines
    assert not work.exists()
