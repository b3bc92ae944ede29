"""Smoke runs of every experiment command on tiny models and a tiny synthetic dataset, checking
the written figures and tables, plus cross-checks against the training code's own evaluation.

One tiny DMBN and one tiny MVAE are trained per module (a few steps); the commands are called
in-process through their absl mains. A persistent compilation cache (in the session's temp
folder) lets the many short trainings share compiled steps.
"""

from __future__ import annotations

import contextlib
import io
import json
import pathlib
import shutil
import subprocess
import sys

import jax
import numpy as np
import pytest
from absl import flags
from absl.testing import flagsaver
from jax.experimental.compilation_cache import compilation_cache
from learnable_data import write_learnable_dataset

from dmbn_jax.analysis import metrics
from dmbn_jax.analysis.models import load_model
from dmbn_jax.analysis.results import read_csv
from experiments import cli, datasets
from experiments.configs import experiments as experiments_config

REPO = pathlib.Path(__file__).resolve().parents[1]
LABELS = ("DMBN", "pixel-NN", "latent-NN")  # a DMBN table's rows: the model, then retrieval

IMAGE = 32
SPLITS = {"train": [0, 1, 2, 3, 4, 5], "val": [6, 7], "test": [8, 9]}


@pytest.fixture(scope="module", autouse=True)
def compile_cache(tmp_path_factory):
    """Persistent compilation cache for this module (restored afterwards)."""
    names = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs")
    old = {n: getattr(jax.config, n) for n in names}
    jax.config.update(names[0], str(tmp_path_factory.getbasetemp() / "jax_cache"))
    jax.config.update(names[1], 0.0)
    compilation_cache.reset_cache()
    yield
    for n, v in old.items():
        jax.config.update(n, v)
    compilation_cache.reset_cache()


@pytest.fixture(scope="module", autouse=True)
def parsed_flags():
    if not flags.FLAGS.is_parsed():
        flags.FLAGS.mark_as_parsed()


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp("exp") / "data"
    return write_learnable_dataset(
        path, num_episodes=10, image_size=IMAGE, lengths=(8, 12), seed=0, splits=SPLITS
    )


def tiny_config():
    config = experiments_config.get_config("tiny")
    for c in (config.dmbn, config.mvae):
        c.eval.hand_index = -1  # contact = object motion only: conditioning mid-episode
    return config


@pytest.fixture(scope="module")
def runs(tmp_path_factory, dataset_dir) -> dict[str, pathlib.Path]:
    """A tiny DMBN and a tiny MVAE trained on the synthetic data."""
    root = tmp_path_factory.mktemp("runs")
    common = cli.Common(workdir=root, config=tiny_config())
    out = {}
    for kind in ("dmbn", "mvae"):
        cli.train_model(cli.run_config(common, kind, dataset_dir), root / kind)
        out[kind] = root / kind
    return out


def run_command(module, **flag_values):
    with flagsaver.flagsaver(config=tiny_config(), **flag_values):
        module.main(["prog"])


def results(workdir: pathlib.Path, name: str) -> pathlib.Path:
    return pathlib.Path(workdir) / "results" / name


