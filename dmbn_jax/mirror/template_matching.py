"""Paper 5.6: is the mirror response template matching? The training trajectory found by
pixel matching vs the one found by latent matching, per seed, judged like the imagined ones.

For each Table 1 case (at the paper's angle) the observed image is matched against every frame
of every training trajectory:
- pixel matching: the frame with the least mean squared pixel difference ([0, 1] units); it
  does not depend on a model, so it is the same for every seed;
- latent matching: the frame whose DMBN image encoding R^image (of the frame at its own time)
  is nearest (squared Euclidean) to the observed image's encoding, per model and seed.
The matched frame's trajectory is our own action (push / grasp at its angle); the mirror judge
(`execution.verdict`) says whether it is egocentric, effect-based or other.

A matching library is the training split (``matching_set``). Outputs: matches.csv/.md (one row
per case, method and seed), summary.csv/.md (verdict counts over seeds), fig_temp_matching.png,
info.json.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure

from dmbn_jax.analysis.models import Model, encode_states
from dmbn_jax.analysis.results import ResultsDir
from dmbn_jax.baselines import retrieval
from dmbn_jax.data import Dataset
from dmbn_jax.figures.plots import _image_axis, frame_steps, style
from dmbn_jax.mirror import execution
from dmbn_jax.mirror.scenarios import Observation
from dmbn_jax.mirror.study import LABELS, observation_data
from dmbn_jax.training.input_pipeline import load_trajectories
from dmbn_jax.training.types import TrajectoryData

NAME = "template_matching"
METHODS = ("pixel", "latent")


@dataclasses.dataclass(frozen=True)
class MatchingSet:
    """Training trajectories to match against: data (TrajectoryData at the models' image size),
    actions, thetas [N] (rad, our frame), indices [N] (dataset episode indices)."""

    data: TrajectoryData
    actions: tuple[str, ...]
    thetas: np.ndarray
    indices: np.ndarray


@dataclasses.dataclass(frozen=True)
class Match:
    """The training frame nearest to an observation: episode position, step, distance."""

    episode: int
    step: int
    distance: float


def matching_set(dataset: Dataset, specs, split: str = "train") -> MatchingSet:
    data, _ = load_trajectories(dataset, split, specs)
    idx = np.asarray(dataset.split_indices(split))
    return MatchingSet(
        data,
        tuple(dataset.actions[int(i)] for i in idx),
        np.asarray(dataset.thetas, np.float64)[idx],
        idx.astype(np.int64),
    )


def _match(query: np.ndarray, features: np.ndarray, ms: MatchingSet, scale: float = 1.0) -> Match:
    """Nearest valid training state (``retrieval.nearest_frame``); distance x scale."""
    e, s, d = retrieval.nearest_frame(query, features, np.asarray(ms.data.lengths))
    return Match(int(e), int(s), float(d) * scale)


def pixel_match(image: np.ndarray, ms: MatchingSet) -> Match:
    """The training frame with the least mean squared pixel difference ([0, 1] units) to image
    uint8 [H, W, 3]."""
    frames = np.asarray(ms.data.arrays["image"])  # [N, T, H, W, 3] uint8, compared as stored
    return _match(np.asarray(image), frames, ms, 1.0 / (255.0**2 * np.asarray(image).size))


def encodings(model: Model, ms: MatchingSet) -> np.ndarray:
    """R^image [N, Tmax, L] of every training frame at its time (padding: nan)."""
    enc = encode_states(model, ms.data)
    n, tmax = ms.data.t.shape
    out = np.full((n, tmax, enc.per_modality["image"].shape[1]), np.nan, np.float32)
    out[enc.episode, enc.step] = enc.per_modality["image"]
    return out


def latent_match(model: Model, obs: TrajectoryData, cond: int, library: np.ndarray, ms) -> Match:
    """The training frame whose R^image is nearest (squared Euclidean) to that of the
    observation's frame `cond` (obs: one episode)."""
    steps = np.zeros(obs.t.shape, bool)
    steps[0, cond] = True
    z = encode_states(model, obs, steps).per_modality["image"][0]
    return _match(z, library, ms)


def match_row(case_obs: Observation, method: str, model_label: str, seed, m: Match, ms) -> dict:
    response = execution.Response(ms.actions[m.episode], float(ms.thetas[m.episode]))
    return {
        "case": case_obs.scenario.case,
        "scenario": case_obs.scenario.name,
        "method": method,
        "model": model_label,
        "seed": seed,
        "matched_episode": int(ms.indices[m.episode]),
        "matched_step": m.step,
        "matched_action": str(response),
        "distance": m.distance,
        "egocentric": str(case_obs.expected["egocentric"]),
        "effect_based": str(case_obs.expected["effect-based"]),
        "verdict": execution.verdict(response, case_obs.expected),
    }


def run(
    models: Mapping[str, Mapping[int, Model]],
    dataset: Dataset,
    observations: Sequence[Observation],
    out: ResultsDir,
    num_frames: int = 6,
) -> str:
    """Match every Table 1 case's observation (paper angle) by pixels and by each model's
    latent space per seed; write tables and the figure; returns the summary Markdown."""
    cases = [o for o in observations if o.scenario.case and o.paper_angle]
    if not cases:
        raise ValueError("no Table 1 case among the scenarios (config.scenarios.*.case)")
    first = next(iter(models["image_joint"].values())) if "image_joint" in models else None
    first = first or next(iter(next(iter(models.values())).values()))
    size = first.specs["image"].shape[0]
    ms = matching_set(dataset, first.specs, first.config.data.train_split)
    obs_data = observation_data(cases, size)
    rows, shown = [], {}
    for i, o in enumerate(cases):
        image = obs_data.arrays["image"][i, o.cond]
        pm = pixel_match(image, ms)
        rows.append(match_row(o, "pixel", "-", "-", pm, ms))
        shown[(o.scenario.name, "pixel")] = pm
    for kind, seeds in models.items():
        for seed, model in sorted(seeds.items()):
            library = encodings(model, ms)
            for i, o in enumerate(cases):
                one = TrajectoryData(
                    arrays={
                        k: v[i : i + 1] for k, v in obs_data.arrays.items() if k in model.specs
                    },
                    t=obs_data.t[i : i + 1],
                    lengths=obs_data.lengths[i : i + 1],
                )
                lm = latent_match(model, one, o.cond, library, ms)
                rows.append(match_row(o, "latent", LABELS[kind], seed, lm, ms))
                shown.setdefault((o.scenario.name, f"latent {LABELS[kind]}"), lm)
    out.write_table("matches", rows)
    md = out.write_table("summary", summarize(rows))
    out.save_figure(matching_figure(cases, obs_data, shown, ms, num_frames), "fig_temp_matching")
    out.write_json(
        "info.json",
        {
            "experiment": "5.6 template matching by pixels and by latent representation",
            "dataset": str(dataset.path),
            "library": f"{len(ms.actions)} training trajectories, every frame",
            "pixel": "mean squared pixel difference, [0, 1] units",
            "latent": "squared Euclidean distance of DMBN image encodings R^image",
            "figure": "latent rows show each model's first seed",
            "thresholds": execution.THRESHOLDS,
        },
    )
    return md


def summarize(rows: Sequence[dict]) -> list[dict]:
    """Verdict counts per case, method and model (over seeds for latent matching)."""
    out = []
    keys = list(dict.fromkeys((r["case"], r["scenario"], r["method"], r["model"]) for r in rows))
    for case, scenario, method, model in keys:
        sel = [r for r in rows if (r["case"], r["method"], r["model"]) == (case, method, model)]
        out.append(
            {
                "case": case,
                "scenario": scenario,
                "method": method,
                "model": model,
                "matches": len(sel),
                **{v: sum(r["verdict"] == v for r in sel) for v in execution.VERDICTS[:3]},
            }
        )
    return out


def matching_figure(cases, obs_data, shown: Mapping, ms: MatchingSet, num_frames: int) -> Figure:
    """fig:temp_matching: per case (a) the observation, (b) the matched frames, (c) their whole
    trajectories (one strip per method)."""
    methods = list(dict.fromkeys(m for (_, m) in shown))
    with style():
        fig = Figure(
            figsize=(1.2 * (num_frames + 2), 1.3 * len(cases) * len(methods) + 0.6),
            layout="constrained",
        )
        blocks = np.atleast_1d(fig.subfigures(len(cases), 1))
        for i, (block, o) in enumerate(zip(blocks, cases, strict=True)):
            axes = block.subplots(len(methods), num_frames + 2, squeeze=False)
            for r, method in enumerate(methods):
                m = shown[(o.scenario.name, method)]
                frames = np.asarray(ms.data.arrays["image"][m.episode])
                length = int(ms.data.lengths[m.episode])
                steps = frame_steps(length, num_frames)[:num_frames]
                _image_axis(
                    axes[r, 0],
                    obs_data.arrays["image"][i, o.cond],
                    "(a) observed" if r == 0 else None,
                )
                _image_axis(axes[r, 1], frames[m.step], f"(b) t={m.step}")
                axes[r, 1].set_ylabel(method, fontsize=7)
                for c, s in enumerate(steps):
                    _image_axis(axes[r, c + 2], frames[s], f"(c) t={s}" if r == 0 else None)
                response = execution.Response(ms.actions[m.episode], float(ms.thetas[m.episode]))
                axes[r, -1].set_title(
                    f"{response}: {execution.verdict(response, o.expected)}",
                    fontsize=7,
                    loc="right",
                )
            block.suptitle(
                f"{o.scenario.case} ({o.scenario.name}): egocentric = {o.expected['egocentric']},"
                f" effect-based = {o.expected['effect-based']}",
                fontsize=8,
            )
    return fig
