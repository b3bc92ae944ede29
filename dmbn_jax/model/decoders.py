"""Decoders Q^m: [R, t_target] -> (mean, std) per modality (appendix B, tables 7-8).

The Dense + ReLU on [R, t] (``DecoderTrunk``) is shared by all decoders when
``config.model.shared_dense`` (authors' code), else each decoder owns one.

Std parameterisation (``config.model.std_param``), applied to the raw network output, with the
per-modality floor ``min_std`` (model units):
- 'softplus' (default): std = min_std + softplus(raw). Any std in (min_std, inf) is reachable.
- 'authors': image std = min_std + softplus(sigmoid(raw)), vector std = min_std + softplus(raw),
  as in the authors' code when min_std = 0. The image std is then stuck in about
  (0.69, 1.31) + min_std and carries almost no information.
Image means are sigmoid(raw) in [0, 1]; vector means are linear.

Layers compute in ``dtype`` (``config.model.dtype``) with float32 parameters; the raw output is
cast to float32 before the mean/std nonlinearities, so means and stds are always float32.
"""

from typing import Any

import flax.linen as nn
import jax.numpy as jnp

from dmbn_jax.model.encoders import layer_kwargs
from dmbn_jax.model.modalities import ModalitySpec


def std_from_raw(raw: jnp.ndarray, kind: str, min_std: float, std_param: str) -> jnp.ndarray:
    """Raw network output -> std (see module docstring)."""
    if std_param == "softplus":
        return min_std + nn.softplus(raw)
    if std_param == "authors":
        return min_std + nn.softplus(nn.sigmoid(raw) if kind == "image" else raw)
    raise ValueError(f"std_param must be 'softplus' or 'authors', got {std_param!r}")


class DecoderTrunk(nn.Module):
    """[R, t] -> Dense + ReLU (1024 in the paper)."""

    features: int
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, h: jnp.ndarray) -> jnp.ndarray:
        """h: [B, latent + 1] -> [B, features] (in ``dtype``)."""
        return nn.relu(nn.Dense(self.features, name="dense", **layer_kwargs(self.dtype))(h))


def _upsample2x(x: jnp.ndarray) -> jnp.ndarray:
    """Nearest-neighbour 2x upsampling (Keras UpSampling2D default). [B,H,W,C] -> [B,2H,2W,C]."""
    return jnp.repeat(jnp.repeat(x, 2, axis=1), 2, axis=2)


class ImageDecoder(nn.Module):
    """Trunk features -> reshape (H/2^n, W/2^n, D/(H W/4^n)), n x (Conv3x3 + ReLU + UpSample2x2),
    refine Conv3x3 + ReLU, Conv3x3 -> 2C channels (C means, C std params)."""

    spec: ModalitySpec
    std_param: str
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, h: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
        """h: [B, D] -> (mean, std) each [B, H, W, C]."""
        height, width, channels = self.spec.shape
        n = len(self.spec.decoder_features)
        h0, w0 = height // 2**n, width // 2**n
        if h.shape[-1] % (h0 * w0):
            raise ValueError(
                f"modality {self.spec.name!r}: decoder_dense {h.shape[-1]} is not divisible by "
                f"the start grid {h0}x{w0} of a {n}-stage image decoder"
            )
        x = h.reshape(h.shape[0], h0, w0, h.shape[-1] // (h0 * w0))
        kw = layer_kwargs(self.dtype)
        for i, ch in enumerate(self.spec.decoder_features):
            x = nn.Conv(ch, (3, 3), padding="SAME", name=f"up{i}", **kw)(x)
            x = _upsample2x(nn.relu(x))
        for i, ch in enumerate(self.spec.decoder_refine):
            x = nn.relu(nn.Conv(ch, (3, 3), padding="SAME", name=f"refine{i}", **kw)(x))
        x = nn.Conv(2 * channels, (3, 3), padding="SAME", name="out", **kw)(x).astype(jnp.float32)
        mean = nn.sigmoid(x[..., :channels])
        std = std_from_raw(x[..., channels:], "image", self.spec.min_std, self.std_param)
        return mean, std


class VectorDecoder(nn.Module):
    """Trunk features -> Dense + ReLU hidden layers -> Dense 2D (D means, D std params)."""

    spec: ModalitySpec
    std_param: str
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, h: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
        """h: [B, F] -> (mean, std) each [B, *shape]."""
        for i, width in enumerate(self.spec.decoder_features):
            h = nn.relu(nn.Dense(width, name=f"dense{i}", **layer_kwargs(self.dtype))(h))
        d = self.spec.size
        out = nn.Dense(2 * d, name="out", **layer_kwargs(self.dtype))(h).astype(jnp.float32)
        mean = out[:, :d].reshape(-1, *self.spec.shape)
        raw = out[:, d:].reshape(-1, *self.spec.shape)
        return mean, std_from_raw(raw, "vector", self.spec.min_std, self.std_param)


def make_decoder(spec: ModalitySpec, std_param: str, dtype: Any = jnp.float32) -> nn.Module:
    """The decoder head for ``spec.kind`` (unbound; named by the attribute it is assigned to)."""
    cls = {"image": ImageDecoder, "vector": VectorDecoder}[spec.kind]
    return cls(spec=spec, std_param=std_param, dtype=dtype)
