"""Appendix A (fig:expgeneral): a blue and a bigger object, never seen in training.

Our robot itself acts in the novel scenes, so the truth is known: each model observes ONE image
just before contact (w_image = 1, w_joint = 0) and imagines the whole trajectory. Reported per
variant, model and seed:
- errors against the truth (image MSE per pixel value in [0, 1] units, joint MSE in rad^2),
  beside the same errors on the default scene's test split;
- the judge's action and angle (execution.py: from the images, and from the executed joints)
  against the true ones: action right, and the angle error of a right action.

Outputs: runs.csv/.md (one row per episode, model and seed), summary.csv/.md (mean ± std over
seeds), fig_expgeneral.png, info.json.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from dmbn_jax.analysis.eval_sets import IMAGE_ONLY, EvalSet, plus_minus, trajectory_errors
from dmbn_jax.analysis.metrics import mean_and_spread
from dmbn_jax.analysis.models import Model
from dmbn_jax.analysis.results import ResultsDir
from dmbn_jax.data import Dataset
from dmbn_jax.mirror import execution
from dmbn_jax.mirror.figures import scenario_figure
from dmbn_jax.mirror.scenarios import Observation, Scenario
from dmbn_jax.mirror.study import (
    LABELS,
    Options,
    calibrate,
    calibration_set,
    judge_model,
    library,
    mean_distances,
    observation_data,
)
from envs.collect import episode_plan

NAME = "generalization"
DEFAULT = "default (test split)"


def generalization_scenarios(variants: Sequence[str], episodes: int, seed: int) -> list[Scenario]:
    """Our robot's pushes and grasps in each variant, angles drawn as envs.collect draws a
    collection's (seed, i)."""
    plan = episode_plan(seed, episodes, ("push", "grasp"))
    out = []
    for variant in variants:
        for i, (a, t) in enumerate(zip(plan.actions, plan.thetas, strict=True)):
            out.append(
                Scenario(
                    name=f"{variant}_{i}_{a}",
                    variant=variant,
                    agent="self",
                    action=a,
                    theta=float(t),
                    figure="fig:expgeneral" if i < 2 else "",
                    row=len(out) + 1,
                )
            )
    return out


def _eval_set(observations: Sequence[Observation], size: int, split: str) -> EvalSet:
    data = observation_data(observations, size)
    cond = np.array([o.cond for o in observations], np.int32)
    actions = tuple(o.scenario.action for o in observations)
    return EvalSet(data, cond, actions, np.arange(len(observations)), split)


def _error_rows(model: Model, ev: EvalSet, kind: str, seed: int, variant: str, chunk: int):
    err = trajectory_errors(model, ev, IMAGE_ONLY, chunk)
    rows = []
    for key in sorted(k for k in err.steps if k.endswith("/mse")):
        values = err.per_episode(key)
        rows.append(
            {"variant": variant, "model": LABELS[kind], "seed": seed, "metric": key,
             "value": float(values.mean()), "episodes": int(values.size)}
        )  # fmt: skip
    return rows