def test_long_term_writes_and_matches_training_eval(tmp_path, dataset_dir, runs, capsys):
    from dmbn_jax.model import DMBN, DMBNConfig
    from dmbn_jax.training.dmbn.eval_program import make_eval_chunk
    from dmbn_jax.training.evaluate import eval_conditioning_steps, evaluate_trajectories
    from dmbn_jax.training.input_pipeline import load_trajectories
    from experiments import exp_long_term

    kwargs = dict(workdir=str(tmp_path), dmbn_workdir=str(runs["dmbn"]), data=dataset_dir)
    run_command(exp_long_term, num_frames=4, **kwargs)
    out = results(tmp_path, "long_term")
    all_rows = read_csv(out / "errors.csv")
    # DMBN, then the retrieval baselines over the run's training split, per action group
    assert [r["model"] for r in all_rows] == [m for m in LABELS for _ in range(3)]
    rows = [r for r in all_rows if r["model"] == "DMBN"]
    assert [r["action"] for r in rows] == ["all", "grasp", "push"]
    assert [int(r["episodes"]) for r in rows] == [2, 1, 1]
    assert {int(r["image_mse_wins"]) for r in all_rows if r["model"] == "DMBN"} <= {0, 1, 2}
    assert all(r["image_mse_wins"] == "" for r in all_rows if r["model"] == "pixel-NN")
    assert "pixel-NN" in (out / "errors.md").read_text()
    assert sorted(p.name for p in out.glob("*.png")) == [
        "episode_0008_push.png",
        "episode_0009_grasp.png",
    ]
    assert "image only" in capsys.readouterr().out
    info = json.loads((out / "info.json").read_text())
    assert info["availability"] == {"image": 1.0}
    # The numbers are the training code's own whole-trajectory evaluation of the image-only
    # condition (same conditioning steps, same split).
    model = load_model(runs["dmbn"])
    dataset = datasets.resolve_dataset(model.config.data, runs["dmbn"])
    data, extras = load_trajectories(dataset, "test", model.specs, ("object_pos",))
    cond = eval_conditioning_steps(model.config.eval, data, extras)
    assert info["conditioning_steps"] == cond.tolist()
    assert cond.min() > 0 and cond.max() < data.lengths.min() - 1  # mid-episode
    chunk = make_eval_chunk(DMBN(DMBNConfig.from_config(model.config.model)), model.specs)
    reference = evaluate_trajectories(chunk, model.params, data, cond)
    for name in ("image", "joint"):
        np.testing.assert_allclose(
            float(rows[0][f"{name}_mse"]), reference[f"image/{name}_mse"], rtol=2e-4
        )
    # Existing results are kept unless --overwrite.
    with pytest.raises(FileExistsError, match="overwrite"):
        run_command(exp_long_term, **kwargs)
    run_command(exp_long_term, overwrite=True, episodes=["1"], **kwargs)
    assert [p.name for p in out.glob("*.png")] == ["episode_0009_grasp.png"]


def test_long_term_shard_merges_to_the_one_process_study(tmp_path, dataset_dir, runs, capsys):
    """5.1 is one shard (one DMBN): run as two parts (--shard=0/2 runs it, 1/2 nothing), then
    --merge: the one-process table, info and figures byte for byte."""
    from experiments import exp_long_term

    def study(workdir, **flag_values):
        kwargs = dict(dmbn_workdir=str(runs["dmbn"]), data=dataset_dir, num_frames=4)
        run_command(exp_long_term, workdir=str(workdir), **kwargs, **flag_values)

    study(tmp_path / "one")
    for part in ("0/2", "1/2"):
        study(tmp_path / "parts", shard=part)
    assert "0 of 0 shards run here" in capsys.readouterr().out
    study(tmp_path / "parts", merge=True)  # the shard file and the data (the true frames)
    assert "pixel-NN" in capsys.readouterr().out
    one, merged = (results(tmp_path / w, "long_term") for w in ("one", "parts"))
    figures = sorted(p.name for p in one.glob("*.png"))
    assert figures == ["episode_0008_push.png", "episode_0009_grasp.png"]
    assert sorted(p.name for p in merged.glob("*.png")) == figures
    assert_same_results(one, merged, ["errors.csv", "errors.md", *figures])
    shards_dir = tmp_path / "parts" / "long_term" / "shards"
    assert [p.name for p in shards_dir.glob("*.json")] == ["dmbn-e1.0-f4.json"]  # grasp, push


def test_train_summary_has_the_retrieval_rows(runs):
    from dmbn_jax.analysis.comparison import validation_summary
    from dmbn_jax.analysis.models import load_model

    config = load_model(runs["dmbn"]).config
    dataset = datasets.resolve_dataset(config.data, runs["dmbn"])
    md = validation_summary(runs["dmbn"], dataset)  # what experiments.train prints after DMBN
    rows = [
        line
        for line in md.splitlines()
        if line.startswith("| image only") or line.startswith("| all")
    ]
    assert [r.split("|")[2].strip() for r in rows] == [*LABELS, *LABELS]
    assert "image_mse < pixel-NN" in md.splitlines()[0]


@pytest.fixture(scope="module")
def horizon_run(tmp_path_factory, dataset_dir) -> pathlib.Path:
    """The workdir of the 5.3 study run in one process (no trained runs given: it trains both
    into <workdir>/{dmbn,mvae})."""
    from experiments import exp_horizon

    workdir = tmp_path_factory.mktemp("horizon")
    run_command(exp_horizon, workdir=str(workdir), data=dataset_dir)
    return workdir


