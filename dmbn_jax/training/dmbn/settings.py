"""The DMBN trainer's typed settings, built (and so validated) once where the ConfigDict enters.

`validate_config(config)` checks every section a DMBN run reads and returns `Settings`: the
frozen, hashable ``DMBNConfig`` (the model), ``SamplerConfig`` (what a batch draws) and
``StepConfig`` (the rest of what the compiled step depends on). Each typed config validates
itself when it is built; the checks here cover only what no typed config holds (the loop's
cadence, the eval section, cross-field rules). A bad value is one ``ValueError('invalid config:
...')`` before any data is loaded or anything compiled.
"""

from __future__ import annotations

import dataclasses
import math

import ml_collections

from dmbn_jax.model import DMBNConfig
from dmbn_jax.training import config_checks as checks
from dmbn_jax.training.dmbn.eval_program import LOSS_KEY
from dmbn_jax.training.dmbn.sampler import SamplerConfig
from dmbn_jax.training.evaluate import validate_eval
from dmbn_jax.training.train_state import LR_SCHEDULES, learning_rate_schedule

SECTIONS = ("model", "data", "train", "eval")
LOOP_KEYS = ("log_every", "eval_every", "checkpoint_every", "keep_checkpoints")


@dataclasses.dataclass(frozen=True)
class StepConfig:
    """What the compiled train step depends on besides the model and the sampler (hashable).

    learning_rate: Adam's (the peak of the schedule); grad_clip_norm: global-norm clipping
    (0 = off); debug_nan_step >= 0: NaN targets of ``debug_nan_modality`` at that step (tests
    the non-finite guard). lr_schedule 'constant' (the paper), 'cosine' (decay to
    final_lr_fraction x lr at total_steps) or 'late_cosine' (constant, then that decay over the
    last decay_fraction of the run), after a linear warm-up of warmup_steps (0 = none);
    total_steps matters only for the decays (else 0, so runs of other lengths share programs).
    """

    learning_rate: float
    grad_clip_norm: float = 0.0
    debug_nan_step: int = -1
    debug_nan_modality: str = ""
    lr_schedule: str = "constant"
    warmup_steps: int = 0
    final_lr_fraction: float = 0.0
    total_steps: int = 0
    decay_fraction: float = 1.0 / 3.0

    def __post_init__(self):
        if not (math.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise ValueError(f"learning_rate must be finite and > 0: {self.learning_rate}")
        if self.grad_clip_norm < 0:
            raise ValueError(f"grad_clip_norm must be >= 0 (0 = off): {self.grad_clip_norm}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"lr_schedule must be one of {LR_SCHEDULES}, got {self.lr_schedule!r}")
        if self.warmup_steps < 0:
            raise ValueError(f"warmup_steps must be >= 0: {self.warmup_steps}")
        if not 0.0 <= self.final_lr_fraction <= 1.0:
            raise ValueError(f"final_lr_fraction must be in [0, 1]: {self.final_lr_fraction}")
        if not 0.0 < self.decay_fraction <= 1.0:
            raise ValueError(f"decay_fraction must be in (0, 1]: {self.decay_fraction}")

    def schedule(self):
        """The optax learning-rate schedule (a float when constant without warm-up)."""
        if self.lr_schedule == "constant" and self.warmup_steps == 0:
            return self.learning_rate
        return learning_rate_schedule(
            self.learning_rate,
            self.lr_schedule,
            self.warmup_steps,
            self.total_steps,
            self.final_lr_fraction,
            self.decay_fraction,
        )


@dataclasses.dataclass(frozen=True)
class Settings:
    """The typed configs of one DMBN run (hashable: the cache key of its compiled programs)."""

    model: DMBNConfig
    sampler: SamplerConfig
    step: StepConfig


def model_config(config: ml_collections.ConfigDict) -> DMBNConfig:
    """``DMBNConfig`` of a run's ``config.model`` (ValueError 'invalid config: ...')."""
    return checks.build(lambda: DMBNConfig.from_config(config.model))


def sampler_config(train: ml_collections.ConfigDict, names: tuple[str, ...]) -> SamplerConfig:
    return checks.build(
        lambda: SamplerConfig(
            batch_size=train.batch_size,
            obs_max=train.obs_max,
            num_targets=train.num_targets,
            modalities=names,
            availability=str(train.availability),
            drop_prob=float(train.drop_prob),
            dirichlet_alpha=float(train.dirichlet_alpha),
            target_sampling=str(train.get("target_sampling", "all") or "all"),
            time_jitter=float(train.get("time_jitter", 0.0) or 0.0),
        ),
        prefix="train.",
    )


def step_config(train: ml_collections.ConfigDict, names: tuple[str, ...]) -> StepConfig:
    nan_step = train.get("debug_nan_step", -1)
    nan_step = -1 if nan_step is None else int(nan_step)
    modality = str(train.get("debug_nan_modality", "") or "")
    if nan_step >= 0:
        checks.require(
            modality in names,
            f"train.debug_nan_modality {modality!r} is not a modality of {list(names)}",
        )
    schedule = str(train.get("lr_schedule", "constant") or "constant")
    return checks.build(
        lambda: StepConfig(
            learning_rate=float(train.learning_rate),
            grad_clip_norm=float(train.get("grad_clip_norm", 0.0) or 0.0),
            debug_nan_step=nan_step,
            debug_nan_modality=modality,
            lr_schedule=schedule,
            warmup_steps=int(train.get("warmup_steps", 0) or 0),
            final_lr_fraction=float(train.get("final_lr_fraction", 0.0) or 0.0),
            total_steps=int(train.steps) if schedule != "constant" else 0,
            decay_fraction=float(train.get("decay_fraction", 1.0 / 3.0) or 1.0 / 3.0),
        ),
        prefix="train.",
    )


def validate_config(config: ml_collections.ConfigDict) -> Settings:
    """Check model, train and eval sections; returns the run's typed settings."""
    checks.require_sections(config, SECTIONS)
    model = model_config(config)
    train = config.train
    # 0: initialise and save step 0 only (the latent study's untrained snapshot); the train
    # command refuses it, as a run of 0 steps trains nothing
    checks.int_at_least(train, "steps", 0, "train")
    for key in LOOP_KEYS:
        checks.int_at_least(train, key, 1, "train")
    collapse = float(train.get("collapse_grad_norm", 0.0) or 0.0)
    checks.require(collapse >= 0.0, f"train.collapse_grad_norm must be >= 0: {collapse}")
    limit = float(train.get("time_limit_s", 0.0) or 0.0)
    checks.require(limit >= 0.0, f"train.time_limit_s must be >= 0 (0 = none): {limit}")
    settings = Settings(
        model=model,
        sampler=sampler_config(train, model.names),
        step=step_config(train, model.names),
    )
    validate_eval(config.eval, model.specs, LOSS_KEY)
    return settings
