"""Modality specs read from ``config.model.modalities`` and the one way to convert units.

Model units: images float32 in [0, 1] (uint8 / 255); vectors float32 ``raw * scale``
(``scale`` per feature of the last axis, e.g. the authors' x10 on the hand-opening column).
"""

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import jax.numpy as jnp
import numpy as np

KINDS = ("image", "vector")
STD_PARAMS = ("softplus", "authors", "fixed")
# How a target's per-value NLLs become one number (see dmbn_jax.model.losses): 'sum' over every
# value, or 'mean_positions': summed over the last axis (channels / vector values) and averaged
# over the others (pixel positions), the authors' image loss. Vectors: both are the sum.
LOSS_REDUCTIONS = ("sum", "mean_positions")


@dataclasses.dataclass(frozen=True)
class ModalitySpec:
    """Static description of one modality (hashable, so it can live in a Linen module).

    shape: per-step shape, ``(H, W, C)`` for images, ``(D,)`` (or any shape, flattened) for
    vectors. scale: ``()`` for no scaling, else a tuple broadcast against ``shape[-1:]``.
    encoder_features: conv channels per stage (image) or hidden widths (vector).
    decoder_features: conv channels per upsampling stage (image) or hidden widths (vector).
    decoder_refine: image only, channels of the full-resolution convs before the output conv.
    loss_reduction: one of ``LOSS_REDUCTIONS``.
    """

    name: str
    kind: str
    shape: tuple[int, ...]
    loss_weight: float
    scale: tuple[float, ...]
    min_std: float
    encoder_features: tuple[int, ...]
    encoder_out_relu: bool
    decoder_features: tuple[int, ...]
    decoder_refine: tuple[int, ...] = ()
    loss_reduction: str = "sum"

    @property
    def loss_positions(self) -> int:
        """What the summed NLL of one target is divided by: 1, or the number of positions."""
        return math.prod(self.shape[:-1]) if self.loss_reduction == "mean_positions" else 1

    @property
    def size(self) -> int:
        """Number of features per step (prod(shape))."""
        return math.prod(self.shape)

    def scale_array(self) -> np.ndarray:
        """Per-feature multiplier broadcast to ``shape`` (float32)."""
        s = np.asarray(self.scale if self.scale else (1.0,), np.float32)
        return np.broadcast_to(s, self.shape).astype(np.float32)


def _get(cfg: Any, key: str, default: Any = None) -> Any:
    value = cfg.get(key, default) if hasattr(cfg, "get") else getattr(cfg, key, default)
    return default if value is None else value


def _int_tuple(name: str, field: str, value: Any) -> tuple[int, ...]:
    try:
        out = tuple(int(v) for v in value)
    except TypeError as e:
        raise ValueError(
            f"modality {name!r}: {field} must be a sequence of ints, got {value!r}"
        ) from e
    if any(v <= 0 for v in out):
        raise ValueError(f"modality {name!r}: {field} must be positive, got {out}")
    return out


def _spec_from_config(name: str, cfg: Any) -> ModalitySpec:
    kind = _get(cfg, "kind")
    if kind not in KINDS:
        raise ValueError(f"modality {name!r}: kind must be one of {KINDS}, got {kind!r}")
    shape = _int_tuple(name, "shape", _get(cfg, "shape", ()))
    enc, dec = _get(cfg, "encoder", {}), _get(cfg, "decoder", {})
    enc_features = _int_tuple(name, "encoder.features", _get(enc, "features", ()))
    dec_features = _int_tuple(name, "decoder.features", _get(dec, "features", ()))
    scale_raw = _get(cfg, "scale", 1.0)
    scale = (float(scale_raw),) if np.ndim(scale_raw) == 0 else tuple(float(s) for s in scale_raw)
    if any(s == 0 or not math.isfinite(s) for s in scale):
        raise ValueError(f"modality {name!r}: scale must be finite and non-zero, got {scale}")
    min_std = float(_get(cfg, "min_std", 0.0))
    if min_std < 0:
        raise ValueError(f"modality {name!r}: min_std must be >= 0, got {min_std}")
    reduction = str(_get(cfg, "loss_reduction", "sum"))
    if reduction not in LOSS_REDUCTIONS:
        raise ValueError(
            f"modality {name!r}: loss_reduction must be one of {LOSS_REDUCTIONS}, got {reduction!r}"
        )
    refine: tuple[int, ...] = ()
    if kind == "image":
        if len(shape) != 3:
            raise ValueError(f"modality {name!r}: image shape must be (H, W, C), got {shape}")
        if scale != (1.0,):
            raise ValueError(f"modality {name!r}: images are scaled to [0, 1]; scale must be 1")
        if not enc_features or not dec_features:
            raise ValueError(f"modality {name!r}: image encoder/decoder need >= 1 stage")
        for field, stages in (("encoder", len(enc_features)), ("decoder", len(dec_features))):
            if shape[0] % 2**stages or shape[1] % 2**stages:
                raise ValueError(
                    f"modality {name!r}: image size {shape[:2]} must be a multiple of "
                    f"2**{stages} ({field} has {stages} stages)"
                )
        refine = _int_tuple(name, "decoder.refine", _get(dec, "refine", ()))
    else:
        if len(scale) not in (1, shape[-1]):
            raise ValueError(
                f"modality {name!r}: scale has {len(scale)} entries, shape[-1] is {shape[-1]}"
            )
    return ModalitySpec(
        name=name,
        kind=kind,
        shape=shape,
        loss_weight=float(_get(cfg, "loss_weight", 1.0)),
        scale=() if scale == (1.0,) else scale,
        min_std=min_std,
        encoder_features=enc_features,
        encoder_out_relu=bool(_get(enc, "out_relu", kind == "vector")),
        decoder_features=dec_features,
        decoder_refine=refine,
        loss_reduction=reduction,
    )