def test_horizon_trains_and_compares(horizon_run, dataset_dir):
    from dmbn_jax.data import load_dataset

    tmp_path = horizon_run
    for kind in ("dmbn", "mvae"):
        assert (tmp_path / kind / "checkpoints").is_dir()
    out = results(tmp_path, "horizon")
    assert (out / "horizon.png").is_file() and (out / "summary.md").is_file()
    rows = read_csv(out / "by_step.csv")
    test_lengths = load_dataset(dataset_dir).lengths[SPLITS["test"]]
    for model in ("DMBN", "MVAE"):
        for name, metric in (("image", "mse"), ("image", "mae_255"), ("joint", "mse")):
            sel = {
                d: [
                    r
                    for r in rows
                    if (r["model"], r["modality"], r["metric"], r["direction"])
                    == (model, name, metric, d)
                ]
                for d in ("both", "forward", "backward")
            }
            steps = [int(r["step"]) for r in sel["both"]]
            assert steps == list(range(len(steps)))
            points = {d: sum(int(r["points"]) for r in v) for d, v in sel.items()}
            # every valid step is counted once; the conditioning step is in both directions
            assert points["both"] == test_lengths.sum()
            assert points["forward"] + points["backward"] == points["both"] + len(test_lengths)
    both = [r for r in rows if r["direction"] == "both"]
    # The MVAE returns its observed input at the conditioning step (error 0 there); DMBN decodes
    # it like any other step.
    at_c = {
        (r["model"], r["modality"]): float(r["mean"])
        for r in both
        if r["step"] == "0" and r["metric"] == "mse"
    }
    assert at_c[("MVAE", "image")] < 1e-6 and at_c[("MVAE", "joint")] < 1e-6
    assert at_c[("DMBN", "image")] > 1e-4
    overall = read_csv(out / "overall.csv")
    order = ["DMBN", "MVAE", "pixel-NN", "latent-NN"]  # the trained models, then retrieval
    assert list(dict.fromkeys(r["model"] for r in overall)) == order
    assert list(dict.fromkeys(r["model"] for r in rows)) == order
    assert {(r["model"], r["modality"], r["metric"]) for r in overall} == {
        (m, n, k)
        for m in ("DMBN", "MVAE", "pixel-NN", "latent-NN")
        for n, k in (("image", "mse"), ("image", "mae_255"), ("joint", "mse"), ("joint", "mae"))
    }


def assert_same_results(one: pathlib.Path, merged: pathlib.Path, tables, paths=()) -> dict:
    """The merged results equal the one-process ones: ``tables`` byte for byte, info.json but
    for the keys ``paths`` (the runs' folders) and its empty 'shards_missing'; returns the
    merged info."""
    for name in tables:
        assert (merged / name).read_bytes() == (one / name).read_bytes(), name
    info = [json.loads((d / "info.json").read_text()) for d in (one, merged)]
    for i in info:
        for key in paths:
            i.pop(key)
    assert info[0] == info[1] and info[1]["shards_missing"] == []
    return info[1]


def test_horizon_shards_merge_to_the_one_process_study(tmp_path, dataset_dir, horizon_run, capsys):
    """5.3 as two parts (--shard=0/2: the DMBN with the retrieval baselines, --shard=1/2: the
    MVAE), then --merge: the one-process study's tables byte for byte."""
    from experiments import exp_horizon

    def study(**flag_values):
        run_command(exp_horizon, workdir=str(tmp_path), data=dataset_dir, **flag_values)

    study(shard="0/2")
    assert not (tmp_path / "results").exists() and not (tmp_path / "mvae").exists()
    capsys.readouterr()
    study(list=True)
    assert capsys.readouterr().out.splitlines() == ["dmbn-all: finished", "mvae-all: missing"]
    study(shard="1/2")
    capsys.readouterr()
    study(merge=True)
    printed = capsys.readouterr().out
    assert "pixel-NN" in printed and "MVAE" in printed  # retrieval and MVAE beside DMBN
    tables = [f"{t}.{e}" for t in ("by_step", "overall", "summary") for e in ("csv", "md")]
    one, merged = (results(w, "horizon") for w in (horizon_run, tmp_path))
    assert_same_results(one, merged, tables, paths=("models",))
    study(condition="image", shard="0/2")  # another condition: a new shard on the same run
    assert (tmp_path / "horizon" / "shards" / "dmbn-image.json").is_file()
    with pytest.raises(ValueError, match="of another study"):
        study(train_steps=4, shard="0/2")


