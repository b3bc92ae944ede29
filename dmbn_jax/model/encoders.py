"""Per-observation encoders E^m: (t, S^m_t) -> R^m_t (appendix B, tables 5-6).

Kernels use Glorot-uniform init and zero biases (Keras defaults, as in the authors' code).
"""

import flax.linen as nn
import jax.numpy as jnp

from dmbn_jax.model.modalities import ModalitySpec

KERNEL_INIT = nn.initializers.glorot_uniform()


class ImageEncoder(nn.Module):
    """[t, RGB] -> latent. Stages of Conv3x3 + ReLU + MaxPool2x2, flatten, Dense.

    The time is a constant plane prepended as channel 0 (authors' layout), so the first
    conv sees C + 1 channels.
    """

    spec: ModalitySpec
    latent_dim: int

    @nn.compact
    def __call__(self, x: jnp.ndarray, t: jnp.ndarray) -> jnp.ndarray:
        """x: [B, H, W, C] in [0, 1], t: [B] -> [B, latent_dim]."""
        plane = jnp.broadcast_to(t[:, None, None, None], (*x.shape[:3], 1)).astype(x.dtype)
        h = jnp.concatenate([plane, x], axis=-1)
        for i, ch in enumerate(self.spec.encoder_features):
            h = nn.Conv(ch, (3, 3), padding="SAME", kernel_init=KERNEL_INIT, name=f"conv{i}")(h)
            h = nn.max_pool(nn.relu(h), (2, 2), strides=(2, 2))
        h = h.reshape(h.shape[0], -1)
        h = nn.Dense(self.latent_dim, kernel_init=KERNEL_INIT, name="out")(h)
        return nn.relu(h) if self.spec.encoder_out_relu else h


class VectorEncoder(nn.Module):
    """[t, x] -> latent. Dense + ReLU hidden layers, then Dense latent (+ ReLU per config)."""

    spec: ModalitySpec
    latent_dim: int

    @nn.compact
    def __call__(self, x: jnp.ndarray, t: jnp.ndarray) -> jnp.ndarray:
        """x: [B, *shape], t: [B] -> [B, latent_dim]."""
        h = jnp.concatenate([t[:, None].astype(x.dtype), x.reshape(x.shape[0], -1)], axis=-1)
        for i, width in enumerate(self.spec.encoder_features):
            h = nn.relu(nn.Dense(width, kernel_init=KERNEL_INIT, name=f"dense{i}")(h))
        h = nn.Dense(self.latent_dim, kernel_init=KERNEL_INIT, name="out")(h)
        return nn.relu(h) if self.spec.encoder_out_relu else h


def make_encoder(spec: ModalitySpec, latent_dim: int) -> nn.Module:
    """The encoder for ``spec.kind`` (unbound; named by the attribute it is assigned to)."""
    cls = {"image": ImageEncoder, "vector": VectorEncoder}[spec.kind]
    return cls(spec=spec, latent_dim=latent_dim)
