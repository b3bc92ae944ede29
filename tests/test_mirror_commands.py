"""The three mirror commands (exp_mirror, exp_template_matching, exp_generalization) complete
on the tiny config: a few collected episodes, tiny models for two seeds, two scenarios. The
models trained by the first command are reused by the others (same --workdir)."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

import pytest
from absl import flags
from absl.testing import flagsaver

from dmbn_jax.analysis.results import read_csv
from experiments import exp_generalization, exp_mirror, exp_template_matching
from experiments.configs import mirror as mirror_config

BASELINE = "training mean (baseline)"


@pytest.fixture(scope="module", autouse=True)
def parsed_flags():
    if not flags.FLAGS.is_parsed():
        flags.FLAGS.mark_as_parsed()


def run(module, workdir: pathlib.Path, **flag_values) -> None:
    with flagsaver.flagsaver(
        config=mirror_config.get_config("tiny"), workdir=str(workdir), **flag_values
    ):
        module.main(["prog"])


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> pathlib.Path:
    path = tmp_path_factory.mktemp("mirror")
    run(exp_mirror, path)
    return path


def test_exp_mirror_writes_table1_and_figures(workdir, capsys):
    out = workdir / "results" / "mirror"
    table1 = read_csv(out / "tab_my-table.csv")
    cells = {(r["model"], r["judge"], r["case"]) for r in table1}
    assert cells == {
        (m, j, c)
        for m, j in (("image + joint", "images"), ("image + joint", "executed joints"),
                     ("image only", "images"), (BASELINE, "images"), (BASELINE, "executed joints"))
        for c in ("case 1", "case 2")
    }  # fmt: skip
    verdicts = ("success (egocentric)", "effect-based", "other", "uninformative")
    verdicts += ("fail (disturbed)",)
    for r in table1:
        counts = sum(int(r[k]) for k in verdicts)
        seeds = 1 if r["model"] == BASELINE else 2
        assert counts + int(r["not answerable (gate failed)"]) == int(r["seeds"]) == seeds
        assert 0 < float(r["chance egocentric"]) < 0.5
    # Three steps of training: every seed fails the gate, so Table 1 is not answerable; the
    # baseline (not gated) says nothing: uninformative.
    gate = read_csv(out / "gate.csv")
    assert len(gate) == 4 and {g["gate"] for g in gate} == {"failed"}
    episodes = read_csv(out / "gate_episodes.csv")  # each own test episode of each seed
    assert len(episodes) == sum(int(g["test_episodes"]) for g in gate)
    joints = [g for g in gate if g["model"] == "image + joint"]
    assert all(g["retrieved_joints_executed_right"] != "-" for g in joints)
    assert {g["retrieved_joints_executed_right"] for g in gate if g not in joints} == {"-"}
    assert sum(e["action_right"] == "True" for e in episodes) == sum(
        int(g["action_right"]) for g in gate
    )
    for r in table1:
        if r["model"] == BASELINE:
            assert int(r["uninformative"]) + int(r["fail (disturbed)"]) == 1
        else:
            assert r["answer"] == "not answerable" and int(r["success (egocentric)"]) == 0
    rows = read_csv(out / "judgements.csv")
    assert len(rows) == (2 * 2 + 1) * 2 * 2  # (models x seeds + baseline) x scenarios x angles
    assert {r["image_verdict"] for r in rows} <= {"egocentric", "effect-based", "other",
                                                   "uninformative", "fail"}  # fmt: skip
    assert {r["image_verdict"] for r in rows if r["model"] == BASELINE} <= {"uninformative"}
    assert read_csv(out / "chance.csv")
    assert (out / "fig_mirrorimagine.png").stat().st_size > 0
    assert read_csv(out / "imitation.csv")
    info = json.loads((out / "info.json").read_text())
    assert info["thresholds"]["lift_threshold_m"] == 0.15
    # A second run without --overwrite is refused before any work, with one line.
    with pytest.raises(FileExistsError, match="overwrite"):
        run(exp_mirror, workdir)


def test_exp_template_matching_reuses_the_models(workdir):
    run(exp_template_matching, workdir)
    out = workdir / "results" / "template_matching"
    rows = read_csv(out / "matches.csv")
    methods = [(r["method"], r["model"]) for r in rows]
    assert methods.count(("pixel", "-")) == 2  # one per case
    assert methods.count(("latent", "image + joint")) == 4  # cases x seeds
    assert (out / "fig_temp_matching.png").stat().st_size > 0


def test_exp_generalization_judges_against_the_truth(workdir):
    run(exp_generalization, workdir)
    out = workdir / "results" / "generalization"
    summary = read_csv(out / "summary.csv")
    assert {r["variant"] for r in summary} == {"default (test split)", "blue_object", "big_object"}
    runs = read_csv(out / "runs.csv")
    assert len(runs) == 2 * 2 * 2 * 2  # variants x episodes x models x seeds
    assert (out / "fig_expgeneral.png").stat().st_size > 0


def test_a_config_that_is_not_a_mirror_config_is_refused(tmp_path):
    from experiments.configs import experiments as experiments_config

    config = experiments_config.get_config("tiny")
    with (
        flagsaver.flagsaver(config=config, workdir=str(tmp_path)),
        pytest.raises(ValueError, match="mirror.py"),
    ):
        exp_mirror.main(["prog"])
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize(
    "field, value, match",
    [("seed_study", "grouped", "seed_study"), ("physics", "warp", "physics")],
)
def test_a_bad_mirror_setting_is_refused_before_work(tmp_path, field, value, match):
    from experiments import mirror_setup

    config = mirror_config.get_config("tiny")
    config[field] = value
    with pytest.raises(ValueError, match=match):
        mirror_setup.check_config(config, "exp_mirror")
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize(
    "hand, threshold, match",
    [("claw", 0.5, "config.execution: unknown hand rule"),
     ("gripper", 1.5, r"config.execution: hand threshold must be a fraction in \(0, 1\)")],
)  # fmt: skip
def test_a_bad_hand_rule_is_refused_before_work(tmp_path, hand, threshold, match):
    from experiments import mirror_setup

    config = mirror_config.get_config("tiny")
    config.execution.update(hand=hand, hand_threshold=threshold)
    with pytest.raises(ValueError, match=match):
        mirror_setup.check_config(config, "exp_mirror")
    assert not any(tmp_path.iterdir())


def test_only_a_hand_rule_other_than_the_default_enters_the_fingerprint():
    from dmbn_jax.mirror import shards as mirror_shards

    config = mirror_config.get_config("small")
    key = mirror_shards.fingerprint(config)
    config.execution.hand_threshold = 0.3  # unused by 'reference'
    assert mirror_shards.fingerprint(config) == key
    del config["execution"]  # a config from before the hand rule: the same results
    assert mirror_shards.fingerprint(config) == key
    keys = set()
    for t in (0.25, 0.5):
        config = mirror_config.get_config("small")
        config.execution.update(hand="gripper", hand_threshold=t)
        keys.add(mirror_shards.fingerprint(config))
    assert len(keys) == 2 and key not in keys


def test_a_hand_rule_chosen_on_val_enters_the_fingerprint_and_is_checked():
    from dmbn_jax.mirror import shards as mirror_shards
    from experiments import mirror_setup

    config = mirror_config.get_config("small")
    key = mirror_shards.fingerprint(config)
    config.execution.hand = "val"
    chosen = mirror_shards.fingerprint(config)
    config.execution.candidates = "0.5"
    assert len({key, chosen, mirror_shards.fingerprint(config)}) == 3
    assert mirror_setup.hand_rule(config).is_default  # the training-mean baseline's rule
    assert [str(r) for r in mirror_setup.hand_choice(config).candidates] == [
        "reference (the hand command as given)",
        "gripper (closed from 50 % of the way to closed)",
    ]
    for candidates, match in (("0.5,1.5", r"fraction in \(0, 1\)"), ("0.5,0.5", "distinct")):
        config.execution.candidates = candidates
        with pytest.raises(ValueError, match="config.execution: candidates .*" + match):
            mirror_setup.hand_choice(config)


def test_each_model_has_its_hand_rule_chosen_on_its_own_val_episodes(workdir):
    """execution.hand = 'val': every image + joint seed's imagined val joints executed under
    each candidate rule, one rule chosen per seed by the stated rule, and that seed's gate (on
    test) executed under it; the image-only model and the baseline are untouched."""
    from dmbn_jax.analysis.results import ResultsDir
    from dmbn_jax.data import load_dataset
    from dmbn_jax.mirror import hand_choice
    from dmbn_jax.mirror import study as mirror_study
    from experiments import mirror_setup

    config = mirror_config.get_config("tiny")
    config.execution.update(hand="val", candidates="0.5")
    dataset = load_dataset(workdir / "data" / "dataset")
    models = mirror_setup.train_models(config, workdir, dataset)  # the trained ones, only read
    options = mirror_setup.study_options(config)
    with ResultsDir(workdir, "mirror_hand_val") as out:
        mirror_study.run(models, dataset, mirror_setup.observations(config), options, out)
    res = workdir / "results" / "mirror_hand_val"
    choice = read_csv(res / "hand_choice.csv")
    assert [(r["seed"], r["split"]) for r in choice] == [(s, "val") for s in "0011"]
    assert all(int(r[k]) <= int(r["episodes"]) for r in choice for k in ("imagined", "recorded"))
    chosen = {r["seed"]: r["hand_rule"] for r in choice if r["chosen"] == "True"}
    assert sorted(chosen) == ["0", "1"]
    for seed in ("0", "1"):
        rows = [r for r in choice if r["seed"] == seed]
        counts = [{k: int(r[k]) for k in ("imagined", "recorded")} | {"hand_rule": r["hand_rule"]}
                  for r in rows]  # fmt: skip
        rules = hand_choice.candidate_rules([0.5])
        assert chosen[seed] == str(hand_choice.choose(counts, rules))
    gate = read_csv(res / "gate.csv")
    assert {g["seed"]: g["hand_rule"] for g in gate if g["model"] == "image + joint"} == chosen
    assert {g["hand_rule"] for g in gate if g["model"] == "image only"} == {"-"}
    info = json.loads((res / "info.json").read_text())
    assert info["thresholds"]["execution_hand_rule"].startswith("chosen per model and seed on")


def test_the_hand_choice_keeps_the_recorded_joints_and_breaks_ties_towards_reference():
    from dmbn_jax.mirror.hand_choice import candidate_rules, choose

    rules = candidate_rules([0.25, 0.5, 0.75])
    names = [str(r) for r in rules]

    def rows(imagined, recorded):
        return [{"hand_rule": n, "imagined": i, "recorded": r}
                for n, i, r in zip(names, imagined, recorded, strict=True)]  # fmt: skip

    assert choose(rows([3, 4, 5, 5], [10] * 4), rules) is rules[2]  # a tie: nearest 0.5
    assert choose(rows([3, 3, 3, 3], [10] * 4), rules).is_default  # a tie: reference
    assert choose(rows([3, 9, 4, 5], [10, 8, 10, 10]), rules) is rules[3]  # 0.25 breaks recorded
    with pytest.raises(ValueError, match="distinct"):
        candidate_rules([])


def test_share_deals_the_runs_round_robin():
    from experiments import mirror_setup, mirror_train

    config = mirror_config.get_config("tiny")  # seeds 0, 1
    assert mirror_setup.share(config, 0, 1) == {"image_joint": (0, 1), "image_only": (0, 1)}
    assert mirror_setup.share(config, 1, 2) == {"image_joint": (1,), "image_only": (1,)}
    dealt = [
        (k, s)
        for i in range(3)
        for k, seeds in mirror_setup.share(config, i, 3).items()
        for s in seeds
    ]
    assert sorted(dealt) == sorted((k, s) for k in mirror_setup.KINDS for s in (0, 1))
    for index, count in ((2, 2), (0, 0), (-1, 2)):
        with pytest.raises(ValueError, match="i/n"):
            mirror_setup.share(config, index, count)
    assert mirror_train.parse_share("3/4") == (3, 4)
    with pytest.raises(ValueError, match="--share"):
        mirror_train.parse_share("3")


def test_a_finished_study_is_only_read(workdir, monkeypatch):
    """The three commands may run at once on one trained study: a finished one is not entered
    by the seed study (no lock, no restore), only its models are loaded."""
    from dmbn_jax.data import load_dataset
    from experiments import mirror_setup

    config = mirror_config.get_config("tiny")
    dataset = load_dataset(workdir / "data" / "dataset")

    def refuse(*args, **kwargs):
        raise AssertionError("a finished study was trained again")

    monkeypatch.setattr(mirror_setup, "run_seed_study", refuse)
    models = mirror_setup.train_models(config, workdir, dataset)
    assert {k: sorted(v) for k, v in models.items()} == {k: [0, 1] for k in mirror_setup.KINDS}
    run = mirror_setup.kind_config(config, "image_joint", dataset)
    assert not mirror_setup.finished(run, workdir / "image_joint", (0, 1, 2))  # seed 2 missing
    run.train.steps += 1
    assert not mirror_setup.finished(run, workdir / "image_joint", (0, 1))  # not at its end


def test_mirror_train_shares_then_writes_the_whole_summary(workdir):
    """A share trains (here: restores) its seeds and writes their summary; a run of all shares
    after it writes the whole study's summary."""
    from experiments import mirror_train

    summary = workdir / "image_joint" / "seed_study.json"
    with flagsaver.flagsaver(share="1/2", kinds=["image_joint"]):
        run(mirror_train, workdir)
    assert json.loads(summary.read_text())["seeds"] == [1]
    run(mirror_train, workdir)
    assert json.loads(summary.read_text())["seeds"] == [0, 1]
    with flagsaver.flagsaver(kinds=["video"]), pytest.raises(ValueError, match="--kinds"):
        run(mirror_train, workdir)


