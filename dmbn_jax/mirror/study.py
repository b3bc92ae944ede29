"""Paper 5.5 and 5.7 (Table 1), and executed imitation: every scenario x model x seed judged.

For each model (image + joint, image only) and seed, the model first passes the gate
(gate.py: it imagines its OWN test episodes right) or its answers count as "not
answerable". It observes ONE image of the other agent, just before it interacts with the object
(w_image = 1, w_joint = 0), and imagines the whole trajectory for itself. The judge
(dmbn_jax/mirror/execution.py) reads the imagined action from the images (nearest training
trajectory; disturbed or uninformative against the training-mean prediction) and, for the
image + joint model, by executing the imagined joints on our robot.
Every egocentric response is then checked as an imitation: does executing it do to the object
what the observed agent did, seen from the actor's own frame?

Outputs (``ResultsDir``), named by the paper's LaTeX labels where it has them: tab_my-table
(Table 1 over the seeds that passed the gate, chance rates and binomial p-values beside, the
paper's counts beside), judgements (one row per prediction), summary (verdict counts per
scenario, model and judge), imitation (success rate per model and scenario), calibration
(every model's and seed's disturbed threshold and distances on its own test episodes), gate
(per model and seed), chance (per scenario), fig_<label> figures (observation, imagined frames
and joints, executed result) and info.json. The training-mean baseline (the same imagined
trajectory whatever is seen) is judged beside the models.

The study is made of units, one per model kind and seed (`judge_unit`, plus `baseline_unit`),
each reduced to JSON-able rows; `compose` makes every table from any list of units, so the
study in one process (`run`) and the study in shards (mirror/shards.py) write the same tables.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence

import numpy as np

from dmbn_jax.analysis.comparison import split_mse
from dmbn_jax.analysis.eval_sets import IMAGE_ONLY, EvalSet, load_eval_set
from dmbn_jax.analysis.models import Model, predict_trajectories
from dmbn_jax.analysis.results import ResultsDir
from dmbn_jax.data import Dataset, normalised_time
from dmbn_jax.mirror import chance as mirror_chance
from dmbn_jax.mirror import execution, hand_choice
from dmbn_jax.mirror import gate as mirror_gate
from dmbn_jax.mirror.execution import Executed, Executor, HandRule, Library, Response
from dmbn_jax.mirror.figures import scenario_figure
from dmbn_jax.mirror.labels import Labels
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
    hand: how the executions command the hand (execution.HandRule); hand_choice: if given, each
    model with joints has its rule chosen on its own val episodes instead (hand_choice.py;
    `hand` stays the training-mean baseline's); chunk: observations per prediction call."""

    figure_seed: int | None = None
    num_frames: int = 6
    physics: str = "c"
    hand: HandRule = HandRule()
    chunk: int = 16
    hand_choice: hand_choice.HandChoice | None = None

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
    mean_distance: float
    image_response: Response
    image_verdict: str
    executed: Executed | None
    joint_verdict: str
    imitation: bool | None
    images: np.ndarray | None = None
    joints: np.ndarray | None = None

    @property
    def disturbed(self) -> bool:
        return bool(self.distance > execution.disturbed_limit(self.threshold, self.mean_distance))

    @property
    def informative(self) -> bool:
        return bool(execution.informative(self.distance, self.mean_distance))


# ----------------------------------------------------------------------------- inputs


