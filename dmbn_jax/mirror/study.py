"""Paper 5.5 and 5.7 (Table 1), and executed imitation: every scenario x model x seed judged.

For each model (image + joint, image only) and seed, the model observes ONE image of the other
agent, just before it interacts with the object (w_image = 1, w_joint = 0), and imagines the
whole trajectory for itself. The judge (dmbn_jax/mirror/execution.py) reads the imagined action
from the images (nearest training trajectory; disturbed above the model's own test-prediction
percentile) and, for the image + joint model, by executing the imagined joints on our robot.
Every egocentric response is then checked as an imitation: does executing it do to the object
what the observed agent did, seen from the actor's own frame?

Outputs (``ResultsDir``), named by the paper's LaTeX labels where it has them: tab_my-table
(Table 1, the paper's counts beside ours), judgements (one row per prediction), summary
(verdict counts per scenario, model and judge), imitation (success rate per model and
scenario), calibration (every model's and seed's disturbed threshold and how well the judge
recognises its predictions of its own test episodes), fig_<label> figures (observation,
imagined frames and joints, executed result) and info.json. The training-mean baseline (the
same imagined trajectory whatever is seen) is judged beside the models.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence

import numpy as np

from dmbn_jax.analysis.eval_sets import IMAGE_ONLY, EvalSet, load_eval_set
from dmbn_jax.analysis.models import Model, predict_trajectories
from dmbn_jax.analysis.results import ResultsDir
from dmbn_jax.data import Dataset, normalised_time
from dmbn_jax.mirror import execution
from dmbn_jax.mirror.execution import Executed, Executor, Library, Response
from dmbn_jax.mirror.figures import scenario_figure
from dmbn_jax.mirror.scenarios import Observation
from dmbn_jax.training.input_pipeline import downsample_images, load_trajectories
from dmbn_jax.training.types import TrajectoryData

NAME = "mirror"
KINDS = ("image_joint", "image_only", "mean")
LABELS = {
    "image_joint": "image + joint",
    "image_only": "image only",
    "mean": "training mean (baseline)",
}
JUDGES = {"images": "images", "joints": "executed joints"}
TABLE1 = "tab_my-table"  # files named by the paper's LaTeX labels (tab:my-table, fig:...)
CALIBRATION_STEPS = 5  # test episodes are conditioned at their step before contact and 4 earlier
PAPER_TABLE1 = {  # Table 1 (tab:my-table): (success, fail) over 10 training sessions
    ("image_joint", "case 1"): (10, 0),
    ("image_joint", "case 2"): (10, 0),
    ("image_only", "case 1"): (6, 4),
    ("image_only", "case 2"): (4, 6),
}


@dataclasses.dataclass(frozen=True)
class Options:
    """figure_seed: the seed whose predictions the figures show (None: the first);
    num_frames: frames per strip in the figures; physics: of the executions ('c' | 'mjx');
    chunk: observations per prediction call."""

    figure_seed: int | None = None
    num_frames: int = 6
    physics: str = "c"
    chunk: int = 16

    def __post_init__(self):
        if self.num_frames < 2 or self.chunk < 1:
            raise ValueError("num_frames must be >= 2 and chunk >= 1")
        if self.physics not in ("c", "mjx"):
            raise ValueError(f"physics must be 'c' or 'mjx', got {self.physics!r}")


@dataclasses.dataclass(frozen=True)
class Judged:
    """One imagined trajectory and its judgement (see execution.py). images / joints: the
    prediction (kept for figures only, else None); nearest: library position; executed: None for
    a model without joints."""

    kind: str
    seed: int
    obs: Observation
    nearest: int
    distance: float
    threshold: float
    image_response: Response
    image_verdict: str
    executed: Executed | None
    joint_verdict: str
    imitation: bool | None
    images: np.ndarray | None = None
    joints: np.ndarray | None = None

    @property
    def disturbed(self) -> bool:
        return self.distance > self.threshold


# ----------------------------------------------------------------------------- inputs


def library(dataset: Dataset, specs, split: str = "train") -> Library:
    """The training trajectories at the model's image size (`Library`)."""
    data, _ = load_trajectories(dataset, split, {"image": specs["image"]})
    idx = np.asarray(dataset.split_indices(split))
    return Library(
        images=np.asarray(data.arrays["image"]),
        lengths=np.asarray(data.lengths),
        actions=tuple(dataset.actions[int(i)] for i in idx),
        thetas=np.asarray(dataset.thetas, np.float64)[idx],
        indices=idx.astype(np.int64),
    )


