"""Learning curves: a DMBN run's validation errors against its training time, beside retrieval.

`CurveRecorder` is the DMBN trainer's evaluation hook (``train_and_evaluate(...,
eval_images=recorder)``): at each evaluation it reads the clocks, then scores the current
parameters with the protocol of experiments.train's final table (``baselines.compare_models``:
one observation just before contact -> the whole trajectory, image only and all modalities,
episode means), beside pixel-NN (the training split's nearest image) and latent-NN (nearest
training state in the current encodings). It also measures how well the observed frame itself
is redrawn (image only: the MSE at the conditioning step).

Clocks: wall seconds and process CPU seconds (every thread of the process), both counted from
the step-0 evaluation and without the evaluations: the hook's own work and the trainer's
evaluation (timed here by running the same evaluation once more) are taken out. The train
step's compilation is included, as a user pays it. On a shared machine the wall clock is
inflated by the other processes; CPU seconds / cores is the estimate of the unloaded wall time
(``cores``: the cores the run may use).
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Mapping

import numpy as np

from dmbn_jax.analysis.comparison import compare_models, retrieval_models
from dmbn_jax.analysis.eval_sets import IMAGE_ONLY, load_eval_set, trajectory_errors
from dmbn_jax.analysis.models import Model
from dmbn_jax.analysis.results import markdown_table
from dmbn_jax.io.atomic import write_json_atomic
from dmbn_jax.training.dmbn import trainer as dmbn_train
from dmbn_jax.training.evaluate import load_eval_split

CONDITIONS = ("image only", "all")
MODELS = ("DMBN", "pixel-NN", "latent-NN")


def _clocks() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


@dataclasses.dataclass
class CurveRecorder:
    """The evaluation hook that records one curve point per evaluation (see module doc).

    config: the run's config; dataset: its resolved Dataset; cores: CPU cores of the run (the
    divisor of CPU seconds); chunk_episodes: episodes per prediction call; label: the run's
    name in tables (e.g. its data source); latent_every_point: latent-NN (which encodes every
    training state with the current parameters: the slowest part) at every point, not only at
    the last (train.steps); out: a JSON file the points so far are written to after each one
    (atomically: a run cut short keeps its curve)."""

    config: object
    dataset: object
    cores: int = 2
    chunk_episodes: int = 4
    label: str = ""
    latent_every_point: bool = False
    out: os.PathLike | None = None
    points: list = dataclasses.field(default_factory=list)

    def __post_init__(self):
        if self.cores < 1:
            raise ValueError(f"cores must be >= 1, got {self.cores}")
        self._pixel = None
        self._wall = self._cpu = 0.0  # training time so far (evaluations excluded)
        self._left: tuple[float, float] | None = None  # clocks when the last hook returned
        self._programs = dmbn_train.build_programs(self.config)
        specs = self._programs.specs
        ev_config = self.config.eval
        split = self.config.data.eval_split
        self._eval = load_eval_set(self.dataset, split, specs, ev_config)
        self._eval_data = load_eval_split(self.dataset, split, specs, ev_config)

    def __call__(self, step: int, params) -> dict:
        entered = _clocks()
        if self._left is not None:
            took = self._time_trainer_evaluation(params)
            self._wall += entered[0] - self._left[0] - took[0]
            self._cpu += entered[1] - self._left[1] - took[1]
        self.points.append(self.score(int(step), params))
        if self.out is not None:
            write_json_atomic(self.out, {"label": self.label, "points": self.points}, indent=1)
        self._left = _clocks()
        return {}  # no images for TensorBoard

    def _pixel_nn(self, like: Model) -> Model:
        """pixel-NN over the training split (built once: it does not depend on the model)."""
        if self._pixel is None:
            split = self.config.data.train_split
            (self._pixel,) = retrieval_models(self.dataset, split, like, kinds=("pixel_nn",))
        return self._pixel

    def _time_trainer_evaluation(self, params) -> tuple[float, float]:
        """(wall, CPU) seconds of the trainer's own validation pass (compiled already)."""
        start = _clocks()
        dmbn_train.evaluate(self._programs, params, *self._eval_data, self.config)
        end = _clocks()
        return end[0] - start[0], end[1] - start[1]

    def score(self, step: int, params) -> dict:
        """One curve point: the clocks, then per condition each model's episode-mean errors,
        DMBN's wins over pixel-NN and the observed frame's MSE."""
        dmbn = Model("dmbn", self.config, params)
        models = [dmbn, self._pixel_nn(dmbn)]
        if self.latent_every_point or step >= int(self.config.train.steps):
            train_split = self.config.data.train_split
            models += retrieval_models(self.dataset, train_split, dmbn, kinds=("latent_nn",))
        conditions = {"image only": IMAGE_ONLY, "all": {n: 1.0 for n in dmbn.specs}}
        rows, _ = compare_models(models, self._eval, conditions, self.chunk_episodes)
        point = {
            "step": step,
            "wall_s": self._wall,
            "cpu_s": self._cpu,
            "cpu_s_per_core": self._cpu / self.cores,
            "episodes": self._eval.num_episodes,
            "observed_image_mse": observed_frame_mse(dmbn, self._eval, self.chunk_episodes),
        }
        for row in rows:
            prefix = f"{row['condition']}/{row['model']}"
            for key, value in row.items():
                if key.endswith(("_mse", "_mse_std", "_mse_wins")):
                    point[f"{prefix}/{key}"] = value
        return point