def library(
    dataset: Dataset,
    specs,
    split: str = "train",
    labels: Labels | None = None,
    data: TrajectoryData | None = None,
) -> Library:
    """The training trajectories at the model's image size (`Library`), labelled by `labels`
    (default: the dataset's own); an episode without an angle (labels.unlabelled) is left out,
    as the judge cannot name its response. data: the split's trajectories, if already loaded."""
    labels = Labels.of(dataset) if labels is None else labels
    if data is None:
        data, _ = load_trajectories(dataset, split, {"image": specs["image"]})
    idx = np.asarray(dataset.split_indices(split), np.int64)
    keep = np.isfinite(labels.thetas[idx])
    if not keep.any():
        raise ValueError(f"no {split} episode of {dataset.path} has an angle: no library")
    images = np.asarray(data.arrays["image"])
    return Library(
        images=images if keep.all() else images[keep],
        lengths=np.asarray(data.lengths)[keep],
        actions=tuple(labels.actions[int(i)] for i in idx[keep]),
        thetas=labels.thetas[idx[keep]],
        indices=idx[keep],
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
    model: Model,
    data: TrajectoryData,
    cond: np.ndarray,
    chunk: int,
    cond_t: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Whole trajectories imagined from the image at step cond [N] alone (w_joint = 0), in
    chunks of `chunk` episodes (the last padded); steps past an episode's length hold its last
    predicted step (`hold_last`). cond_t [N]: the times the model is told the images were seen
    at (default: their own, data.t at cond); the times it imagines at stay data.t."""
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
        times = None if cond_t is None else np.asarray(cond_t, np.float32)[idx]
        out = predict_trajectories(model, part, np.asarray(cond)[idx], IMAGE_ONLY, times)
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
    their nearest training trajectories (the disturbed threshold's sample; the first N: from the
    step before contact) and, for the predictions from the step before contact, the nearest
    trajectories' positions [N] and the imagined joints [N, T, 7] (None without joints)."""

    distances: np.ndarray
    nearest: np.ndarray
    joints: np.ndarray | None = None

    @property
    def threshold(self) -> float:
        return execution.disturbed_threshold(self.distances)


def calibrate(model: Model, calib: EvalSet, lib: Library, chunk: int) -> Calibration:
    """The model's predictions of the calibration episodes, each conditioned on its image at
    the step before contact and at the CALIBRATION_STEPS - 1 steps before it."""
    out, first, joints = [], None, None
    for back in range(CALIBRATION_STEPS):
        cond = np.maximum(calib.cond - back, 0)
        pred = predict(model, calib.data, cond, chunk)
        near, dist = execution.nearest(pred["image"], lib, calib.data.lengths)
        if first is None:
            first, joints = near, pred.get("joint")
        out.append(dist)
    return Calibration(np.concatenate(out), first, joints)


def own_actions_recognised(
    cal: Calibration, calib: EvalSet, labels: Labels, lib: Library
) -> tuple[int, int]:
    """(right action, right action and angle within ANGLE_TOLERANCE) of the image judge on the
    model's predictions of its own test episodes (from the step before contact)."""
    action = angle = 0
    for i, e in enumerate(calib.indices):
        r = lib.response(int(cal.nearest[i]))
        if r.action == labels.actions[int(e)]:
            action += 1
            diff = execution.angle_between(r.theta, float(labels.thetas[int(e)]))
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
    mean_distances: np.ndarray,
    executor: Executor,
    options: Options,
    keep: bool = False,
) -> list[Judged]:
    """Judge every observation's prediction by one model (see module doc); keep: the
    predictions stay in the results (for figures)."""
    size = model.specs["image"].shape[0]
    data = observation_data(observations, size)
    cond = np.array([o.cond for o in observations])
    cond_t = np.array([o.cond_time for o in observations], np.float32)
    pred = predict(model, data, cond, options.chunk, cond_t)
    return judge_predictions(
        kind, seed, observations, pred, lib, threshold, mean_distances, executor, keep
    )


def judge_predictions(
    kind: str,
    seed: int,
    observations: Sequence[Observation],
    pred: Mapping[str, np.ndarray],
    lib: Library,
    threshold: float,
    mean_distances: np.ndarray,
    executor: Executor,
    keep: bool = False,
) -> list[Judged]:
    """Judge predictions: pred 'image' [N, T, H, W, 3] in [0, 1] and, when there, 'joint'
    [N, T, 7] (executed), one per observation; threshold: the model's own disturbed threshold
    (inf: none); mean_distances [N]: the training-mean prediction's nearest distances for the
    same observations. The executed joints of a prediction that is disturbed or uninformative
    by its images get the same verdict (one imagined trajectory, one verdict of its content)."""
    lengths = np.array([len(o.images) for o in observations])
    near, dist = execution.nearest(pred["image"], lib, lengths)
    executed: list[Executed | None] = [None] * len(observations)
    if "joint" in pred:
        executed = executor.run(pred["joint"])
    out = []
    for i, o in enumerate(observations):
        response = lib.response(int(near[i]))
        m = float(mean_distances[i])
        image_verdict = execution.image_verdict(response, o.expected, float(dist[i]), threshold, m)
        ex = executed[i]
        joint_verdict = ""
        if ex is not None:
            joint_verdict = (
                image_verdict
                if image_verdict in ("fail", "uninformative")
                else execution.verdict(ex.response, o.expected)
            )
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
                mean_distance=m,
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


def mean_prediction(
    dataset: Dataset,
    specs,
    split: str,
    lengths: Sequence[int],
    data: TrajectoryData | None = None,
) -> dict:
    """The baseline that ignores what it sees: the training trajectories' mean image and joint
    values at each normalised time (the model's clock), for observations of lengths [n]:
    arrays [n, max(lengths), ...], each held past its length. data: the split's trajectories
    (image and joint), if already loaded."""
    if data is None:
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


def mean_distances(
    dataset: Dataset, specs, split: str, lib: Library, lengths, data: TrajectoryData | None = None
) -> np.ndarray:
    """The training-mean prediction's nearest-trajectory distance [n] for observations of
    lengths [n] (what the uninformative and disturbed rules compare with); data: as
    `mean_prediction`'s."""
    lengths = np.asarray(lengths, np.int64)
    pred = mean_prediction(dataset, specs, split, lengths, data)
    return execution.nearest(pred["image"], lib, lengths)[1]


def _deg(angle: float) -> float:
    return math.degrees(float(execution.wrap(angle))) if not math.isnan(angle) else math.nan