@pytest.fixture(scope="module")
def missing_modality_sweep(tmp_path_factory, dataset_dir) -> pathlib.Path:
    """The workdir of the tiny config's 5.2 sweep (sizes 2, 3 x seeds 0, 1) run in one process."""
    from experiments import exp_missing_modality

    workdir = tmp_path_factory.mktemp("missing_modality")
    run_command(exp_missing_modality, workdir=str(workdir), data=dataset_dir)
    return workdir


def test_missing_modality_sweep(tmp_path, dataset_dir, runs, missing_modality_sweep):
    from dmbn_jax.data import load_dataset
    from experiments import exp_missing_modality

    with pytest.raises(ValueError, match="takes no"):
        run_command(exp_missing_modality, workdir=str(tmp_path), dmbn_workdir=str(runs["dmbn"]))
    with pytest.raises(ValueError, match="has 6"):  # checked before anything is trained
        run_command(exp_missing_modality, workdir=str(tmp_path), data=dataset_dir, sizes=["7"])
    with pytest.raises(ValueError, match="--merge runs no shard"):
        run_command(exp_missing_modality, workdir=str(tmp_path), merge=True, shard="0/2")
    with pytest.raises(ValueError, match="0 <= i < n"):
        run_command(exp_missing_modality, workdir=str(tmp_path), data=dataset_dir, shard="2/2")
    assert not (tmp_path / "missing_modality" / "dmbn").exists()

    # No --sizes / --seeds: the tiny config's sweep, sizes 2, 3 x seeds 0, 1.
    tmp_path = missing_modality_sweep
    out = results(tmp_path, "missing_modality")
    assert (out / "missing_modality.png").is_file()
    runs_rows = read_csv(out / "runs.csv")
    # 4 models (DMBN, MVAE, pixel-NN, latent-NN) x 2 sizes x 2 seeds x 2 conditions x 4
    # (modality, metric) pairs
    assert len(runs_rows) == 128
    assert {r["model"] for r in runs_rows} == {"DMBN", "MVAE", "pixel-NN", "latent-NN"}
    assert all(np.isfinite(float(r["value"])) for r in runs_rows)
    summary = read_csv(out / "summary.csv")
    mse = [r for r in summary if r["metric"] == "mse"]
    assert len(mse) == 4 * 4 * 2  # panels x models x sizes
    md = (out / "summary.md").read_text()
    assert "pixel-NN" in md
    # By how much DMBN wins or loses against the better retrieval, per panel and size.
    ratio_row = next(line for line in md.splitlines() if line.startswith("| 3 "))
    best = min(
        float(r["mean"])
        for r in mse
        if r["panel"].startswith("(b)") and r["n_train"] == "3" and r["model"].endswith("-NN")
    )
    header = next(line for line in md.splitlines() if "(b) DMBN / best retrieval" in line)
    cells = dict(zip(header.split("|"), ratio_row.split("|"), strict=True))
    dmbn_b = next(
        float(r["mean"])
        for r in mse
        if r["panel"].startswith("(b)") and r["n_train"] == "3" and r["model"] == "DMBN"
    )
    assert cells[" (b) DMBN / best retrieval "].strip() == f"{dmbn_b / best:.2g}x"
    assert {int(r["seeds"]) for r in summary} == {2}
    row = next(
        r
        for r in mse
        if r["panel"].startswith("(b)") and r["model"] == "DMBN" and r["n_train"] == "3"
    )
    values = [
        float(r["value"])
        for r in runs_rows
        if r["model"] == "DMBN"
        and r["n_train"] == "3"
        and r["condition"] == "image only"
        and r["target"] == "joint"
        and r["metric"] == "mse"
    ]
    assert (float(row["mean"]), float(row["std"])) == pytest.approx(metrics.mean_and_spread(values))
    # Training sets: n trajectories of the train split, nested per seed, plus the val split.
    root = tmp_path / "missing_modality" / "data"
    small, large = load_dataset(root / "n2_s0"), load_dataset(root / "n3_s0")
    src = [e["source_index"] for e in large.infos]
    assert [e["source_index"] for e in small.infos][:2] == src[:2]
    assert set(src[:3]) <= set(SPLITS["train"]) and src[3:] == SPLITS["val"]
    assert small.split_indices("train").tolist() == [0, 1]
    assert sorted({small.actions[0], small.actions[1]}) == ["grasp", "push"]
    assert (tmp_path / "missing_modality" / "mvae" / "n3_s1" / "config.json").is_file()


