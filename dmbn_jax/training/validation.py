"""Config checks run before anything is compiled: a clear ValueError naming the problem."""

from __future__ import annotations

from collections.abc import Mapping

import ml_collections

from dmbn_jax.model.config import check_model_options
from dmbn_jax.model.modalities import ModalitySpec, modality_specs_from_config
from dmbn_jax.training.evaluate import condition_sets
from dmbn_jax.training.sampler import AVAILABILITY_MODES, TARGET_SAMPLING
from dmbn_jax.training.train_state import LR_SCHEDULES

CONDITION_RULES = ("auto", "contact", "object_motion", "fraction")


def _require(cond: bool, message: str) -> None:
    if not cond:
        raise ValueError(f"invalid config: {message}")


def _positive_int(train: ml_collections.ConfigDict, key: str, minimum: int = 1) -> None:
    value = train.get(key)
    _require(
        isinstance(value, int) and not isinstance(value, bool) and value >= minimum,
        f"train.{key} must be an int >= {minimum}, got {value!r}",
    )


def validate_config(config: ml_collections.ConfigDict) -> dict[str, ModalitySpec]:
    """Check model, train and eval sections; returns the modality specs (model order)."""
    for section in ("model", "data", "train", "eval"):
        _require(section in config, f"missing section config.{section}")
    specs = modality_specs_from_config(config.model)
    try:  # the model's own checks, run early
        check_model_options(config.model)
    except ValueError as err:
        raise ValueError(f"invalid config: {err}") from None

    train = config.train
    _positive_int(train, "steps", minimum=0)
    _positive_int(train, "batch_size")
    _positive_int(train, "num_targets")
    _positive_int(train, "obs_max")
    for key in ("log_every", "eval_every", "checkpoint_every", "keep_checkpoints"):
        _positive_int(train, key)
    _require(
        float(train.learning_rate) > 0, f"train.learning_rate must be > 0: {train.learning_rate}"
    )
    _require(
        train.availability in AVAILABILITY_MODES,
        f"train.availability must be one of {AVAILABILITY_MODES}, got {train.availability!r}",
    )
    _require(
        0.0 <= float(train.drop_prob) < 1.0, f"train.drop_prob must be in [0, 1): {train.drop_prob}"
    )
    _require(
        float(train.dirichlet_alpha) > 0,
        f"train.dirichlet_alpha must be > 0: {train.dirichlet_alpha}",
    )
    sampling = train.get("target_sampling", "all")
    _require(
        sampling in TARGET_SAMPLING,
        f"train.target_sampling must be one of {TARGET_SAMPLING}, got {sampling!r}",
    )
    schedule = train.get("lr_schedule", "constant")
    _require(
        schedule in LR_SCHEDULES,
        f"train.lr_schedule must be one of {LR_SCHEDULES}, got {schedule!r}",
    )
    if "warmup_steps" in train:
        _positive_int(train, "warmup_steps", minimum=0)
    final = float(train.get("final_lr_fraction", 0.0))
    _require(0.0 <= final <= 1.0, f"train.final_lr_fraction must be in [0, 1]: {final}")
    collapse = float(train.get("collapse_grad_norm", 0.0))
    _require(collapse >= 0.0, f"train.collapse_grad_norm must be >= 0: {collapse}")
    nan_step = int(train.get("debug_nan_step", -1))
    if nan_step >= 0:
        mod = train.get("debug_nan_modality", "")
        _require(
            mod in specs, f"train.debug_nan_modality {mod!r} is not a modality of {list(specs)}"
        )

    validate_eval(config.eval, specs)
    return specs


def validate_eval(ev: ml_collections.ConfigDict, specs: Mapping, loss_name: str = "nll") -> None:
    """The eval section: conditioning rule and its thresholds, chunking, the best metric.

    loss_name: the per-condition loss metric ('nll' for DMBN, 'loss' for the MVAE).
    """
    _require(
        ev.condition_rule in CONDITION_RULES,
        f"eval.condition_rule must be one of {CONDITION_RULES}, got {ev.condition_rule!r}",
    )
    _require(
        0.0 <= float(ev.condition_fraction) <= 1.0, "eval.condition_fraction must be in [0, 1]"
    )
    _require(float(ev.motion_threshold) > 0, "eval.motion_threshold must be > 0")
    _require(int(ev.chunk_episodes) >= 1, "eval.chunk_episodes must be >= 1")
    _require(int(ev.max_episodes) >= 0, "eval.max_episodes must be >= 0 (0 = all)")
    hand, index = ev.get("hand_modality", ""), int(ev.get("hand_index", -1))
    if hand and index >= 0:
        _require(
            hand in specs and specs[hand].kind == "vector" and index < specs[hand].shape[-1],
            f"eval.hand_modality/hand_index {hand!r}[{index}] is not a vector modality entry",
        )
    metrics = {"loss"}
    for cond in condition_sets(tuple(specs)):
        metrics |= {f"{cond}/{loss_name}"} | {f"{cond}/{n}_mse" for n in specs}
    _require(
        ev.best_metric in metrics,
        f"eval.best_metric {ev.best_metric!r} is not one of {sorted(metrics)}",
    )


def image_downsample_factor(dataset_shape: tuple[int, ...], model_shape: tuple[int, ...]) -> int:
    """Integer f with dataset (H, W) = f * model (H, W) and equal channels, else ValueError."""
    (dh, dw, dc), (mh, mw, mc) = tuple(dataset_shape), tuple(model_shape)
    _require(dc == mc, f"image channels: dataset has {dc}, model expects {mc}")
    ok = dh % mh == 0 and dw % mw == 0 and dh // mh == dw // mw
    _require(
        ok,
        f"image size: dataset {dh}x{dw} is not an integer multiple of the model's {mh}x{mw} "
        "(images are block-averaged down by an integer factor only)",
    )
    return dh // mh


def validate_dataset(
    specs: Mapping[str, ModalitySpec],
    dataset_modalities: Mapping[str, Mapping],
    splits: Mapping[str, object] | None = None,
    required_splits: tuple[str, ...] = (),
) -> dict[str, int]:
    """Check the dataset holds every model modality with a compatible shape and dtype.

    dataset_modalities: ``Dataset.modalities`` (name -> {'shape', 'dtype'}).
    Returns name -> image downsample factor (1 for vectors).
    """
    missing = [n for n in specs if n not in dataset_modalities]
    _require(
        not missing,
        f"model modalities {missing} are not in the dataset (it has {sorted(dataset_modalities)})",
    )
    factors = {}
    for name, spec in specs.items():
        shape = tuple(int(s) for s in dataset_modalities[name]["shape"])
        dtype = str(dataset_modalities[name]["dtype"])
        if spec.kind == "image":
            _require(
                dtype == "uint8", f"modality {name!r}: images must be uint8, dataset has {dtype}"
            )
            _require(len(shape) == 3, f"modality {name!r}: dataset shape {shape} is not (H, W, C)")
            factors[name] = image_downsample_factor(shape, spec.shape)
        else:
            _require(
                shape == spec.shape,
                f"modality {name!r}: dataset shape {shape} != model shape {spec.shape}",
            )
            factors[name] = 1
    if splits is not None:
        for split in required_splits:
            _require(
                split in splits, f"split {split!r} not in the dataset (it has {sorted(splits)})"
            )
    return factors
