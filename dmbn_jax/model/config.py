"""Model configs: the typed ``DMBNConfig`` the model takes, and the ConfigDict layouts it is
built from (the paper's DMBN, appendix B tables, and tiny variants for tests).

``DMBNConfig.from_config(config.model)`` is the one place a ``config.model`` ConfigDict enters
the model: it is built (and so validated) once, is frozen and hashable (a jit static argument,
a cache key, a Linen module field), and ``DMBN(DMBNConfig)`` takes nothing else. Run configs
stay ConfigDicts (stored as JSON in each workdir), so old workdirs keep loading.

Layout of ``config.model``:

- ``latent_dim`` (int): size of every modality's representation R^m and of R (128).
- ``decoder_dense`` (int): width of the Dense + ReLU on [R, t_target] (1024).
- ``shared_dense`` (bool): True (authors' code) = one Dense shared by all decoders;
  False = one per decoder (the paper's tables draw it inside each decoder).
- ``std_param`` ('softplus' | 'authors' | 'fixed'): how the std is made from the raw output,
  see ``dmbn_jax.model.decoders``.
- ``dtype`` ('float32' | 'bfloat16', default 'float32' when absent): compute dtype of every
  Conv/Dense; parameters, the aggregation/blending (Eq. 2-3) and the outputs stay float32.
- ``upsample_conv`` ('fused' | 's2d', default 'fused' when absent): how the image decoder
  computes a conv of an upsampled map ('s2d': and the full-resolution layers in
  space-to-depth layout); same parameters and values, see ``dmbn_jax.model.decoders``.
  'fused' is the fastest on CPUs, 's2d' on GPUs (BUILD.md, "Convolution paths"). Stored
  configs' 'direct' (upsample, then convolve: slower than 's2d' on GPUs, than 'fused' on
  CPUs, so gone) reads as 's2d'.
- ``encoder_stem`` ('direct' | 's2d', default 'direct' when absent): how the image encoder
  computes its first conv + pool ('direct': faster on CPUs; 's2d': on GPUs); same parameters
  and values, see ``dmbn_jax.model.encoders``.
- ``conv_op`` ('xla' | 'gemm', default 'xla' when absent): how every convolution is computed
  (``dmbn_jax.model.conv``: XLA's convolution, or stacked windows and one matrix product,
  which a vmapped seed axis turns into a batched matmul instead of a grouped convolution);
  same parameters and values.
- ``modalities``: ConfigDict name -> modality config with fields
  ``shape`` (per-step shape), ``kind`` ('image' | 'vector'), ``loss_weight``,
  ``scale`` (vector: scalar or per-last-axis multiplier applied by ``to_model_units``;
  image: must be 1), ``min_std`` (std floor in model units), ``loss_reduction`` ('sum' |
  'mean_positions', default 'sum'; see ``dmbn_jax.model.losses``),
  ``encoder.features``, ``encoder.out_relu``, ``decoder.features`` and, for images,
  ``decoder.refine``.

The order of modalities (the columns of ``w`` and ``p``) is the sorted order of their names,
which is also how ConfigDict iterates; see ``modality_names``.
"""

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import jax.numpy as jnp
import ml_collections

from dmbn_jax.model.conv import CONV_OPS
from dmbn_jax.model.modalities import STD_PARAMS, ModalitySpec, modality_specs_from_config

PAPER_IMAGE_ENCODER = (32, 64, 64, 128, 128, 256)
PAPER_IMAGE_DECODER = (256, 128, 128, 64, 64, 32)
PAPER_IMAGE_REFINE = (16, 8)
PAPER_VECTOR_ENCODER = (32, 64, 64, 128, 128, 256)
PAPER_VECTOR_DECODER = (512, 216, 128, 32)
# The authors multiply the hand-opening column (last of 7) by 10 before training.
PAPER_JOINT_SCALE = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 10.0)
# Allowed ``config.model.dtype`` values (compute dtype of convolutions and dense layers).
MODEL_DTYPES = ("float32", "bfloat16")
# Allowed ``config.model.upsample_conv`` values (see dmbn_jax.model.decoders), and what older
# stored configs' values read as (the same parameters and values).
UPSAMPLE_CONVS = ("fused", "s2d")
OLD_UPSAMPLE_CONVS = {"direct": "s2d"}
# Allowed ``config.model.encoder_stem`` values (see dmbn_jax.model.encoders).
ENCODER_STEMS = ("direct", "s2d")