def run(
    models: Mapping[str, Mapping[int, Model]],
    dataset: Dataset,
    observations: Sequence[Observation],
    options: Options,
    out: ResultsDir,
) -> str:
    """Judge and measure every novel-scene episode with every model and seed; returns the
    summary Markdown."""
    if "image_joint" not in models:
        raise ValueError("the generalization study needs the image + joint model")
    first = next(iter(models["image_joint"].values()))
    size = first.specs["image"].shape[0]
    lib = library(dataset, first.specs, first.config.data.train_split)
    calib = calibration_set(dataset, first)
    executor = execution.Executor(size, options.physics, options.hand)
    split = first.config.data.train_split
    lengths = [len(o.images) for o in observations]
    mean_d = mean_distances(dataset, first.specs, split, lib, lengths)
    variants = list(dict.fromkeys(o.scenario.variant for o in observations))
    sets = {
        v: _eval_set([o for o in observations if o.scenario.variant == v], size, v)
        for v in variants
    }
    errors, runs, kept = [], [], []
    for kind, seeds in models.items():
        fig_seed = options.figure_seed if options.figure_seed is not None else min(seeds)
        for seed, model in sorted(seeds.items()):
            errors += _error_rows(model, calib, kind, seed, DEFAULT, options.chunk)
            for v, ev in sets.items():
                errors += _error_rows(model, ev, kind, seed, v, options.chunk)
            threshold = calibrate(model, calib, lib, options.chunk).threshold
            judged = judge_model(
                kind, seed, model, observations, lib, threshold, mean_d, executor, options,
                seed == fig_seed,
            )  # fmt: skip
            kept += [j for j in judged if j.images is not None]
            runs += [_judge_row(j) for j in judged]
    summary = summarize(errors, runs)
    out.write_table("errors", errors)
    out.write_table("runs", runs)
    md = out.write_table("summary", summary)
    rows = []
    for s in sorted({j.obs.scenario for j in kept if j.obs.scenario.figure}, key=lambda s: s.row):
        rows.append((s, {j.kind: j for j in kept if j.obs.scenario == s}))
    if rows:
        fig = scenario_figure("fig:expgeneral", rows, executor, options.num_frames)
        out.save_figure(fig, "fig_expgeneral")
    out.write_json(
        "info.json",
        {
            "experiment": "appendix A: novel object colour and size, our robot acting",
            "dataset": str(dataset.path),
            "variants": variants,
            "episodes": {v: ev.num_episodes for v, ev in sets.items()},
            "default": f"{calib.split} split of the training data, {calib.num_episodes} episodes",
            "conditioning": "one image just before contact (w_image = 1, w_joint = 0)",
            "thresholds": execution.rules(executor.hand),
        },
    )
    return md


def _judge_row(j) -> dict:
    truth = execution.Response(execution.repertoire_action(j.obs.scenario.action), j.obs.theta)
    row = {
        "variant": j.obs.scenario.variant,
        "model": LABELS[j.kind],
        "seed": j.seed,
        "episode": j.obs.scenario.name,
        "true": str(truth),
        "images": str(j.image_response),
        "disturbed": j.disturbed,
        "images_action_ok": j.image_response.action == truth.action,
        "images_angle_error_deg": _angle_error(j.image_response, truth),
    }
    if j.executed is not None:
        r = j.executed.response
        row["executed"] = str(r or "none")
        row["executed_action_ok"] = r is not None and r.action == truth.action
        row["executed_angle_error_deg"] = _angle_error(r, truth)
    return row


def _angle_error(r: execution.Response | None, truth: execution.Response) -> float:
    if r is None or r.action != truth.action:
        return math.nan
    return math.degrees(float(execution.angle_between(r.theta, truth.theta)))


def summarize(errors: Sequence[dict], runs: Sequence[dict]) -> list[dict]:
    """Per variant and model: image / joint MSE (mean ± std over seeds), the judges' action
    accuracy and median angle error (over episodes and seeds), disturbed predictions."""
    out = []
    variants = list(dict.fromkeys(r["variant"] for r in errors))
    for v in variants:
        for model in dict.fromkeys(r["model"] for r in errors):
            row = {"variant": v, "model": model}
            for metric in ("image/mse", "joint/mse"):
                vals = [
                    r["value"]
                    for r in errors
                    if (r["variant"], r["model"], r["metric"]) == (v, model, metric)
                ]
                if vals:
                    row[metric.replace("/", "_")] = plus_minus(*mean_and_spread(vals))
            sel = [r for r in runs if r["variant"] == v and r["model"] == model]
            for judge in ("images", "executed"):
                if sel and f"{judge}_action_ok" in sel[0]:
                    ok = [bool(r[f"{judge}_action_ok"]) for r in sel]
                    errs = [r[f"{judge}_angle_error_deg"] for r in sel]
                    errs = [e for e in errs if not math.isnan(e)]
                    row[f"{judge}: action right"] = f"{sum(ok)}/{len(ok)}"
                    row[f"{judge}: median angle error (deg)"] = (
                        float(np.median(errs)) if errs else math.nan
                    )
            if sel:
                row["disturbed"] = f"{sum(bool(r['disturbed']) for r in sel)}/{len(sel)}"
            out.append(row)
    return out