def test_merged_shards_give_the_tables_of_one_process(workdir):
    """The tiny study in shards (two processes' parts, the models already trained, so only
    read), merged: the same tables as exp_mirror wrote in one process; a rerun skips every
    shard; a merge of some shards names the missing ones."""
    from dmbn_jax.io import shards
    from experiments import mirror_merge, mirror_shard

    out = workdir / "results" / "mirror"
    tables = ("gate", "gate_episodes", "tab_my-table", "chance", "summary", "judgements",
              "imitation", "calibration")  # fmt: skip
    one = {t: (out / f"{t}.csv").read_text() for t in tables}
    for part in ("0/2", "1/2"):
        with flagsaver.flagsaver(shard=part):
            run(mirror_shard, workdir)
    every = mirror_shard.study(mirror_config.get_config("tiny"))
    found, missing = shards.read_shards(workdir, every)
    assert len(found) == 5 and not missing  # the baseline + 2 kinds x 2 seeds
    assert list((workdir / "shards" / "figures").glob("fig_mirrorimagine_*.png"))
    with flagsaver.flagsaver(overwrite=True):
        run(mirror_merge, workdir)
    for t in tables:
        assert (out / f"{t}.csv").read_text() == one[t], t
    # a rerun runs nothing; without a shard, the merge names it
    run(mirror_shard, workdir)
    (workdir / "shards" / "twin-image_only-seed1.json").unlink()
    with flagsaver.flagsaver(overwrite=True):
        run(mirror_merge, workdir)
    info = json.loads((out / "info.json").read_text())
    assert info["shards_missing"] == ["twin-image_only-seed1"]