# The model imports nothing else of the project, so it keeps this one check of its own (the
# trainers' are in training/config_checks.py).
def _positive_int(name: str, value: Any) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise ValueError(f"model {name} must be an int >= 1, got {value!r}")


def _one_of(name: str, value: Any, allowed: tuple[str, ...]) -> None:
    if not isinstance(value, str) or value not in allowed:
        raise ValueError(f"model {name} must be one of {allowed}, got {value!r}")


@dataclasses.dataclass(frozen=True)
class DMBNConfig:
    """Everything that defines a DMBN (hashable; validated when built).

    latent_dim: size of every R^m and of R; decoder_dense: width of the Dense on [R, t];
    modalities: ModalitySpecs in model order (sorted names: the columns of ``w`` and ``p``);
    shared_dense: one decoder Dense for all modalities (authors) or one each; std_param,
    dtype, upsample_conv, encoder_stem, conv_op: see the module doc.
    """

    latent_dim: int
    decoder_dense: int
    modalities: tuple[ModalitySpec, ...]
    shared_dense: bool = True
    std_param: str = "softplus"
    dtype: str = "float32"
    upsample_conv: str = "fused"
    encoder_stem: str = "direct"
    conv_op: str = "xla"

    def __post_init__(self) -> None:
        _positive_int("latent_dim", self.latent_dim)
        _positive_int("decoder_dense", self.decoder_dense)
        if not isinstance(self.shared_dense, bool):
            raise ValueError(f"model shared_dense must be a bool, got {self.shared_dense!r}")
        _one_of("std_param", self.std_param, STD_PARAMS)
        _one_of("dtype", self.dtype, MODEL_DTYPES)
        _one_of("upsample_conv", self.upsample_conv, UPSAMPLE_CONVS)
        _one_of("encoder_stem", self.encoder_stem, ENCODER_STEMS)
        _one_of("conv_op", self.conv_op, CONV_OPS)
        if not isinstance(self.modalities, tuple) or not self.modalities:
            raise ValueError("model modalities must be a non-empty tuple of ModalitySpecs")
        if not all(isinstance(s, ModalitySpec) for s in self.modalities):
            raise ValueError("model modalities must be ModalitySpecs")
        names = tuple(s.name for s in self.modalities)
        if names != tuple(sorted(set(names))):
            raise ValueError(f"model modalities must have distinct names in sorted order: {names}")

    @classmethod
    def from_config(cls, model_config: ml_collections.ConfigDict | Mapping) -> "DMBNConfig":
        """The typed config of a ``config.model`` ConfigDict (a run's or an old workdir's JSON:
        absent dtype / upsample_conv / encoder_stem / conv_op take their old defaults, a removed
        upsample_conv its replacement, ``OLD_UPSAMPLE_CONVS``)."""
        if isinstance(model_config, DMBNConfig):
            return model_config
        get = model_config.get
        upsample = get("upsample_conv", "fused")
        return cls(
            latent_dim=get("latent_dim"),
            decoder_dense=get("decoder_dense"),
            modalities=tuple(modality_specs_from_config(model_config).values()),
            shared_dense=get("shared_dense", True),
            std_param=get("std_param", "softplus"),
            dtype=get("dtype", "float32"),
            upsample_conv=OLD_UPSAMPLE_CONVS.get(upsample, upsample)
            if isinstance(upsample, str)
            else upsample,
            encoder_stem=get("encoder_stem", "direct"),
            conv_op=get("conv_op", "xla"),
        )

    @property
    def names(self) -> tuple[str, ...]:
        """Modality names in model order."""
        return tuple(s.name for s in self.modalities)

    @property
    def specs(self) -> dict[str, ModalitySpec]:
        """name -> ModalitySpec, in model order."""
        return {s.name: s for s in self.modalities}

    @property
    def compute_dtype(self) -> jnp.dtype:
        """Compute dtype of every Conv/Dense (parameters stay float32)."""
        return jnp.dtype(self.dtype)


