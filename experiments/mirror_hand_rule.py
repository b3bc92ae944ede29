"""The executor's hand rule (dmbn_jax/mirror/execution.py HandRule), chosen on validation
episodes: the gate's executed criterion under each rule, for the model's imagined joints beside
the retrieved training trajectory's, the episodes' own recorded ones and the training-mean
prediction's, every source executed under the same rule.

python -m experiments.mirror_hand_rule --config=experiments/configs/mirror.py:small \\
    --workdir=runs/gate_curve_small --steps=18000 --config.seeds=0 \\
    [--thresholds=0.1,0.25,0.5,0.75] [--choose_on=val]

Trains (or reuses) the gate curve's image + joint run of --steps (the gate curve's flag, one
value here) for each seed of config.seeds
(experiments/mirror_gate_curve.py: <workdir>/curve/steps_<n>/image_joint/seed_<s>; <workdir>/data
collected if it is not there), then:

1. on the --choose_on split: executed-right counts under 'reference' (the hand command as given)
   and 'gripper' at each threshold;
2. chooses the rule (CHOICE_RULE): the most imagined joints executed right, summed over the
   seeds, among the rules under which the recorded joints execute right at least as often as
   under 'reference' (a rule must not break the robot's own commands); ties go to 'reference',
   then to the threshold nearest 0.5, then to the lower one;
3. only then reads the test split: the same counts for the chosen rule and for 'reference', and
   the gate's full rows (gate.py) under each.

--chosen=<rule> reads test for a rule chosen before (e.g. on another seed's val) instead.

Writes <workdir>/results/hand_rule_steps<n>_seeds<s>/: choice (the counts on --choose_on),
test, gate (the gate's rows on test), gate_<choose_on>, episodes (every rule's per-episode
verdicts), .csv and .md, and info.json (refused if there, unless --overwrite).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

from absl import app, flags

from dmbn_jax.analysis.models import Model
from dmbn_jax.mirror import execution, hand_choice
from dmbn_jax.mirror import gate as mirror_gate
from dmbn_jax.mirror import study as mirror_study
from dmbn_jax.mirror.execution import HandRule
from dmbn_jax.training.dmbn.multi_seed import parse_seeds
from dmbn_jax.training.dmbn.settings import validate_config
from experiments import entry, mirror_gate_curve, mirror_setup

_THRESHOLDS = flags.DEFINE_list(
    "thresholds", ["0.1", "0.25", "0.5", "0.75"], "Gripper thresholds (fractions in (0, 1))."
)
_CHOOSE_ON = flags.DEFINE_string("choose_on", "val", "The split the rule is chosen on (not test).")
_CHOSEN = flags.DEFINE_string(
    "chosen",
    "",
    "A rule chosen before (another run's choice): 'reference' or a gripper "
    "threshold; the --choose_on counts are still printed. '': choose here.",
)
KIND = "image_joint"
NAME = "hand_rule"
CHOICE_RULE = hand_choice.CHOICE_RULE


def point_steps(values: Sequence[str]) -> int:
    """The one --steps value (the gate curve's flag): the run whose rule is chosen."""
    try:
        (steps,) = (int(v) for v in values)
    except ValueError:
        raise ValueError(f"--steps must be one positive integer, got {list(values)}") from None
    if steps < 1:
        raise ValueError(f"--steps must be one positive integer, got {list(values)}")
    return steps


def candidate_rules(thresholds: Sequence[str]) -> list[HandRule]:
    """'reference', then 'gripper' at each threshold; ValueError for a bad one."""
    try:
        values = [float(t) for t in thresholds]
    except ValueError:
        raise ValueError(f"--thresholds must be numbers, got {list(thresholds)}") from None
    try:
        return list(hand_choice.candidate_rules(values))
    except ValueError as e:
        raise ValueError(f"--thresholds: {e}") from None


def given_rule(text: str) -> HandRule | None:
    """--chosen: None (choose here), 'reference' or a gripper threshold."""
    if not text:
        return None
    if text == HandRule.name:
        return HandRule()
    try:
        return HandRule("gripper", float(text))
    except ValueError as e:
        raise ValueError(
            f"--chosen must be '', 'reference' or a threshold in (0, 1): {e}"
        ) from None


def rule_rows(
    ctx: mirror_study.Context, models: Mapping[int, Model], rules: Sequence[HandRule]
) -> tuple[list[dict], list[dict], list[dict]]:
    """(count rows, gate rows, per-episode gate rows) of every rule on ctx.calib's episodes:
    one count row per rule and seed (recorded, retrieved, imagined, mean: executed right)."""
    split = ctx.calib.split
    actions = mirror_study.calib_actions(ctx)
    cals = {s: mirror_study.calibrate(m, ctx.calib, ctx.lib, ctx.options.chunk)
            for s, m in models.items()}  # fmt: skip
    baselines = mirror_study.joint_baselines(ctx)
    rows, gates, episodes = [], [], []
    for rule in rules:
        c = dataclasses.replace(ctx, executor=ctx.executor.with_hand(rule))
        base = hand_choice.count_row(ctx.executor, rule, baselines, actions)
        for seed, model in sorted(models.items()):
            gate, eps, _ = mirror_study.gate_unit(KIND, seed, model, c, cals[seed])
            rows.append(
                {
                    "split": split,
                    "hand_rule": str(rule),
                    "threshold": rule.threshold if not rule.is_default else "-",
                    "seed": seed,
                    "episodes": len(actions),
                    "recorded": base["recorded"],
                    "retrieved": gate["retrieved_joints_executed_right"],
                    "imagined": gate["executed_action_right"],
                    "mean": base["mean"],
                }
            )
            gates.append({"split": split} | gate)
            episodes += [{"split": split, "hand_rule": str(rule)} | e for e in eps]
    return rows, gates, episodes


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    config, workdir, data = mirror_setup.common("mirror_hand_rule", mirror_setup.TWIN_ONLY)
    if mirror_setup.hand_choice(config) is not None:
        raise ValueError(
            "--config.execution.hand=val: this command chooses the rule itself (for the seeds "
            "together); give 'reference'"
        )
    rules = candidate_rules(_THRESHOLDS.value)
    given = given_rule(_CHOSEN.value)
    if given is not None and given not in rules:
        rules.append(given)
    split = _CHOOSE_ON.value
    splits = sorted(config.collect.splits.keys())
    if split == "test" or split not in splits:
        raise ValueError(f"--choose_on must be a split other than test of {splits}, got {split!r}")
    steps = point_steps(mirror_gate_curve.STEPS.value)
    seeds = parse_seeds(config.seeds)
    seed_names = "-".join(str(s) for s in seeds)
    out = mirror_setup.results_dir(workdir, f"{NAME}_steps{steps}_seeds{seed_names}")
    with out:
        dataset = mirror_setup.training_dataset(config, workdir, data)
        models = {s: mirror_gate_curve.train_point(config, workdir, dataset, steps, KIND, s)
                  for s in seeds}  # fmt: skip
        run = mirror_setup.kind_config(config, KIND, dataset)
        specs = validate_config(run).model.specs
        options = mirror_setup.study_options(config)

        def context(name: str) -> mirror_study.Context:
            return mirror_study.make_context(
                dataset, specs, run.eval, run.data.train_split, (), options, calib_split=name
            )  # fmt: skip

        rows, gates, episodes = rule_rows(context(split), models, rules)
        print(out.write_table("choice", rows))
        own = hand_choice.choose(rows, rules)
        print(f"mirror_hand_rule: chosen on {split}: {own} ({CHOICE_RULE})")
        chosen = own if given is None else given
        if given is not None:
            print(f"mirror_hand_rule: read on test: {given} (given: --chosen)")
        print()
        # the test split is read only now, for the chosen rule and the default beside it
        on_test = [chosen] if chosen.is_default else [HandRule(), chosen]
        test, test_gates, test_episodes = rule_rows(context("test"), models, on_test)
        print(out.write_table("test", test))
        out.write_table(f"gate_{split}", gates)
        print(out.write_table("gate", test_gates))
        out.write_table("episodes", episodes + test_episodes)
        out.write_json(
            "info.json",
            {
                "experiment": "the executor's hand rule, chosen on validation episodes",
                "dataset": str(dataset.path),
                "steps": steps,
                "seeds": list(seeds),
                "chosen_on": split if given is None else "given (--chosen)",
                f"choice_on_{split}": own.to_dict() | {"stated": str(own)},
                "choice_rule": CHOICE_RULE,
                "candidates": [str(r) for r in rules],
                "chosen": chosen.to_dict() | {"stated": str(chosen)},
                "sources": {
                    "recorded": "the episodes' own recorded joint references",
                    "retrieved": "the joints of the training trajectory the image judge found "
                    "nearest to the prediction",
                    "imagined": "the model's imagined joints (the gate's executed criterion)",
                    "mean": "the training-mean prediction's joints",
                },
                "thresholds": execution.rules(chosen),
                "gate": mirror_gate.GATE_RULES,
            },
        )
    print(f"mirror_hand_rule: results in {out.final}")


if __name__ == "__main__":
    entry.run(main)