def test_missing_modality_shards_merge_to_the_one_process_sweep(
    tmp_path, dataset_dir, missing_modality_sweep, capsys
):
    """The tiny 5.2 sweep as shards run by two processes' parts (--shard=0/2: the DMBN runs with
    the retrieval baselines, --shard=1/2: the MVAE runs), then --merge: byte-identical tables to
    the one-process sweep; a rerun skips every shard; a merge without a shard names it."""
    from experiments import exp_missing_modality

    def sweep(**flag_values):
        run_command(exp_missing_modality, workdir=str(tmp_path), data=dataset_dir, **flag_values)

    sweep(shard="0/2")
    assert not (tmp_path / "results").exists()  # a shard writes only its shard files
    capsys.readouterr()
    sweep(list=True)
    state = dict(line.split(": ") for line in capsys.readouterr().out.splitlines())
    assert state == {
        f"{kind}-n{n}-s{seed}": "finished" if kind == "dmbn" else "missing"
        for seed in (0, 1) for n in (2, 3) for kind in ("dmbn", "mvae")
    }  # fmt: skip
    sweep(shard="1/2")
    sweep(merge=True)
    one, merged = (results(w, "missing_modality") for w in (missing_modality_sweep, tmp_path))
    for name in ("runs.csv", "runs.md", "summary.csv", "summary.md"):
        assert (merged / name).read_bytes() == (one / name).read_bytes(), name
    info = [json.loads((d / "info.json").read_text()) for d in (one, merged)]
    assert [i.pop("runs_dir") for i in info] == [
        str(w / "missing_modality") for w in (missing_modality_sweep, tmp_path)
    ]
    assert info[0] == info[1] and info[1]["shards_missing"] == []
    assert "pixel-NN" in capsys.readouterr().out  # the merge prints retrieval beside the models

    capsys.readouterr()
    sweep(shard="0/1")  # a rerun trains nothing
    assert "0 of 8 shards run here, 8 skipped" in capsys.readouterr().out
    (tmp_path / "missing_modality" / "shards" / "mvae-n3-s1.json").unlink()
    sweep(merge=True, overwrite=True)
    assert json.loads((merged / "info.json").read_text())["shards_missing"] == ["mvae-n3-s1"]
    assert "1 shards missing: mvae-n3-s1" in capsys.readouterr().out
    with pytest.raises(ValueError, match="of another study"):  # refused before any training
        sweep(shard="0/1", train_steps=4)
    # shards made on a machine with other folders merge here (the data found by its content)
    moved = tmp_path / "elsewhere"
    shutil.copytree(tmp_path / "missing_modality" / "shards", moved / "missing_modality" / "shards")
    data = shutil.copytree(dataset_dir, tmp_path / "data_copy")
    run_command(exp_missing_modality, workdir=str(moved), data=str(data), merge=True)
    moved_runs = results(moved, "missing_modality") / "runs.csv"
    assert moved_runs.read_bytes() == (merged / "runs.csv").read_bytes()


def test_missing_modality_sweep_from_config_or_flags():
    from experiments import exp_missing_modality

    config = tiny_config()
    assert (config.missing_modality.sizes, config.missing_modality.seeds) == ((2, 3), (0, 1))
    with flagsaver.flagsaver(sizes=None, seeds=None):
        assert exp_missing_modality.sweep(config) == ((2, 3), (0, 1))
        config.missing_modality.sizes = (4,)  # the config's values, not a copy made at import
        assert exp_missing_modality.sweep(config) == ((4,), (0, 1))
    with flagsaver.flagsaver(sizes=["5", "7"]):
        assert exp_missing_modality.sweep(config) == ((5, 7), (0, 1))
    with flagsaver.flagsaver(sizes=["5"], seeds=["3"]):
        assert exp_missing_modality.sweep(config) == ((5,), (3,))
        del config.missing_modality
        assert exp_missing_modality.sweep(config) == ((5,), (3,))  # flags need no section
    no_section = pytest.raises(ValueError, match="no 'missing_modality' section")
    with flagsaver.flagsaver(sizes=["5"], seeds=None), no_section:
        exp_missing_modality.sweep(config)
    paper = experiments_config.get_config("paper").missing_modality
    assert (paper.sizes, paper.seeds) == ((5, 10, 20, 40, 80), (0, 1, 2))
    small = experiments_config.get_config("small").missing_modality
    assert (min(small.sizes), max(small.sizes)) == (10, 80)  # the paper's range, kept