def test_a_stopped_shard_is_carried_to_the_next_call(workdir, tmp_path, monkeypatch, capsys):
    """mirror_pack packs the run of a part's model shard that has no shard file; unpacked into
    the next call's workdir (beside its own collection), mirror_shard finishes that shard from
    it without training again."""
    import shutil

    from experiments import mirror_pack, mirror_setup, mirror_shard

    # Both calls use one workdir path (a run's config records its data's), as the GPU script.
    call2 = tmp_path / "w"
    shutil.copytree(workdir, call2, ignore=shutil.ignore_patterns("shards", "results"))
    for cfg in call2.glob("*/seed_*/config.json"):  # as if trained in w: its data's path
        cfg.write_text(cfg.read_text().replace(str(workdir), str(call2)))
    with flagsaver.flagsaver(shard="3/5", pack_dir=str(tmp_path / "parts")):  # image + joint seed 1
        run(mirror_pack, call2)
    assert "image_joint/seed_1 at step 3" in capsys.readouterr().out
    call1 = call2.rename(tmp_path / "call1")  # the first machine is gone ...
    shutil.copytree(call1 / "data", call2 / "data")  # ... the next call collects the same data
    with flagsaver.flagsaver(unpack=str(tmp_path / "parts")):
        run(mirror_pack, call2)
    assert sorted(p.name for p in call2.iterdir()) == ["data", "image_joint"]

    def no_training(*args, **kwargs):
        raise AssertionError("the carried run was trained again")

    monkeypatch.setattr(mirror_setup, "run_seed_study", no_training)
    with flagsaver.flagsaver(shard="3/5"):
        run(mirror_shard, call2)
    assert (call2 / "shards" / "twin-image_joint-seed1.json").is_file()
    with flagsaver.flagsaver(shard="3/5", pack_dir=str(tmp_path / "again")):  # finished: nothing
        run(mirror_pack, call2)
    assert "nothing packed" in capsys.readouterr().out
    with pytest.raises(ValueError, match="exactly one of --pack_dir"):
        run(mirror_pack, call2)