def observed_frame_mse(model: Model, ev, chunk_episodes: int = 4) -> float:
    """Mean over episodes of the image MSE at the conditioning step, conditioned on that image
    alone: how well the model redraws what it was shown."""
    errors = trajectory_errors(model, ev, IMAGE_ONLY, chunk_episodes)
    rows = np.arange(ev.num_episodes)
    return float(np.mean(errors.steps["image/mse"][rows, ev.cond]))


def curve_rows(points: list[Mapping], condition: str = "image only", cores: int = 2) -> list[dict]:
    """Markdown rows of one curve under one conditioning set."""
    out = []
    for p in points:
        row = {
            "step": p["step"],
            "train wall s": round(p["wall_s"], 1),
            "train CPU s": round(p["cpu_s"], 1),
            f"CPU s / {cores}": round(p["cpu_s_per_core"], 1),
        }
        for modality in ("image", "joint"):
            for model in MODELS:
                key = f"{condition}/{model}/{modality}_mse"
                if key in p:
                    row[f"{model} {modality}"] = p[key]
            wins = p.get(f"{condition}/DMBN/{modality}_mse_wins")
            if wins is not None:
                row[f"DMBN < pixel-NN ({modality})"] = f"{wins}/{p['episodes']}"
        if condition == "image only":
            row["observed frame"] = p["observed_image_mse"]
        out.append(row)
    return out


def curve_markdown(curves: Mapping[str, list[Mapping]], cores: int = 2) -> str:
    """One table per run (label -> points) and conditioning set."""
    parts = [
        f"Validation MSE (images per value in [0, 1], joints in dataset units) against training "
        f"time without evaluations. CPU s / {cores}: process CPU seconds over the {cores} cores, "
        "the estimate of unloaded wall time on a shared machine.\n"
    ]
    for label, points in curves.items():
        if not points:
            continue
        for condition in CONDITIONS:
            parts.append(f"\n### {label}: {condition} ({points[0]['episodes']} episodes)\n\n")
            rows = curve_rows(points, condition, cores)
            columns = list(dict.fromkeys(k for r in [rows[-1], *rows] for k in r))  # latent-NN
            parts.append(markdown_table(rows, columns))
    return "".join(parts)


def final_summary(points: list[Mapping], condition: str = "image only") -> dict:
    """The last point's DMBN / pixel-NN errors and whether DMBN beats pixel-NN in the mean."""
    p = points[-1]
    out = {"step": p["step"], "cpu_s_per_core": p["cpu_s_per_core"]}
    for modality in ("image", "joint"):
        ours = p[f"{condition}/DMBN/{modality}_mse"]
        ref = p[f"{condition}/pixel-NN/{modality}_mse"]
        out[f"{modality}_mse"], out[f"pixel_nn_{modality}_mse"] = ours, ref
        out[f"beats_pixel_nn_{modality}"] = bool(ours < ref)
    out["observed_image_mse"] = p["observed_image_mse"]
    return out


def cpu_cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1
