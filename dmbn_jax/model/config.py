"""Model configs: the paper's DMBN (appendix B tables) and tiny variants for tests.

Layout of ``config.model`` (the ConfigDict passed to ``DMBN``):

- ``latent_dim`` (int): size of every modality's representation R^m and of R (128).
- ``decoder_dense`` (int): width of the Dense + ReLU on [R, t_target] (1024).
- ``shared_dense`` (bool): True (authors' code) = one Dense shared by all decoders;
  False = one per decoder (the paper's tables draw it inside each decoder).
- ``std_param`` ('softplus' | 'authors' | 'fixed'): how the std is made from the raw output,
  see ``dmbn_jax.model.decoders``.
- ``dtype`` ('float32' | 'bfloat16', default 'float32' when absent): compute dtype of every
  Conv/Dense; parameters, the aggregation/blending (Eq. 2-3) and the outputs stay float32.
- ``upsample_conv`` ('fused' | 'direct' | 's2d', default 'fused' when absent): how the image
  decoder computes a conv of an upsampled map ('s2d': and the full-resolution layers in
  space-to-depth layout); same parameters and values, see
  ``dmbn_jax.model.decoders``.
- ``encoder_stem`` ('direct' | 's2d', default 'direct' when absent): how the image encoder
  computes its first conv + pool; same parameters and values, see ``dmbn_jax.model.encoders``.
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

from collections.abc import Sequence

import jax.numpy as jnp
import ml_collections

PAPER_IMAGE_ENCODER = (32, 64, 64, 128, 128, 256)
PAPER_IMAGE_DECODER = (256, 128, 128, 64, 64, 32)
PAPER_IMAGE_REFINE = (16, 8)
PAPER_VECTOR_ENCODER = (32, 64, 64, 128, 128, 256)
PAPER_VECTOR_DECODER = (512, 216, 128, 32)
# The authors multiply the hand-opening column (last of 7) by 10 before training.
PAPER_JOINT_SCALE = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 10.0)
# Allowed ``config.model.dtype`` values (compute dtype of convolutions and dense layers).
MODEL_DTYPES = ("float32", "bfloat16")
# Allowed ``config.model.upsample_conv`` values (see dmbn_jax.model.decoders).
UPSAMPLE_CONVS = ("fused", "direct", "s2d")
# Allowed ``config.model.encoder_stem`` values (see dmbn_jax.model.encoders).
ENCODER_STEMS = ("direct", "s2d")


def compute_dtype(config: ml_collections.ConfigDict) -> jnp.dtype:
    """``config.model.dtype`` as a jnp dtype; float32 when the key is absent (old configs)."""
    name = config.get("dtype", "float32")
    if not isinstance(name, str) or name not in MODEL_DTYPES:
        raise ValueError(f"model dtype must be one of {MODEL_DTYPES}, got {name!r}")
    return jnp.dtype(name)


def encoder_stem_impl(config: ml_collections.ConfigDict) -> str:
    """``config.model.encoder_stem``; 'direct' when the key is absent (old configs)."""
    name = config.get("encoder_stem", "direct")
    if name not in ENCODER_STEMS:
        raise ValueError(f"model encoder_stem must be one of {ENCODER_STEMS}, got {name!r}")
    return name


def upsample_conv_impl(config: ml_collections.ConfigDict) -> str:
    """``config.model.upsample_conv``; 'fused' when the key is absent (old configs)."""
    name = config.get("upsample_conv", "fused")
    if name not in UPSAMPLE_CONVS:
        raise ValueError(f"model upsample_conv must be one of {UPSAMPLE_CONVS}, got {name!r}")
    return name


def check_model_options(config: ml_collections.ConfigDict) -> None:
    """ValueError naming the first bad dtype / upsample_conv / encoder_stem of ``config.model``."""
    for check in (compute_dtype, upsample_conv_impl, encoder_stem_impl):
        check(config)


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