def test_gate_curve_points_are_shards(workdir, capsys):
    """The gate's curve: one point per (steps, kind, seed), each its own run, gated; a second
    call only reports."""
    from experiments import mirror_gate_curve

    config = mirror_config.get_config("tiny")
    config.seeds = "0"
    with flagsaver.flagsaver(config=config, workdir=str(workdir), steps=["2"]):
        mirror_gate_curve.main(["prog"])
        with flagsaver.flagsaver(report=True):
            mirror_gate_curve.main(["prog"])
    rows = read_csv(workdir / "curve" / "gate_curve.csv")
    assert [(r["step"], r["model"], r["seed"], r["gate"]) for r in rows] == [
        ("2", "image + joint", "0", "failed")
    ]
    assert rows[0]["action_right"].endswith("/2")
    episodes = read_csv(workdir / "curve" / "gate_curve_episodes.csv")
    assert [e["step"] for e in episodes] == ["2", "2"]
    assert (workdir / "curve" / "steps_2" / "image_joint" / "seed_0").is_dir()


def test_the_hand_rule_is_chosen_on_val_then_read_on_test(workdir, capsys):
    """Every rule's executed counts on val, the choice, then test for the chosen rule and the
    default; the gate's rows state the rule (the gate curve's run of --steps is reused)."""
    from experiments import mirror_hand_rule

    config = mirror_config.get_config("tiny")
    config.seeds = "0"
    with flagsaver.flagsaver(config=config, workdir=str(workdir), steps=["2"], thresholds=["0.5"]):
        mirror_hand_rule.main(["prog"])
    out = workdir / "results" / "hand_rule_steps2_seeds0"
    choice = read_csv(out / "choice.csv")
    rules = [
        "reference (the hand command as given)",
        "gripper (closed from 50 % of the way to closed)",
    ]
    assert [(r["split"], r["hand_rule"], r["seed"]) for r in choice] == [
        ("val", h, "0") for h in rules
    ]
    assert all(
        int(r[k]) <= int(r["episodes"])
        for r in choice
        for k in ("recorded", "retrieved", "imagined", "mean")
    )
    info = json.loads((out / "info.json").read_text())
    chosen = info["chosen"]["stated"]
    assert chosen in rules and "chosen on val: " + chosen in capsys.readouterr().out
    test = read_csv(out / "test.csv")
    assert {r["split"] for r in test} == {"test"} and chosen in {r["hand_rule"] for r in test}
    gate = read_csv(out / "gate.csv")
    assert [r["hand_rule"] for r in gate] == [r["hand_rule"] for r in test]
    assert info["thresholds"]["execution_hand_rule"] == chosen
    assert read_csv(out / "gate_val.csv")[0]["val_episodes"] == choice[0]["episodes"]


@pytest.mark.parametrize(
    "args, match",
    [(["--thresholds=0.25,1.5"], "--thresholds: hand threshold must be a fraction in (0, 1)"),
     (["--config.execution.hand=claw"], "config.execution: unknown hand rule 'claw'"),
     (["--choose_on=test"], "--choose_on must be a split other than test"),
     (["--config.execution.hand=val"], "this command chooses the rule itself"),
     (["--chosen=1"], "--chosen must be '', 'reference' or a threshold in (0, 1)")],
)  # fmt: skip
def test_a_bad_hand_rule_command_is_refused_in_one_line_before_any_work(tmp_path, args, match):
    repo = pathlib.Path(__file__).resolve().parents[1]
    work = tmp_path / "w"
    cmd = [sys.executable, "-m", "experiments.mirror_hand_rule", f"--workdir={work}",
           "--config=experiments/configs/mirror.py:tiny", "--steps=2", *args]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(repo), "MUJOCO_GL": "egl"}
    proc = subprocess.run(cmd, cwd=repo, env=env, capture_output=True, text=True)
    lines = [line for line in (proc.stdout + proc.stderr).splitlines() if line.strip()]
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and lines[0].startswith("error: ") and match in lines[0], lines
    assert not work.exists()