ABLATION_VARIANTS = ["std_authors", "targets_all", "loss_sum"]


@pytest.fixture(scope="module")
def ablation_run(tmp_path_factory, dataset_dir) -> tuple[pathlib.Path, str]:
    """(workdir, printed output) of the tiny ablation run in one process."""
    from experiments import exp_ablation

    workdir = tmp_path_factory.mktemp("ablation")
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        run_command(
            exp_ablation, variants=ABLATION_VARIANTS, workdir=str(workdir), data=dataset_dir
        )
    return workdir, printed.getvalue()


def test_ablation_table(ablation_run, dataset_dir):
    from experiments import exp_ablation

    tmp_path, printed = ablation_run
    kwargs = dict(workdir=str(tmp_path), data=dataset_dir)
    # targets_all is the recipe's own setting: left out (no run, no row)
    out = results(tmp_path, "ablation")
    rows = read_csv(out / "ablation.csv")
    names = [r["variant"] for r in rows]
    assert names == ["recipe", "std_authors", "pixel-NN", "latent-NN", "training mean"]
    runs = sorted(p.name for p in (tmp_path / "ablation").iterdir())
    assert runs == ["recipe", "shards", "std_authors"]  # the runs, and the shard files
    for r in rows:
        for col in ("val image", "val joint", "test image", "test joint"):
            assert np.isfinite(float(r[col])), (r["variant"], col)
    assert rows[0]["test image < pixel-NN"] in {"0", "1", "2"}
    assert "pixel-NN" in printed and "latent-NN" in printed and "training mean" in printed
    info = json.loads((out / "info.json").read_text())
    assert info["variants"]["std_authors"] == ['model.std_param="authors"']
    with pytest.raises(ValueError, match="unknown variants"):
        run_command(exp_ablation, variants=["nope"], overwrite=True, **kwargs)


def test_ablation_shards_merge_to_the_one_process_table(tmp_path, dataset_dir, ablation_run):
    """The ablation as two parts (--shard=0/2: the recipe with the baselines and the training
    mean, --shard=1/2: std_authors), then --merge: the one-process table byte for byte; asking
    for fewer variants later reuses the finished shards."""
    from experiments import exp_ablation

    def study(**flag_values):
        run_command(exp_ablation, workdir=str(tmp_path), data=dataset_dir, **flag_values)

    study(variants=ABLATION_VARIANTS, shard="0/2")
    assert not (tmp_path / "results").exists()
    with pytest.raises(ValueError, match="recipe's shard"):  # the baselines' rows are in it
        run_command(exp_ablation, workdir=str(tmp_path / "w"), data=dataset_dir, merge=True)
    study(variants=ABLATION_VARIANTS, shard="1/2")
    study(variants=ABLATION_VARIANTS, merge=True)
    one, merged = (results(w, "ablation") for w in (ablation_run[0], tmp_path))
    assert_same_results(one, merged, ("ablation.csv", "ablation.md"), paths=("runs_dir",))
    study(variants=["recipe"], merge=True, overwrite=True)  # the recipe's shard alone
    rows = read_csv(merged / "ablation.csv")
    assert [r["variant"] for r in rows] == ["recipe", "pixel-NN", "latent-NN", "training mean"]