def observation_data(observations: Sequence[Observation], image_size: int) -> TrajectoryData:
    """The observed episodes as padded model inputs (images block-averaged to image_size)."""
    lengths = np.array([len(o.images) for o in observations], np.int32)
    tmax = int(lengths.max())

    def pad(x):
        out = np.zeros((tmax, *x.shape[1:]), x.dtype)
        out[: len(x)] = x
        return out

    size = observations[0].images.shape[1]
    if size % image_size:
        raise ValueError(f"observed frames of {size} px cannot be resized to {image_size} px")
    images = np.stack([pad(downsample_images(o.images, size // image_size)) for o in observations])
    joint = np.stack([pad(o.joint) for o in observations])
    t = np.stack([pad(normalised_time(n)) for n in lengths])
    return TrajectoryData(arrays={"image": images, "joint": joint}, t=t, lengths=lengths)


def hold_last(x: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """x [N, T, ...] with every step at or past lengths[n] replaced by step lengths[n] - 1 (as a
    rollout holds its last state), so padded steps neither show nor execute anything."""
    steps = np.minimum(np.arange(x.shape[1])[None], np.asarray(lengths)[:, None] - 1)
    return np.take_along_axis(x, steps.reshape(*steps.shape, *([1] * (x.ndim - 2))), axis=1)


def predict(
    model: Model, data: TrajectoryData, cond: np.ndarray, chunk: int
) -> dict[str, np.ndarray]:
    """Whole trajectories imagined from the image at step cond [N] alone (w_joint = 0), in
    chunks of `chunk` episodes (the last padded); steps past an episode's length hold its last
    predicted step (`hold_last`)."""
    n = len(cond)
    size = min(chunk, n)
    parts: dict[str, list] = {}
    for start in range(0, n, size):
        idx = np.minimum(np.arange(start, start + size), n - 1)
        part = TrajectoryData(
            arrays={k: np.asarray(v)[idx] for k, v in data.arrays.items() if k in model.specs},
            t=np.asarray(data.t)[idx],
            lengths=np.asarray(data.lengths)[idx],
        )
        out = predict_trajectories(model, part, np.asarray(cond)[idx], IMAGE_ONLY)
        for k, v in out.items():
            parts.setdefault(k, []).append(v[: min(size, n - start)])
    lengths = np.asarray(data.lengths)
    return {k: hold_last(np.concatenate(v), lengths) for k, v in parts.items()}


def calibration_set(dataset: Dataset, model: Model, split: str = "test") -> EvalSet:
    """The test episodes with their steps before contact (the image + joint model's rule, so
    both models are calibrated on the same steps)."""
    return load_eval_set(dataset, split, model.specs, model.config.eval)


@dataclasses.dataclass(frozen=True)
class Calibration:
    """A model's predictions of its own test episodes: distances [N * CALIBRATION_STEPS] to
    their nearest training trajectories (the disturbed threshold's sample) and, for the
    predictions from the step before contact, the nearest trajectories' positions [N]."""

    distances: np.ndarray
    nearest: np.ndarray

    @property
    def threshold(self) -> float:
        return execution.disturbed_threshold(self.distances)


def calibrate(model: Model, calib: EvalSet, lib: Library, chunk: int) -> Calibration:
    """The model's predictions of the calibration episodes, each conditioned on its image at
    the step before contact and at the CALIBRATION_STEPS - 1 steps before it."""
    out, first = [], None
    for back in range(CALIBRATION_STEPS):
        cond = np.maximum(calib.cond - back, 0)
        images = predict(model, calib.data, cond, chunk)["image"]
        near, dist = execution.nearest(images, lib, calib.data.lengths)
        first = near if first is None else first
        out.append(dist)
    return Calibration(np.concatenate(out), first)


def own_actions_recognised(
    cal: Calibration, calib: EvalSet, dataset: Dataset, lib: Library
) -> tuple[int, int]:
    """(right action, right action and angle within ANGLE_TOLERANCE) of the image judge on the
    model's predictions of its own test episodes (from the step before contact)."""
    action = angle = 0
    for i, e in enumerate(calib.indices):
        r = lib.response(int(cal.nearest[i]))
        if r.action == dataset.actions[int(e)]:
            action += 1
            diff = execution.angle_between(r.theta, float(dataset.thetas[int(e)]))
            angle += int(diff <= execution.ANGLE_TOLERANCE)
    return action, angle


# ----------------------------------------------------------------------------- judging


def judge_model(
    kind: str,
    seed: int,
    model: Model,
    observations: Sequence[Observation],
    lib: Library,
    threshold: float,
    executor: Executor,
    options: Options,
    keep: bool = False,
) -> list[Judged]:
    """Judge every observation's prediction by one model (see module doc); keep: the
    predictions stay in the results (for figures)."""
    size = model.specs["image"].shape[0]
    data = observation_data(observations, size)
    cond = np.array([o.cond for o in observations])
    pred = predict(model, data, cond, options.chunk)
    return judge_predictions(kind, seed, observations, pred, lib, threshold, executor, keep)


def judge_predictions(
    kind: str,
    seed: int,
    observations: Sequence[Observation],
    pred: Mapping[str, np.ndarray],
    lib: Library,
    threshold: float,
    executor: Executor,
    keep: bool = False,
) -> list[Judged]:
    """Judge predictions: pred 'image' [N, T, H, W, 3] in [0, 1] and, when there, 'joint'
    [N, T, 7] (executed), one per observation."""
    lengths = np.array([len(o.images) for o in observations])
    near, dist = execution.nearest(pred["image"], lib, lengths)
    executed: list[Executed | None] = [None] * len(observations)
    if "joint" in pred:
        executed = executor.run(pred["joint"])
    out = []
    for i, o in enumerate(observations):
        response = lib.response(int(near[i]))
        disturbed = bool(dist[i] > threshold)
        image_verdict = execution.verdict(response, o.expected, disturbed)
        ex = executed[i]
        joint_verdict = "" if ex is None else execution.verdict(ex.response, o.expected)
        imitation = None
        if ex is not None and image_verdict == "egocentric":
            imitation = execution.imitation_success(ex, o.scenario.action, o.observed)
        out.append(
            Judged(
                kind=kind,
                seed=seed,
                obs=o,
                nearest=int(near[i]),
                distance=float(dist[i]),
                threshold=float(threshold),
                image_response=response,
                image_verdict=image_verdict,
                executed=ex,
                joint_verdict=joint_verdict,
                imitation=imitation,
                images=pred["image"][i] if keep else None,
                joints=pred["joint"][i] if keep and "joint" in pred else None,
            )
        )
    return out


def mean_prediction(dataset: Dataset, specs, split: str, lengths: Sequence[int]) -> dict:
    """The baseline that ignores what it sees: the training trajectories' mean image and joint
    values at each normalised time (the model's clock), for observations of lengths [n]:
    arrays [n, max(lengths), ...], each held past its length."""
    data, _ = load_trajectories(dataset, split, specs)
    train_lengths = np.asarray(data.lengths)
    lengths = np.asarray(lengths, np.int64)
    steps = int(lengths.max())
    out = {}
    for name in ("image", "joint"):
        x = np.asarray(data.arrays[name])
        scale = 255.0 if name == "image" else 1.0
        by_length = {
            int(n): execution.phase_frames(x, train_lengths, int(n)).mean(0, dtype=np.float32)
            / scale
            for n in np.unique(lengths)
        }
        arr = np.zeros((len(lengths), steps, *x.shape[2:]), np.float32)
        for i, n in enumerate(lengths):
            arr[i, :n] = by_length[int(n)]
        out[name] = hold_last(arr, lengths)
    return out


def _deg(angle: float) -> float:
    return math.degrees(float(execution.wrap(angle))) if not math.isnan(angle) else math.nan


def judgement_row(j: Judged, lib: Library) -> dict:
    o, ex = j.obs, j.executed
    row = {
        "model": LABELS[j.kind],
        "seed": j.seed,
        "scenario": o.scenario.name,
        "variant": o.scenario.variant,
        "action": o.scenario.action,
        "theta_deg": _deg(o.theta),
        "paper_angle": o.paper_angle,
        "case": o.scenario.case,
        "cond_step": o.cond,
        "egocentric": str(o.expected["egocentric"]),
        "effect_based": str(o.expected["effect-based"]),
        "nearest_episode": int(lib.indices[j.nearest]),
        "image_response": str(j.image_response),
        "distance": j.distance,
        "threshold": j.threshold,
        "disturbed": j.disturbed,
        "image_verdict": j.image_verdict,
        "executed_response": "" if ex is None else str(ex.response or "none"),
        "executed_travel_m": math.nan if ex is None else ex.effect["push_distance"],
        "executed_lift_m": math.nan if ex is None else ex.effect["lift_height"],
        "executed_direction_deg": math.nan if ex is None else _deg(ex.effect["direction"]),
        "executed_approach_deg": math.nan if ex is None else _deg(ex.approach),
        "joint_verdict": j.joint_verdict,
        "imitation": "" if j.imitation is None else j.imitation,
    }
    return row


def _count(items: Sequence[Judged], judge: str) -> dict[str, int]:
    key = "image_verdict" if judge == "images" else "joint_verdict"
    return {v: sum(getattr(j, key) == v for j in items) for v in execution.VERDICTS}


def summary_rows(judged: Sequence[Judged]) -> list[dict]:
    """Verdict counts per scenario, model, judge and angle set ('paper' angle, 'all' angles)."""
    rows = []
    scenarios = list(dict.fromkeys(j.obs.scenario.name for j in judged))
    for name in scenarios:
        for kind in KINDS:
            mine = [j for j in judged if j.kind == kind and j.obs.scenario.name == name]
            if not mine:
                continue
            paper = mine[0].obs.scenario.paper
            for judge in JUDGES:
                if judge == "joints" and mine[0].executed is None:
                    continue
                for angles in ("paper", "all"):
                    sel = [j for j in mine if j.obs.paper_angle or angles == "all"]
                    rows.append(
                        {
                            "scenario": name,
                            "model": LABELS[kind],
                            "judge": JUDGES[judge],
                            "angles": angles,
                            "predictions": len(sel),
                            **_count(sel, judge),
                            "paper": paper or "-",
                        }
                    )
    return rows


def table1_rows(judged: Sequence[Judged]) -> list[dict]:
    """Table 1: per model, judge and case, over the seeds at the paper's angle: success
    (egocentric), the other verdicts, fail (disturbed); the paper's success / fail beside."""
    rows = []
    cases = sorted({j.obs.scenario.case for j in judged if j.obs.scenario.case})
    for kind in KINDS:
        for judge in JUDGES:
            for case in cases:
                sel = [
                    j
                    for j in judged
                    if j.kind == kind and j.obs.scenario.case == case and j.obs.paper_angle
                ]
                if not sel or (judge == "joints" and sel[0].executed is None):
                    continue
                c = _count(sel, judge)
                paper = PAPER_TABLE1.get((kind, case)) if judge == "images" else None
                rows.append(
                    {
                        "model": LABELS[kind],
                        "judge": JUDGES[judge],
                        "case": case,
                        "scenario": sel[0].obs.scenario.name,
                        "seeds": len(sel),
                        "success (egocentric)": c["egocentric"],
                        "effect-based": c["effect-based"],
                        "other": c["other"],
                        "fail (disturbed)": c["fail"],
                        "paper success": "-" if paper is None else paper[0],
                        "paper fail": "-" if paper is None else paper[1],
                    }
                )
    return rows


def imitation_rows(judged: Sequence[Judged]) -> list[dict]:
    """Executed imitation per model and scenario: of the egocentric responses (by the images),
    how many executed imitate the observed agent (execution.imitation_success)."""
    rows = []
    for kind in KINDS:
        scenarios = list(dict.fromkeys(j.obs.scenario.name for j in judged if j.kind == kind))
        for name in scenarios:
            mine = [j for j in judged if j.kind == kind and j.obs.scenario.name == name]
            ego = [j for j in mine if j.image_verdict == "egocentric"]
            has_joints = mine[0].executed is not None
            ok = sum(bool(j.imitation) for j in ego)
            rows.append(
                {
                    "model": LABELS[kind],
                    "scenario": name,
                    "predictions": len(mine),
                    "egocentric": len(ego),
                    "imitated": ok if has_joints else "-",
                    "rate": (ok / len(ego) if ego else math.nan) if has_joints else "-",
                    "note": "" if has_joints else "no joints predicted: nothing to execute",
                }
            )
    return rows


# ----------------------------------------------------------------------------- the study


def run(
    models: Mapping[str, Mapping[int, Model]],
    dataset: Dataset,
    observations: Sequence[Observation],
    options: Options,
    out: ResultsDir,
) -> str:
    """Judge every observation with every model and seed, write the tables and figures to
    ``out``; returns the Table 1 Markdown. models: kind ('image_joint' / 'image_only') ->
    seed -> Model; the image + joint model must be there (its conditioning rule calibrates
    both)."""
    if "image_joint" not in models:
        raise ValueError("the mirror study needs the image + joint model")
    unknown = sorted(set(models) - set(KINDS))
    if unknown:
        raise ValueError(f"unknown model kinds {unknown}; expected {KINDS}")
    first = next(iter(models["image_joint"].values()))
    sizes = {m.specs["image"].shape for ms in models.values() for m in ms.values()}
    if len(sizes) != 1:
        raise ValueError(f"the models differ in image size: {sorted(sizes)}")
    lib = library(dataset, first.specs, first.config.data.train_split)
    calib = calibration_set(dataset, first)
    executor = Executor(first.specs["image"].shape[0], options.physics)
    judged, calibration = [], []
    for kind, seeds in models.items():
        fig_seed = options.figure_seed if options.figure_seed is not None else min(seeds)
        for seed, model in sorted(seeds.items()):
            cal = calibrate(model, calib, lib, options.chunk)
            calibration.append(calibration_row(LABELS[kind], seed, cal, calib, dataset, lib))
            judged += judge_model(
                kind, seed, model, observations, lib, cal.threshold, executor, options,
                keep=seed == fig_seed,
            )  # fmt: skip
    judged += judge_baseline(dataset, first, observations, lib, executor)
    calibration.append(baseline_calibration(dataset, first, calib, lib))
    out.write_table("judgements", [judgement_row(j, lib) for j in judged])
    out.write_table("summary", summary_rows(judged))
    out.write_table("calibration", calibration)
    table1 = table1_rows(judged)
    md = out.write_table(TABLE1, table1) if table1 else "(no scenario is a Table 1 case)\n"
    out.write_table("imitation", imitation_rows(judged))
    for label, fig in figures(judged, executor, options).items():
        out.save_figure(fig, "fig_" + label.removeprefix("fig:"))
    out.write_json(
        "info.json",
        {
            "experiment": "5.5 / 5.7 mirror responses, Table 1, executed imitation",
            "dataset": str(dataset.path),
            "training_trajectories": int(lib.images.shape[0]),
            "calibration": f"{calib.split} split, {calib.num_episodes} episodes x "
            f"{CALIBRATION_STEPS} conditioning steps",
            "thresholds": execution.THRESHOLDS,
            "models": {
                LABELS[k]: {str(s): str(m.workdir) for s, m in v.items()} for k, v in models.items()
            },
            "physics": options.physics,
        },
    )
    return md


def judge_baseline(dataset, model, observations, lib, executor) -> list[Judged]:
    """The training-mean baseline judged like a model. Its prediction is the same whatever it
    sees, so its test distances have no spread to calibrate with: it is never 'disturbed'."""
    lengths = [len(o.images) for o in observations]
    pred = mean_prediction(dataset, model.specs, model.config.data.train_split, lengths)
    return judge_predictions("mean", 0, observations, pred, lib, math.inf, executor)


def calibration_row(
    label: str, seed, cal: Calibration, calib: EvalSet, dataset, lib, threshold: float | None = None
) -> dict:
    """One row of the calibration table (threshold: the model's, default cal.threshold)."""
    action_ok, angle_ok = own_actions_recognised(cal, calib, dataset, lib)
    return {
        "model": label,
        "seed": seed,
        "test_predictions": cal.distances.size,
        "median_distance": float(np.median(cal.distances)),
        "max_distance": float(cal.distances.max()),
        "threshold": cal.threshold if threshold is None else threshold,
        "own_test_episodes": calib.num_episodes,
        "own_action_right": action_ok,
        "own_action_and_angle_right": angle_ok,
    }


def baseline_calibration(dataset, model, calib: EvalSet, lib: Library) -> dict:
    """The calibration row of the training-mean baseline: what the image judge makes of a
    prediction that ignores its input (the chance level of own_action_right)."""
    lengths = np.asarray(calib.data.lengths)
    pred = mean_prediction(dataset, model.specs, model.config.data.train_split, lengths)
    near, dist = execution.nearest(pred["image"], lib, lengths)
    cal = Calibration(dist, near)
    return calibration_row(LABELS["mean"], "-", cal, calib, dataset, lib, threshold=math.inf)


def figures(judged: Sequence[Judged], executor: Executor, options: Options) -> dict:
    """One figure per paper label (scenario.figure), rows in scenario.row order, from the kept
    predictions at the paper's angle."""
    kept = [j for j in judged if j.images is not None and j.obs.paper_angle]
    labels = sorted({j.obs.scenario.figure for j in kept if j.obs.scenario.figure})
    out = {}
    for label in labels:
        scen = sorted(
            {j.obs.scenario for j in kept if j.obs.scenario.figure == label}, key=lambda s: s.row
        )
        rows = []
        for s in scen:
            by_kind = {j.kind: j for j in kept if j.obs.scenario == s}
            rows.append((s, by_kind))
        out[label] = scenario_figure(label, rows, executor, options.num_frames)
    return out