def judgement_row(j: Judged, lib: Library, gate: str, chance: Mapping[str, float]) -> dict:
    """One prediction's row (JSON-able): gate: its model's and seed's gate status
    (mirror_gate); chance: the verdicts' chance rates for its observation (mirror_chance)."""
    o, ex = j.obs, j.executed
    row = {
        "kind": j.kind,
        "model": LABELS[j.kind],
        "seed": j.seed,
        "gate": gate,
        "scenario": o.scenario.name,
        "variant": o.scenario.variant,
        "action": o.scenario.action,
        "theta_deg": _deg(o.theta),
        "paper_angle": o.paper_angle,
        "case": o.scenario.case,
        "paper": o.scenario.paper,
        "cond_step": o.cond,
        "cond_time": o.cond_time,
        "control_of": o.scenario.control_of,
        "egocentric": str(o.expected["egocentric"]),
        "effect_based": str(o.expected["effect-based"]),
        "chance_egocentric": chance["egocentric"],
        "chance_effect_based": chance["effect-based"],
        "nearest_episode": int(lib.indices[j.nearest]),
        "image_response": str(j.image_response),
        "image_action": j.image_response.action,
        "image_deg": _deg(j.image_response.theta),
        "distance": j.distance,
        "threshold": j.threshold,
        "mean_distance": j.mean_distance,
        "disturbed": j.disturbed,
        "informative": j.informative,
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


def _count(rows: Sequence[Mapping], judge: str) -> dict[str, int]:
    key = "image_verdict" if judge == "images" else "joint_verdict"
    return {v: sum(r[key] == v for r in rows) for v in execution.VERDICTS}


def _answerable(rows: Sequence[Mapping]) -> list[Mapping]:
    """The rows of seeds that did not fail the gate (the baseline is not gated)."""
    return [r for r in rows if r["gate"] != mirror_gate.FAILED]


def _has_joints(rows: Sequence[Mapping]) -> bool:
    return bool(rows) and rows[0]["executed_response"] != ""


def summary_rows(rows: Sequence[Mapping]) -> list[dict]:
    """Verdict counts per scenario, model, judge and angle set ('paper' angle, 'all' angles),
    over the predictions of seeds that passed the gate; those of the others are counted as
    not answerable."""
    out = []
    for name in dict.fromkeys(r["scenario"] for r in rows):
        for kind in KINDS:
            mine = [r for r in rows if r["kind"] == kind and r["scenario"] == name]
            if not mine:
                continue
            for judge in JUDGES:
                if judge == "joints" and not _has_joints(mine):
                    continue
                for angles in ("paper", "all"):
                    sel = [r for r in mine if r["paper_angle"] or angles == "all"]
                    ok = _answerable(sel)
                    out.append(
                        {
                            "scenario": name,
                            "model": LABELS[kind],
                            "judge": JUDGES[judge],
                            "angles": angles,
                            "predictions": len(sel),
                            "not answerable": len(sel) - len(ok),
                            **_count(ok, judge),
                            "paper": mine[0]["paper"] or "-",
                        }
                    )
    return out


def failed_gate_rows(rows: Sequence[Mapping]) -> list[dict]:
    """A diagnostic, never an answer: verdict counts per scenario, model and judge (all
    angles) over the predictions of the seeds that FAILED the gate, i.e. what a model that does
    not know its own actions makes of the scenes (which Table 1 counts as not answerable)."""
    out = []
    failed = [r for r in rows if r["gate"] == mirror_gate.FAILED]
    for name in dict.fromkeys(r["scenario"] for r in failed):
        for kind in KINDS:
            mine = [r for r in failed if r["kind"] == kind and r["scenario"] == name]
            for judge in JUDGES:
                if not mine or (judge == "joints" and not _has_joints(mine)):
                    continue
                out.append(
                    {
                        "scenario": name,
                        "model": LABELS[kind],
                        "judge": JUDGES[judge],
                        "seeds": len({r["seed"] for r in mine}),
                        "predictions": len(mine),
                        **_count(mine, judge),
                        "image responses": _responses(mine) if judge == "images" else "-",
                        "note": "diagnostic: the gate failed, not an answer",
                    }
                )
    return out


def _p(count: int, n: int, rate: float) -> float:
    return mirror_chance.binomial_tail(count, n, rate) if n else math.nan


def table1_rows(rows: Sequence[Mapping]) -> list[dict]:
    """Table 1: per model, judge and case, over the seeds at the paper's angle. Seeds that failed
    the gate are 'not answerable'; over the others: success (egocentric), effect-based, other,
    uninformative, fail (disturbed), each of the first two with its chance rate
    (mirror_chance) and one-sided binomial p-value; the paper's success / fail beside."""
    out = []
    cases = sorted({r["case"] for r in rows if r["case"]})
    for kind in KINDS:
        for judge in JUDGES:
            for case in cases:
                sel = [r for r in rows if r["kind"] == kind and r["case"] == case]
                sel = [r for r in sel if r["paper_angle"]]
                if not sel or (judge == "joints" and not _has_joints(sel)):
                    continue
                ok = _answerable(sel)
                c, n = _count(ok, judge), len(ok)
                ego, eff = float(sel[0]["chance_egocentric"]), float(sel[0]["chance_effect_based"])
                paper = PAPER_TABLE1.get((kind, case)) if judge == "images" else None
                answer = "not answerable" if not ok else f"{n} seeds passed the gate"
                if sel[0]["gate"] == mirror_gate.BASELINE:
                    answer = mirror_gate.BASELINE
                out.append(
                    {
                        "model": LABELS[kind],
                        "judge": JUDGES[judge],
                        "case": case,
                        "scenario": sel[0]["scenario"],
                        "seeds": len(sel),
                        "answer": answer,
                        "not answerable (gate failed)": len(sel) - n,
                        "success (egocentric)": c["egocentric"],
                        "effect-based": c["effect-based"],
                        "other": c["other"],
                        "uninformative": c["uninformative"],
                        "fail (disturbed)": c["fail"],
                        "chance egocentric": ego,
                        "p egocentric": _p(c["egocentric"], n, ego),
                        "chance effect-based": eff,
                        "p effect-based": _p(c["effect-based"], n, eff),
                        "paper success": "-" if paper is None else paper[0],
                        "paper fail": "-" if paper is None else paper[1],
                    }
                )
    return out


def imitation_rows(rows: Sequence[Mapping]) -> list[dict]:
    """Executed imitation per model and scenario: of the egocentric responses (by the images)
    of seeds that passed the gate, how many executed imitate the observed agent
    (execution.imitation_success)."""
    out = []
    for kind in KINDS:
        for name in dict.fromkeys(r["scenario"] for r in rows if r["kind"] == kind):
            mine = [r for r in rows if r["kind"] == kind and r["scenario"] == name]
            ok = _answerable(mine)
            ego = [r for r in ok if r["image_verdict"] == "egocentric"]
            has_joints = _has_joints(mine)
            done = sum(r["imitation"] is True for r in ego)
            out.append(
                {
                    "model": LABELS[kind],
                    "scenario": name,
                    "predictions": len(mine),
                    "not answerable": len(mine) - len(ok),
                    "egocentric": len(ego),
                    "imitated": done if has_joints else "-",
                    "rate": (done / len(ego) if ego else math.nan) if has_joints else "-",
                    "note": "" if has_joints else "no joints predicted: nothing to execute",
                }
            )
    return out


def _responses(rows: Sequence[Mapping]) -> str:
    """'push 180 deg x3, grasp 0 deg x1': the image responses of rows, most frequent first."""
    names = [r["image_response"] for r in rows]
    counts = sorted({n: names.count(n) for n in names}.items(), key=lambda kv: -kv[1])
    return ", ".join(f"{n} x{c}" for n, c in counts) or "-"


def _same(a: Mapping, b: Mapping) -> bool:
    """The same image response: action, and angle within ANGLE_TOLERANCE."""
    diff = float(
        execution.angle_between(math.radians(a["image_deg"]), math.radians(b["image_deg"]))
    )
    return a["image_action"] == b["image_action"] and diff <= execution.ANGLE_TOLERANCE


def controls_rows(rows: Sequence[Mapping], failed: bool = False) -> list[dict]:
    """Per control scenario (control_of set) and model, at the paper's angle, over the seeds that
    passed the gate (failed: only those that failed it, a diagnostic): its image responses
    beside those of the scenario it controls, and in how many seeds they are the same (a
    time-cue control whose responses stay the same follows the image; one whose responses
    change follows the time)."""
    out = []
    paper = [r for r in rows if r["paper_angle"]]
    if failed:
        paper = [r for r in paper if r["gate"] == mirror_gate.FAILED]
    for name in dict.fromkeys(r["scenario"] for r in paper if r["control_of"]):
        for kind in KINDS:
            mine = [r for r in paper if r["scenario"] == name and r["kind"] == kind]
            mine = mine if failed else _answerable(mine)
            base_name = next((r["control_of"] for r in mine), "")
            base = {r["seed"]: r for r in paper if r["scenario"] == base_name and r["kind"] == kind}
            pairs = [(r, base[r["seed"]]) for r in mine if r["seed"] in base]
            if not mine:
                continue
            out.append(
                {
                    "control": name,
                    "of": base_name,
                    "model": LABELS[kind],
                    "cond_time": float(mine[0]["cond_time"]),
                    "its cond_time": float(pairs[0][1]["cond_time"]) if pairs else math.nan,
                    "seeds": len(mine),
                    "responses": _responses(mine),
                    "its responses": _responses([b for _, b in pairs]),
                    "same response": sum(_same(a, b) for a, b in pairs),
                    "egocentric": sum(r["image_verdict"] == "egocentric" for r in mine),
                    "its egocentric": sum(b["image_verdict"] == "egocentric" for _, b in pairs),
                }
            )
    return out


def chance_rows(rows: Sequence[Mapping]) -> list[dict]:
    """Per scenario at the paper's angle: the rate at which a uniformly random repertoire
    response is judged egocentric / effect-based (mirror_chance.chance_rates)."""
    out, seen = [], set()
    for r in rows:
        if r["paper_angle"] and r["scenario"] not in seen:
            seen.add(r["scenario"])
            out.append(
                {
                    "scenario": r["scenario"],
                    "case": r["case"] or "-",
                    "egocentric response": r["egocentric"],
                    "effect-based response": r["effect_based"],
                    "chance egocentric": float(r["chance_egocentric"]),
                    "chance effect-based": float(r["chance_effect_based"]),
                }
            )
    return out


# ----------------------------------------------------------------------------- the study


@dataclasses.dataclass(frozen=True)
class Context:
    """What every unit of the study shares: the library, the calibration episodes, the
    executor, the observations, the training-mean prediction's nearest distances for the
    observations [O] and the calibration episodes [N], and each observation's chance rates;
    labels: the dataset's truth (actions, angles); gap: name -> dataset whose test split every
    model is also scored on (the domain gap; empty: none), the training dataset first; train:
    the training trajectories at the model's sizes (loaded once: the library and the
    training-mean prediction read them); choice: the same context on the episodes a model's
    hand rule is chosen on (options.hand_choice: calib and mean_calib of that split, no
    observations), else None; baseline_counts (on a choice context): candidate rule -> how many
    of its episodes' recorded and training-mean joints execute right (the same for every
    model, so counted once)."""

    dataset: Dataset
    specs: Mapping
    train_split: str
    lib: Library
    calib: EvalSet
    executor: Executor
    observations: Sequence[Observation]
    mean_observed: np.ndarray
    mean_calib: np.ndarray
    chance: tuple[dict, ...]
    options: Options
    labels: Labels
    gap: Mapping[str, Dataset]
    train: TrajectoryData
    lib_joints: np.ndarray | None = None  # [N, T, 7] the library's joints, held past each end
    choice: Context | None = None
    baseline_counts: Mapping[str, Mapping[str, int]] | None = None

    @property
    def left_out(self) -> np.ndarray:
        """The training episodes without an angle, left out of the library."""
        return self.labels.unlabelled(self.dataset.split_indices(self.train_split))


def make_context(
    dataset: Dataset,
    specs: Mapping,
    eval_config,
    train_split: str,
    observations: Sequence[Observation],
    options: Options,
    labels: Labels | None = None,
    gap: Mapping[str, Dataset] | None = None,
    calib_split: str = "test",
) -> Context:
    """The shared inputs, from the image + joint model's specs and eval config (its
    conditioning rule calibrates both models); labels: the truth of the dataset's episodes
    (default: its own); gap: see `Context`; calib_split: the split of the episodes the models
    are gated and calibrated on (the study's: test; val to choose a rule of the study)."""
    labels = Labels.of(dataset) if labels is None else labels
    if len(labels.actions) != dataset.num_episodes:
        raise ValueError(
            f"{len(labels.actions)} labels for {dataset.num_episodes} episodes ({dataset.path})"
        )
    train, _ = load_trajectories(dataset, train_split, specs)
    lib = library(dataset, specs, train_split, labels, train)
    calib = load_eval_set(dataset, calib_split, specs, eval_config)
    executor = Executor(specs["image"].shape[0], options.physics, options.hand)
    lengths = [len(o.images) for o in observations]
    args = (dataset, specs, train_split, lib)
    d_obs = mean_distances(*args, lengths, train) if lengths else np.zeros(0)
    d_cal = mean_distances(*args, calib.data.lengths, train)
    chance = tuple(mirror_chance.chance_rates(o.expected) for o in observations)
    joints = None
    if "joint" in specs:  # the library's trajectories (those with an angle), as lib.indices
        keep = np.isin(dataset.split_indices(train_split), lib.indices)
        joints = hold_last(np.asarray(train.arrays["joint"])[keep], np.asarray(train.lengths)[keep])
    ctx = Context(
        dataset, specs, train_split, lib, calib, executor, observations, d_obs, d_cal, chance,
        options, labels, dict(gap or {}), train, joints,
    )  # fmt: skip
    if options.hand_choice is None or "joint" not in specs:
        return ctx
    split = options.hand_choice.split
    if split == calib_split:
        raise ValueError(f"the hand rule must be chosen on another split than {calib_split!r}")
    chosen_on = load_eval_set(dataset, split, specs, eval_config)
    d_choice = mean_distances(*args, chosen_on.data.lengths, train)
    choice = dataclasses.replace(
        ctx, calib=chosen_on, mean_calib=d_choice, observations=(), mean_observed=np.zeros(0),
        chance=(),
    )  # fmt: skip
    baselines, actions = joint_baselines(choice), calib_actions(choice)
    counts = {str(r): hand_choice.count_row(executor, r, baselines, actions)
              for r in options.hand_choice.candidates}  # fmt: skip
    return dataclasses.replace(ctx, choice=dataclasses.replace(choice, baseline_counts=counts))


def calib_actions(ctx: Context) -> list[str]:
    """The true action of each of ctx.calib's episodes."""
    return [ctx.labels.actions[int(e)] for e in ctx.calib.indices]


def retrieved_joints(ctx: Context, nearest: np.ndarray, steps: int) -> np.ndarray:
    """[N, steps, 7]: the joints of library trajectories `nearest`, cut or held to `steps`."""
    if ctx.lib_joints is None:
        raise ValueError("the study's context has no joints")
    j = ctx.lib_joints[np.asarray(nearest, np.int64)]
    if j.shape[1] >= steps:
        return j[:, :steps]
    return np.concatenate([j, np.repeat(j[:, -1:], steps - j.shape[1], axis=1)], axis=1)


def joint_baselines(ctx: Context) -> dict[str, np.ndarray]:
    """The joints the executed criterion is read beside, for the calibration episodes [N, T, 7]
    (held past each end): 'recorded', their own recorded references (what the collector
    commanded), and 'mean', the training-mean prediction's (`mean_prediction`)."""
    if "joint" not in ctx.specs:
        raise ValueError("the study's context has no joints")
    data = ctx.calib.data
    lengths = np.asarray(data.lengths)
    mean = mean_prediction(ctx.dataset, ctx.specs, ctx.train_split, lengths, ctx.train)
    return {"recorded": hold_last(np.asarray(data.arrays["joint"]), lengths), "mean": mean["joint"]}


def choose_hand(seed: int, model: Model, ctx: Context) -> tuple[HandRule, list[dict]]:
    """The hand rule of one image + joint model, chosen on ctx.choice's episodes
    (hand_choice.choose among ctx.options.hand_choice.candidates), and the count rows it was
    chosen from: per rule, how many episodes' imagined, recorded and training-mean joints
    perform the episode's action when executed."""
    vctx, rules = ctx.choice, ctx.options.hand_choice.candidates
    cal = calibrate(model, vctx.calib, vctx.lib, vctx.options.chunk)
    actions = calib_actions(vctx)
    imagined = {"imagined": cal.joints}
    rows = [
        {"model": LABELS["image_joint"], "seed": seed, "split": vctx.calib.split,
         "hand_rule": str(r), "episodes": len(actions)}
        | hand_choice.count_row(vctx.executor, r, imagined, actions)
        | vctx.baseline_counts[str(r)]
        for r in rules
    ]  # fmt: skip
    chosen = hand_choice.choose(rows, rules)
    for row in rows:
        row["chosen"] = row["hand_rule"] == str(chosen)
    return chosen, rows


def gate_unit(
    kind: str, seed: int, model: Model, ctx: Context, cal: Calibration | None = None
) -> tuple[dict, list[dict], Calibration]:
    """The gate of one model kind and seed on its own test episodes (ctx.calib;
    mirror_gate.gate_row), its verdict per episode (mirror_gate.gate_episodes, labelled with the
    model, seed and dataset episode) and its calibration (cal: this model's on ctx.calib, if
    already made: the gate of another hand rule needs no new predictions)."""
    if model.specs["image"].shape != ctx.specs["image"].shape:
        raise ValueError(
            f"the {kind} model's images {model.specs['image'].shape} != the study's "
            f"{ctx.specs['image'].shape}"
        )
    if cal is None:
        cal = calibrate(model, ctx.calib, ctx.lib, ctx.options.chunk)
    executed = retrieved = None
    if cal.joints is not None:
        executed = ctx.executor.run(cal.joints)
        # the baseline: the joints of the training trajectory the image judge retrieved
        retrieved = ctx.executor.run(retrieved_joints(ctx, cal.nearest, cal.joints.shape[1]))
    idx = ctx.calib.indices
    args = (
        calib_actions(ctx),
        ctx.labels.thetas[idx],
        cal.nearest,
        cal.distances[: ctx.calib.num_episodes],
        ctx.mean_calib,
        ctx.lib,
        executed,
    )
    episodes = mirror_gate.gate_episodes(*args, retrieved=retrieved)
    hand = None if cal.joints is None else str(ctx.executor.hand)
    gate = mirror_gate.gate_row(
        LABELS[kind], seed, *args, episodes=episodes, hand=hand, split=ctx.calib.split
    )
    labelled = [
        {"model": LABELS[kind], "seed": seed} | e | {"episode": int(idx[e["episode"]])}
        for e in episodes
    ]
    return gate, labelled, cal


def judge_unit(
    kind: str, seed: int, model: Model, ctx: Context, keep: bool = False
) -> tuple[dict, list[Judged]]:
    """One model kind and seed: calibrated and gated on its own test episodes, then every
    observation judged. Returns ({'rows', 'calibration', 'gate', 'gate_episodes'}: JSON-able,
    what `compose` reads; 'hand_choice' too where the model's hand rule was chosen on its own
    val episodes) and the Judged (with predictions when keep, for figures)."""
    choice = None
    if ctx.choice is not None and "joint" in model.specs:
        rule, choice = choose_hand(seed, model, ctx)
        ctx = dataclasses.replace(ctx, executor=ctx.executor.with_hand(rule))
    gate, episodes, cal = gate_unit(kind, seed, model, ctx)
    judged = judge_model(
        kind, seed, model, ctx.observations, ctx.lib, cal.threshold, ctx.mean_observed,
        ctx.executor, ctx.options, keep,
    )  # fmt: skip
    rows = [judgement_row(j, ctx.lib, gate["gate"], ctx.chance[i]) for i, j in enumerate(judged)]
    calibration = calibration_row(LABELS[kind], seed, cal, ctx)
    unit = {"rows": rows, "calibration": calibration, "gate": gate, "gate_episodes": episodes}
    if choice is not None:
        unit["hand_choice"] = choice
    if ctx.gap:
        unit["domain_gap"] = domain_gap_row(kind, seed, model, ctx.gap)
    return unit, judged


def domain_gap_row(kind: str, seed: int, model: Model, gap: Mapping[str, Dataset]) -> dict:
    """One model's image and joint MSE (comparison.split_mse) on the test split of each dataset
    of `gap` (its training data's first), and the ratio of each other's to its own."""
    scores = {name: split_mse(model, ds, "test") for name, ds in gap.items()}
    own = next(iter(scores))
    row: dict = {"model": LABELS[kind], "seed": seed}
    for name, sc in scores.items():
        row |= {f"{name} {k}": v for k, v in sc.items()}
    for name, sc in scores.items():
        for k in ("image_mse", "joint_mse"):
            if name != own:
                row[f"{k} {name} / {own}"] = sc[k] / max(scores[own][k], 1e-12)
    return row


def baseline_unit(ctx: Context) -> tuple[dict, list[Judged]]:
    """The training-mean baseline judged like a model (`judge_unit`). Its prediction is the same
    whatever it sees, so its own test distances have no spread: its own threshold is inf (the
    mean-relative rules still apply, so it is uninformative). It is not gated (it would fail
    by construction): its rows show what the judge makes of a prediction that says nothing."""
    lengths = [len(o.images) for o in ctx.observations]
    pred = mean_prediction(ctx.dataset, ctx.specs, ctx.train_split, lengths, ctx.train)
    judged = judge_predictions(
        "mean", 0, ctx.observations, pred, ctx.lib, math.inf, ctx.mean_observed, ctx.executor
    )
    gate = mirror_gate.BASELINE
    rows = [judgement_row(j, ctx.lib, gate, ctx.chance[i]) for i, j in enumerate(judged)]
    mean_cal = mean_prediction(
        ctx.dataset, ctx.specs, ctx.train_split, np.asarray(ctx.calib.data.lengths), ctx.train
    )
    near, dist = execution.nearest(mean_cal["image"], ctx.lib, ctx.calib.data.lengths)
    cal = Calibration(dist, near)
    calibration = calibration_row(LABELS["mean"], "-", cal, ctx, threshold=math.inf)
    return {"rows": rows, "calibration": calibration, "gate": None}, judged


def compose(units: Sequence[Mapping], out: ResultsDir) -> str:
    """Every table of the study from its units (`judge_unit`, `baseline_unit`; in any order:
    they are sorted by kind and seed), written to ``out``; returns the Table 1 Markdown."""
    order = {k: i for i, k in enumerate(KINDS)}

    def key(u):
        r = u["rows"][0]
        return order[r["kind"]], int(r["seed"])

    units = sorted(units, key=key)
    rows = [r for u in units for r in u["rows"]]
    out.write_table("judgements", rows)
    out.write_table("summary", summary_rows(rows))
    out.write_table("calibration", [u["calibration"] for u in units])
    gates = [u["gate"] for u in units if u["gate"] is not None]
    if gates:
        out.write_table("gate", gates)
    episodes = [e for u in units for e in u.get("gate_episodes") or ()]
    if episodes:  # shard files written before the per-episode gate have none
        out.write_table("gate_episodes", episodes)
    out.write_table("chance", chance_rows(rows))
    choices = [c for u in units for c in u.get("hand_choice") or ()]
    if choices:
        out.write_table("hand_choice", choices)
    gap = [u["domain_gap"] for u in units if u.get("domain_gap")]
    if gap:
        out.write_table("domain_gap", gap)
    table1 = table1_rows(rows)
    md = out.write_table(TABLE1, table1) if table1 else "(no scenario is a Table 1 case)\n"
    out.write_table("imitation", imitation_rows(rows))
    controls = controls_rows(rows)
    if controls:
        out.write_table("controls", controls)
    # what the seeds that failed the gate make of the scenes: a diagnostic, not Table 1
    for name, table in (
        ("diagnostic_failed_gate", failed_gate_rows(rows)),
        ("diagnostic_failed_gate_controls", controls_rows(rows, failed=True)),
    ):
        if table:
            out.write_table(name, table)
    return md


def stated_rules(options: Options) -> dict:
    """execution.rules of the study's hand rule, or of its per-model choice."""
    rules = execution.rules(options.hand)
    if options.hand_choice is not None:
        rules["execution_hand_rule"] = (
            f"{options.hand_choice} ({hand_choice.CHOICE_RULE}); the training-mean baseline: "
            f"{options.hand}"
        )
    return rules


def info(ctx: Context, models: Mapping[str, Mapping]) -> dict:
    """The study's info.json: data, calibration, every rule stated."""
    return {
        "experiment": "5.5 / 5.7 mirror responses, Table 1, executed imitation",
        "dataset": str(ctx.dataset.path),
        "training_trajectories": int(ctx.lib.images.shape[0]),
        "training_trajectories_left_out": {
            "episodes": [int(i) for i in ctx.left_out],
            "why": "no angle in their labels (a push whose object did not move, a grasp whose "
            "hand never came down to the object's top): the judge could not name them",
        },
        "domain_gap": {name: str(ds.path) for name, ds in ctx.gap.items()},
        "calibration": f"{ctx.calib.split} split, {ctx.calib.num_episodes} episodes x "
        f"{CALIBRATION_STEPS} conditioning steps",
        "thresholds": stated_rules(ctx.options),
        "gate": mirror_gate.GATE_RULES,
        "chance": "a uniformly random response (action uniform over "
        f"{list(execution.REPERTOIRE)} x angle uniform), through the same verdict "
        f"({mirror_chance.CHANCE_ANGLES} angles per action); p: one-sided binomial "
        "P(X >= count) over the seeds that passed the gate",
        "models": {LABELS[k]: {str(s): str(w) for s, w in v.items()} for k, v in models.items()},
        "physics": ctx.options.physics,
    }


def run(
    models: Mapping[str, Mapping[int, Model]],
    dataset: Dataset,
    observations: Sequence[Observation],
    options: Options,
    out: ResultsDir,
    labels: Labels | None = None,
    gap: Mapping[str, Dataset] | None = None,
) -> str:
    """Judge every observation with every model and seed, write the tables and figures to
    ``out``; returns the Table 1 Markdown. models: kind ('image_joint' / 'image_only') ->
    seed -> Model; the image + joint model must be there (its conditioning rule calibrates
    both). labels, gap: see `make_context`."""
    if "image_joint" not in models:
        raise ValueError("the mirror study needs the image + joint model")
    unknown = sorted(set(models) - set(KINDS))
    if unknown:
        raise ValueError(f"unknown model kinds {unknown}; expected {KINDS}")
    first = next(iter(models["image_joint"].values()))
    sizes = {m.specs["image"].shape for ms in models.values() for m in ms.values()}
    if len(sizes) != 1:
        raise ValueError(f"the models differ in image size: {sorted(sizes)}")
    ctx = make_context(
        dataset, first.specs, first.config.eval, first.config.data.train_split, observations,
        options, labels, gap,
    )  # fmt: skip
    units, judged = [], []
    for kind, seeds in models.items():
        fig_seed = options.figure_seed if options.figure_seed is not None else min(seeds)
        for seed, model in sorted(seeds.items()):
            unit, js = judge_unit(kind, seed, model, ctx, keep=seed == fig_seed)
            units.append(unit)
            judged += js
    unit, js = baseline_unit(ctx)
    units.append(unit)
    judged += js
    md = compose(units, out)
    for label, fig in figures(judged, ctx.executor, options).items():
        out.save_figure(fig, "fig_" + label.removeprefix("fig:"))
    workdirs = {k: {s: m.workdir for s, m in v.items()} for k, v in models.items()}
    out.write_json("info.json", info(ctx, workdirs))
    return md


def calibration_row(
    label: str, seed, cal: Calibration, ctx: Context, threshold: float | None = None
) -> dict:
    """One row of the calibration table (threshold: the model's own, default cal.threshold):
    its distances on its own test episodes beside the training-mean prediction's."""
    action_ok, angle_ok = own_actions_recognised(cal, ctx.calib, ctx.labels, ctx.lib)
    return {
        "model": label,
        "seed": seed,
        "test_predictions": cal.distances.size,
        "median_distance": float(np.median(cal.distances)),
        "max_distance": float(cal.distances.max()),
        "mean_prediction_distance": float(np.median(ctx.mean_calib)),
        "threshold": cal.threshold if threshold is None else threshold,
        "own_test_episodes": ctx.calib.num_episodes,
        "own_action_right": action_ok,
        "own_action_and_angle_right": angle_ok,
    }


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