def test_latent_snapshots(tmp_path, dataset_dir):
    from dmbn_jax.data import load_dataset
    from dmbn_jax.training import checkpoint as ckpt_lib
    from experiments import exp_latent

    kwargs = dict(workdir=str(tmp_path), data=dataset_dir, train_steps=4, tsne_iters=250)
    run_command(exp_latent, **kwargs)
    out = results(tmp_path, "latent")
    rows = read_csv(out / "ratio.csv")
    assert [int(r["step"]) for r in rows] == [0, 1, 2, 4]  # paper steps scaled to 4
    train_states = int(load_dataset(dataset_dir).lengths[SPLITS["train"]].sum())
    assert {int(r["states"]) for r in rows} == {train_states}
    for name in ("tsne.png", "ratio.png", "tsne.npz", "info.json"):
        assert (out / name).is_file()
    # The ratio is the metric's value on the cached encodings of each snapshot.
    cache = tmp_path / "latent" / "encodings"
    for r in rows:
        with np.load(cache / f"step_{int(r['step']):09d}.npz") as f:
            ratio = metrics.blending_ratio(f["z_image"], f["z_joint"])
            assert f["z_image"].shape[0] == int(r["states"])
        assert float(r["blending_ratio"]) == pytest.approx(ratio, rel=1e-9)
    with np.load(out / "tsne.npz") as f:
        assert f["step4_image"].shape == (int(rows[0]["states"]), 2)
    # The parameters changed between snapshots (the encodings are not all the same).
    with np.load(cache / f"step_{0:09d}.npz") as a, np.load(cache / f"step_{4:09d}.npz") as b:
        assert not np.allclose(a["z_image"], b["z_image"])
    # A re-run reuses the cached snapshots: no further training.
    ckpt = ckpt_lib.Checkpointer(tmp_path / "latent" / "dmbn")
    before = ckpt.all_steps()
    ckpt.close()
    assert max(before) == 4
    run_command(exp_latent, overwrite=True, **kwargs)
    ckpt = ckpt_lib.Checkpointer(tmp_path / "latent" / "dmbn")
    assert ckpt.all_steps() == before
    ckpt.close()


def test_tsne_all(tmp_path, runs):
    from experiments import exp_tsne_all

    run_command(exp_tsne_all, workdir=str(tmp_path), dmbn_workdir=str(runs["dmbn"]), tsne_iters=250)
    out = results(tmp_path, "tsne_all")
    rows = read_csv(out / "neighbours.csv")
    assert [r["encoding"] for r in rows] == [
        "image encodings",
        "joint encodings",
        "blended (all modalities)",
    ]
    with np.load(out / "tsne_all.npz") as f:
        states = f["episode"].shape[0]
        assert sorted(set(f["dataset_index"].tolist())) == SPLITS["train"]
        for key in ("image", "joint", "blended"):
            assert f[key].shape == (states, 2)
    assert {int(r["states"]) for r in rows} == {states}
    info = json.loads((out / "info.json").read_text())
    assert 0.0 <= info["blending_ratio"] <= 1.5
    assert (out / "tsne_all.png").is_file()


def test_benchmark_query(capsys):
    from benchmarks import query_speed as benchmark_query
    from benchmarks import query_timing as query_benchmark

    with flagsaver.flagsaver(size="tiny", horizon=4, batch_sizes=["1", "2"], repeats=1):
        benchmark_query.main(["prog"])
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| ")]
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in lines[2:]]
    assert [(c[0], c[2]) for c in cells] == [
        *(3 * [("DMBN", "1")]),
        *(3 * [("DMBN", "2")]),
        ("MVAE", "1"),
        ("MVAE", "2"),
    ]
    assert cells[-1][1] == "rollout (3 sequential steps)"
    assert all(float(c[5]) > 0 and float(c[6]) > 0 for c in cells)  # latency, trajectories/s
    assert [c[7] for c in cells if c[1].startswith("query")] == ["1", "1"]
    # MB to the host: float32 means + stds vs uint8 image means alone (8x fewer image bytes)
    full, means = (
        [float(c[8]) for c in cells if c[1] == f"predict_batch ({m})"]
        for m in ("host in/out", "uint8 image means only")
    )
    assert len(full) == len(means) == 2 and all(
        0 < m < f / 6 for f, m in zip(full, means, strict=True)
    )
    with pytest.raises(ValueError, match="horizon"):
        query_benchmark.benchmark(tiny_config(), horizon=1, batches=[1])