def modality_names(model_config: Any) -> tuple[str, ...]:
    """Modality names in model order (sorted; the column order of ``w`` and ``p``)."""
    mods = _get(model_config, "modalities")
    if not mods:
        raise ValueError("config.model.modalities is empty or missing")
    return tuple(sorted(mods.keys()))


def modality_specs_from_config(model_config: Any) -> dict[str, ModalitySpec]:
    """``config.model`` -> ordered dict name -> ModalitySpec (validated; the model's other
    options are checked by ``DMBNConfig``)."""
    mods = model_config.modalities
    return {name: _spec_from_config(name, mods[name]) for name in modality_names(model_config)}


def _resolve(name: str, spec: ModalitySpec | Mapping[str, ModalitySpec]) -> ModalitySpec:
    if isinstance(spec, Mapping):
        if name not in spec:
            raise ValueError(f"unknown modality {name!r}; known: {sorted(spec)}")
        spec = spec[name]
    if spec.name != name:
        raise ValueError(f"modality name {name!r} does not match spec {spec.name!r}")
    return spec


def _check_trailing(spec: ModalitySpec, x: Any) -> None:
    n = len(spec.shape)
    if tuple(np.shape(x)[-n:]) != spec.shape or np.ndim(x) < n:
        raise ValueError(f"modality {spec.name!r}: expected [..., {spec.shape}], got {np.shape(x)}")


def to_model_units(
    name: str, spec: ModalitySpec | Mapping[str, ModalitySpec], x: Any
) -> jnp.ndarray:
    """Raw data -> model units. Image: uint8 [..., H, W, C] -> float32 /255. Vector: x * scale.

    ``spec`` is the modality's ModalitySpec or a dict name -> ModalitySpec (``DMBNConfig.specs``).
    """
    spec = _resolve(name, spec)
    _check_trailing(spec, x)
    if spec.kind == "image":
        dtype = np.dtype(x.dtype) if hasattr(x, "dtype") else np.asarray(x).dtype
        if dtype != np.uint8:
            raise ValueError(f"modality {name!r}: images must be uint8, got {dtype}")
        return jnp.asarray(x, jnp.float32) / 255.0
    return jnp.asarray(x, jnp.float32) * spec.scale_array()


def from_model_units(
    name: str, spec: ModalitySpec | Mapping[str, ModalitySpec], x: Any
) -> jnp.ndarray:
    """Inverse of ``to_model_units`` (for means/samples). Image -> uint8 (clipped, rounded)."""
    spec = _resolve(name, spec)
    _check_trailing(spec, x)
    x = jnp.asarray(x, jnp.float32)
    if spec.kind == "image":
        return jnp.round(jnp.clip(x, 0.0, 1.0) * 255.0).astype(jnp.uint8)
    return x / spec.scale_array()


def std_from_model_units(
    name: str, spec: ModalitySpec | Mapping[str, ModalitySpec], std: Any
) -> jnp.ndarray:
    """A std in model units -> raw units (float32): image x255, vector / |scale|."""
    spec = _resolve(name, spec)
    _check_trailing(spec, std)
    std = jnp.asarray(std, jnp.float32)
    if spec.kind == "image":
        return std * 255.0
    return std / np.abs(spec.scale_array())
