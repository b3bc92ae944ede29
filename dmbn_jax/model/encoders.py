"""Per-observation encoders E^m: (t, S^m_t) -> R^m_t (appendix B, tables 5-6).

Kernels use Glorot-uniform init and zero biases (Keras defaults, as in the authors' code).
Layers compute in ``dtype`` (``config.model.dtype``) with float32 parameters; latents are
returned as float32 so the aggregation and blending (Eq. 2-3) stay float32.

``config.model.encoder_stem`` ('direct' default | 's2d'): the image encoder's first
conv + ReLU + 2x2 max-pool as written, or in space-to-depth layout (``S2DConv``: same
parameters and values; the 4-channel input conv becomes a 16 -> 4 x C_out conv at half
resolution, see ``dmbn_jax.model.s2d``).
"""

from typing import Any

import flax.linen as nn
import jax.numpy as jnp

from dmbn_jax.model.conv import conv_general_dilated
from dmbn_jax.model.modalities import ModalitySpec
from dmbn_jax.model.s2d import conv3x3_same, s2d_kernel, space_to_depth

KERNEL_INIT = nn.initializers.glorot_uniform()


def layer_kwargs(dtype: Any) -> dict[str, Any]:
    """Shared nn.Conv / nn.Dense arguments: Keras init, ``dtype`` compute, float32 params."""
    return dict(kernel_init=KERNEL_INIT, dtype=dtype, param_dtype=jnp.float32)


def conv3x3(features: int, name: str, dtype: Any, op: str) -> nn.Conv:
    """An nn.Conv 3x3 'SAME' computed by ``op`` (dmbn_jax.model.conv)."""
    kw = layer_kwargs(dtype)
    return nn.Conv(features, (3, 3), padding="SAME", name=name,
                   conv_general_dilated=conv_general_dilated(op), **kw)  # fmt: skip


class S2DConv(nn.Module):
    """Conv3x3 'SAME' (nn.Conv's parameters and init) of a map in space-to-depth layout.

    x: [B, H, W, 4 I] -> [B, H, W, 4 features], the s2d layout of the full-resolution conv.
    """

    features: int
    dtype: Any = jnp.float32
    conv_op: str = "xla"

    @nn.compact
    def __call__(self, x: jnp.ndarray) -> jnp.ndarray:
        shape = (3, 3, x.shape[-1] // 4, self.features)
        kernel = self.param("kernel", KERNEL_INIT, shape, jnp.float32)
        bias = self.param("bias", nn.initializers.zeros, (self.features,), jnp.float32)
        k = s2d_kernel(kernel).astype(self.dtype)
        y = conv3x3_same(x.astype(self.dtype), k, self.conv_op)
        return y + jnp.tile(bias, 4).astype(self.dtype)


class ImageEncoder(nn.Module):
    """[t, RGB] -> latent. Stages of Conv3x3 + ReLU + MaxPool2x2, flatten, Dense.

    The time is a constant plane prepended as channel 0 (authors' layout), so the first
    conv sees C + 1 channels.
    """

    spec: ModalitySpec
    latent_dim: int
    dtype: Any = jnp.float32
    stem: str = "direct"
    conv_op: str = "xla"

    @nn.compact
    def __call__(self, x: jnp.ndarray, t: jnp.ndarray) -> jnp.ndarray:
        """x: [B, H, W, C] in [0, 1], t: [B] -> [B, latent_dim]."""
        plane = jnp.broadcast_to(t[:, None, None, None], (*x.shape[:3], 1)).astype(x.dtype)
        h = jnp.concatenate([plane, x], axis=-1)
        for i, ch in enumerate(self.spec.encoder_features):
            if i == 0 and self.stem == "s2d":
                # The 2x2 pooling windows are exactly the s2d phases: the pool is a max over them.
                conv0 = S2DConv(ch, self.dtype, self.conv_op, name="conv0")
                h = nn.relu(conv0(space_to_depth(h)))
                h = jnp.max(h.reshape(*h.shape[:3], 4, ch), axis=3)
                continue
            h = conv3x3(ch, f"conv{i}", self.dtype, self.conv_op)(h)
            h = nn.max_pool(nn.relu(h), (2, 2), strides=(2, 2))
        h = h.reshape(h.shape[0], -1)
        h = nn.Dense(self.latent_dim, name="out", **layer_kwargs(self.dtype))(h)
        h = nn.relu(h) if self.spec.encoder_out_relu else h
        return h.astype(jnp.float32)


class VectorEncoder(nn.Module):
    """[t, x] -> latent. Dense + ReLU hidden layers, then Dense latent (+ ReLU per config)."""

    spec: ModalitySpec
    latent_dim: int
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x: jnp.ndarray, t: jnp.ndarray) -> jnp.ndarray:
        """x: [B, *shape], t: [B] -> [B, latent_dim]."""
        h = jnp.concatenate([t[:, None].astype(x.dtype), x.reshape(x.shape[0], -1)], axis=-1)
        for i, width in enumerate(self.spec.encoder_features):
            h = nn.relu(nn.Dense(width, name=f"dense{i}", **layer_kwargs(self.dtype))(h))
        h = nn.Dense(self.latent_dim, name="out", **layer_kwargs(self.dtype))(h)
        h = nn.relu(h) if self.spec.encoder_out_relu else h
        return h.astype(jnp.float32)


def make_encoder(
    spec: ModalitySpec,
    latent_dim: int,
    dtype: Any = jnp.float32,
    stem: str = "direct",
    conv_op: str = "xla",
) -> nn.Module:
    """The encoder for ``spec.kind`` (unbound; named by the attribute it is assigned to).

    stem ('direct' | 's2d'): how an image encoder computes its first conv + pool; conv_op:
    how its convs are computed (dmbn_jax.model.conv).
    """
    if spec.kind == "image":
        return ImageEncoder(
            spec=spec, latent_dim=latent_dim, dtype=dtype, stem=stem, conv_op=conv_op
        )
    return VectorEncoder(spec=spec, latent_dim=latent_dim, dtype=dtype)