def test_benchmark_train_tables(tmp_path):
    # A subprocess: benchmark_train and benchmark_query define flags of the same names.
    args = dict(
        model="tiny",
        image_size=32,
        batch_sizes=2,
        num_targets=2,
        dtypes="float32",
        upsample_convs="fused,s2d",
        encoder_stems="s2d",
        devices=1,
        steps=1,
        episodes=2,
        tmax=6,
        query_steps=3,
        num_sets=2,
        repeats=1,
        profile_dir=tmp_path / "prof",
    )
    cmd = [sys.executable, "-m", "benchmarks.train_speed"]
    cmd += [f"--{k}={v}" for k, v in args.items()]
    out = subprocess.run(
        cmd, capture_output=True, text=True, check=True, cwd=REPO, timeout=300
    ).stdout
    lines = [line for line in out.splitlines() if line.startswith("| ")]
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in lines]
    train = [c for c in cells if len(c) == 14 and c[0] == "1"]
    query = [c for c in cells if len(c) == 11 and c[0] == "float32"]
    assert [(c[2], c[3], c[4]) for c in train] == [("fused/s2d", "2", "2"), ("s2d/s2d", "2", "2")]
    assert all(float(c[6]) > 0 and c[13].startswith("0/") for c in train)  # float32: no 16-bit
    # XLA's FLOP and byte counts, the achieved rate (no peak for a CPU), the step's kernels
    assert all(float(c[8]) > 0 and float(c[9]) > 0 for c in train)
    assert all(float(c[10]) >= 0 and c[11] == "-" for c in train)
    assert all(int(c[12]) > 10 for c in train)
    assert [(c[1], c[2]) for c in query] == [("fused/s2d", "2"), ("s2d/s2d", "2")]
    assert all(float(x) > 0 for c in query for x in c[3:])
    # 2 sets x 3 steps of 32x32x3: float32 means + stds vs uint8 means (+ the joints' means)
    frames = 2 * 3 * 32 * 32 * 3
    assert [(float(c[4]), float(c[6])) for c in query] == 2 * [
        (round((8 * frames + 2 * 2 * 3 * 7 * 4) / 1e6, 3), round((frames + 2 * 3 * 7 * 4) / 1e6, 3))
    ]
    prof = tmp_path / "prof"
    traces = sorted(p.relative_to(prof).parts[0] for p in prof.glob("**/perfetto_trace.json.gz"))
    assert traces == ["float32_fused_s2d_B2_K2_dev1", "float32_s2d_s2d_B2_K2_dev1"]


def test_bad_inputs_fail_before_work(tmp_path, dataset_dir):
    from experiments import exp_long_term, exp_tsne_all

    with pytest.raises(FileNotFoundError, match="--data"):
        run_command(exp_long_term, workdir=str(tmp_path), data=str(tmp_path / "nope"))
    with pytest.raises(ValueError, match="--workdir"):
        run_command(exp_long_term, workdir=None, data=dataset_dir)
    with pytest.raises(ValueError, match="num_frames"):
        run_command(exp_long_term, workdir=str(tmp_path), data=dataset_dir, num_frames=0)
    with pytest.raises(FileNotFoundError, match="dmbn_workdir"):
        run_command(exp_tsne_all, workdir=str(tmp_path), dmbn_workdir=str(tmp_path / "none"))
    assert not (tmp_path / "dmbn").exists() and not (tmp_path / "results").exists()


def test_benchmark_train_flops_only():
    # Lowering only: the packed encoder's FLOP cut at K=1 (B=10, obs_max 5: 30 of 50 slots).
    cmd = [sys.executable, "-m", "benchmarks.train_speed", "--flops_only", "--model=tiny"]
    cmd += ["--image_size=32", "--settings=10x1,1x1", "--dtypes=float32", "--num_sets="]
    cmd += ["--upsample_convs=s2d", "--encoder_stems=s2d", "--episodes=2", "--tmax=6"]
    out = subprocess.run(
        cmd, capture_output=True, text=True, check=True, cwd=REPO, timeout=300
    ).stdout
    cells = [
        [c.strip() for c in line.strip("|").split("|")]
        for line in out.splitlines()
        if line.startswith("| float32")
    ]
    assert [(c[2], c[3], c[4], c[5]) for c in cells] == [
        ("10", "1", "30", "50"),
        ("1", "1", "5", "5"),
    ]
    packed, every = float(cells[0][6]), float(cells[0][7])
    assert 0 < packed < every  # fewer encoder FLOPs per target, same decoder
    assert float(cells[1][6]) == float(cells[1][7])  # B=1 can hold obs_max: nothing to cut


@pytest.mark.parametrize("command", ["exp_horizon", "exp_long_term", "exp_tsne_all"])
def test_missing_split_is_refused_before_training(tmp_path, command):
    """A dataset without the split an experiment evaluates (or its runs train on) stops the
    command with one line naming it, before anything is trained."""
    import importlib

    data = write_learnable_dataset(tmp_path / "data", num_episodes=4, lengths=(8, 10))
    module = importlib.import_module(f"experiments.{command}")
    with pytest.raises(ValueError, match="has no split 'test'; splits: \\['train', 'val'\\]"):
        run_command(module, workdir=str(tmp_path / "w"), data=data, split="test")
    assert not (tmp_path / "w" / "dmbn").exists()