def image_modality_config(
    image_size: int | tuple[int, int],
    channels: int = 3,
    *,
    encoder: Sequence[int] = PAPER_IMAGE_ENCODER,
    decoder: Sequence[int] = PAPER_IMAGE_DECODER,
    refine: Sequence[int] = PAPER_IMAGE_REFINE,
    loss_weight: float = 1.0,
    min_std: float = 0.01,
    encoder_out_relu: bool = False,
    loss_reduction: str = "sum",
) -> ml_collections.ConfigDict:
    """One image modality: conv encoder (one pool per stage) and upsampling decoder."""
    h, w = (image_size, image_size) if isinstance(image_size, int) else tuple(image_size)
    return ml_collections.ConfigDict(
        dict(
            shape=(int(h), int(w), int(channels)),
            kind="image",
            loss_weight=float(loss_weight),
            scale=1.0,
            min_std=float(min_std),
            loss_reduction=str(loss_reduction),
            encoder=dict(features=tuple(encoder), out_relu=bool(encoder_out_relu)),
            decoder=dict(features=tuple(decoder), refine=tuple(refine)),
        )
    )


def vector_modality_config(
    dim: int,
    *,
    scale: float | Sequence[float] = 1.0,
    encoder: Sequence[int] = PAPER_VECTOR_ENCODER,
    decoder: Sequence[int] = PAPER_VECTOR_DECODER,
    loss_weight: float = 0.01,
    min_std: float = 0.01,
    encoder_out_relu: bool = True,
    loss_reduction: str = "sum",
) -> ml_collections.ConfigDict:
    """One vector modality: MLP encoder (hidden layers then latent) and MLP decoder."""
    scale = float(scale) if isinstance(scale, int | float) else tuple(float(s) for s in scale)
    return ml_collections.ConfigDict(
        dict(
            shape=(int(dim),),
            kind="vector",
            loss_weight=float(loss_weight),
            scale=scale,
            min_std=float(min_std),
            loss_reduction=str(loss_reduction),
            encoder=dict(features=tuple(encoder), out_relu=bool(encoder_out_relu)),
            decoder=dict(features=tuple(decoder)),
        )
    )


def paper_model_config(image_size: int = 128) -> ml_collections.ConfigDict:
    """DMBN as in appendix B: image (image_size^2 x 3) + joint (7) modalities."""
    config = ml_collections.ConfigDict()
    config.latent_dim = 128
    config.decoder_dense = 1024
    config.shared_dense = True
    config.std_param = "softplus"
    config.dtype = "float32"
    config.upsample_conv = "fused"
    config.encoder_stem = "direct"
    config.modalities = ml_collections.ConfigDict()
    config.modalities.image = image_modality_config(image_size, loss_weight=1.0)
    config.modalities.joint = vector_modality_config(7, scale=PAPER_JOINT_SCALE, loss_weight=0.01)
    return config


def tiny_model_config(
    image_size: int = 64,
    *,
    stages: int = 6,
    latent_dim: int = 8,
    decoder_dense: int = 32,
    conv: int = 4,
    hidden: int = 8,
    shared_dense: bool = True,
    std_param: str = "softplus",
    dtype: str = "float32",
    upsample_conv: str = "fused",
    encoder_stem: str = "direct",
) -> ml_collections.ConfigDict:
    """Paper structure with tiny widths; ``stages`` conv stages (image_size % 2**stages == 0)."""
    config = ml_collections.ConfigDict()
    config.latent_dim = latent_dim
    config.decoder_dense = decoder_dense
    config.shared_dense = shared_dense
    config.std_param = std_param
    config.dtype = dtype
    config.upsample_conv = upsample_conv
    config.encoder_stem = encoder_stem
    config.modalities = ml_collections.ConfigDict()
    config.modalities.image = image_modality_config(
        image_size, encoder=(conv,) * stages, decoder=(conv,) * stages, refine=(conv, conv)
    )
    config.modalities.joint = vector_modality_config(
        7, scale=PAPER_JOINT_SCALE, encoder=(hidden, hidden), decoder=(hidden, hidden)
    )
    return config
