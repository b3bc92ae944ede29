"""Decoders Q^m: [R, t_target] -> (mean, std) per modality (appendix B, tables 7-8).

The Dense + ReLU on [R, t] (``DecoderTrunk``) is shared by all decoders when
``config.model.shared_dense`` (authors' code), else each decoder owns one.

Std parameterisation (``config.model.std_param``), applied to the raw network output, with the
per-modality floor ``min_std`` (model units):
- 'softplus' (default): std = min_std + softplus(raw). Any std in (min_std, inf) is reachable.
- 'authors': image std = min_std + softplus(sigmoid(raw)), vector std = min_std + softplus(raw),
  as in the authors' code when min_std = 0. The image std is then stuck in about
  (0.69, 1.31) + min_std and carries almost no information. It also makes training collapse
  (measured, see experiments/configs/quickstart.py): every residual is below the smallest
  reachable std, so the NLL always asks for a smaller one, its gradient never changes sign,
  Adam turns that into full-size steps on the shared decoder layers, and within ~50 steps the
  mean's sigmoid saturates everywhere (black frames, zero gradient).
- 'fixed': image std = 1 (the raw std output is unused), so the image NLL is half the squared
  error plus a constant: the near-uniform pixel weighting the authors' std gives, without its
  runaway gradient. Vector std as 'softplus'.
Image means are sigmoid(raw) in [0, 1]; vector means are linear.

Layers compute in ``dtype`` (``config.model.dtype``) with float32 parameters; the raw output is
cast to float32 before the mean/std nonlinearities, so means and stds are always float32.

Upsampling (``config.model.upsample_conv``): every image-decoder conv after a nearest 2x
upsampling is conv3x3(upsample(x)). 'fused' (default) computes exactly that on the low-res x:
each output pixel's phase (row and column parity) sees a 2x2 low-res window, whose weights are
sums of the 3x3 kernel's taps, so one 2x2 conv with 4 x C_out channels followed by an
interleave gives the same values (up to float rounding) with 16/36 of the multiply-adds and
without materialising the upsampled tensor: the fastest on CPUs.
's2d' keeps every full-resolution map in space-to-depth layout ([B, H/2, W/2, 4 C]: the 2x2
phases of each pixel block as channels, order (row phase, column phase, channel)): the conv of
the last upsampled map is one 3x3 conv of the half-resolution input to 4 x C_out channels, and
each later full-resolution conv is one 3x3 conv at half resolution with 4x the channels whose
kernel is made from the 3x3 kernel (``s2d_kernel``). That is 4x the multiply-adds of those
convs, but with channel counts (32-64 instead of 6-16) that accelerators' matrix units use
well and a quarter of the positions; the result is brought back to [B, H, W, 2C] once, before
the mean/std. Earlier upsamplings upsample, then convolve ('direct', no longer a choice of its
own). The fastest on GPUs (BUILD.md, "Convolution paths").
All keep the same parameters (``kernel`` [3, 3, C_in, C_out], ``bias``), so checkpoints work
with any.
"""

from typing import Any

import flax.linen as nn
import jax.numpy as jnp
import numpy as np

from dmbn_jax.model.conv import conv
from dmbn_jax.model.encoders import KERNEL_INIT, S2DConv, conv3x3, layer_kwargs
from dmbn_jax.model.modalities import ModalitySpec
from dmbn_jax.model.s2d import (
    conv3x3_same,
    depth_to_space,
    s2d_upsample_kernel,
    tap_index,
    tap_sums,
)


def std_from_raw(raw: jnp.ndarray, kind: str, min_std: float, std_param: str) -> jnp.ndarray:
    """Raw network output -> std (see module docstring)."""
    if std_param == "softplus":
        return min_std + nn.softplus(raw)
    if std_param == "authors":
        return min_std + nn.softplus(nn.sigmoid(raw) if kind == "image" else raw)
    if std_param == "fixed":
        return jnp.ones_like(raw) if kind == "image" else min_std + nn.softplus(raw)
    raise ValueError(f"std_param must be 'softplus', 'authors' or 'fixed', got {std_param!r}")


class DecoderTrunk(nn.Module):
    """[R, t] -> Dense + ReLU (1024 in the paper)."""

    features: int
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, h: jnp.ndarray) -> jnp.ndarray:
        """h: [B, latent + 1] -> [B, features] (in ``dtype``)."""
        return nn.relu(nn.Dense(self.features, name="dense", **layer_kwargs(self.dtype))(h))


def upsample2x(x: jnp.ndarray) -> jnp.ndarray:
    """Nearest-neighbour 2x upsampling (Keras UpSampling2D default). [B,H,W,C] -> [B,2H,2W,C]."""
    return jnp.repeat(jnp.repeat(x, 2, axis=1), 2, axis=2)


# Along one axis, output row 2i + a of conv3x3(upsample(x)) (zero 'SAME' padding) is
# k0 x[i-1] + (k1 + k2) x[i] for a = 0 and (k0 + k1) x[i] + k2 x[i+1] for a = 1: rows of
# _PHASE_TAPS[a] map the 3 kernel taps onto the 2 low-res taps of the window starting at i + a - 1.
# numpy, not jnp: importing the model must not start a JAX backend (jax.distributed comes first).
_PHASE_TAPS = np.array([[[1, 0, 0], [0, 1, 1]], [[1, 1, 0], [0, 0, 1]]], np.int32)
_PHASE_INDEX = tap_index(np.einsum("auy,bvx->uvabyx", _PHASE_TAPS, _PHASE_TAPS))


def phase_kernel(kernel: jnp.ndarray) -> jnp.ndarray:
    """3x3 kernel [3, 3, I, O] -> 2x2 kernel [2, 2, I, 4 O] (output channels ordered a, b, o)."""
    i, o = kernel.shape[2:]
    k = tap_sums(kernel, _PHASE_INDEX)  # [u, v, a, b, I, O]
    return k.transpose(0, 1, 4, 2, 3, 5).reshape(2, 2, i, 4 * o)


def upsample_conv(x: jnp.ndarray, kernel: jnp.ndarray, op: str = "xla") -> jnp.ndarray:
    """conv3x3_same(upsample2x(x), kernel) without the upsampled tensor (bias not included).

    x: [B, H, W, I], kernel: [3, 3, I, O] (same dtype) -> [B, 2H, 2W, O]; op: how the conv is
    computed (dmbn_jax.model.conv).
    """
    b, h, w, _ = x.shape
    o = kernel.shape[-1]
    xp = jnp.pad(x, ((0, 0), (1, 1), (1, 1), (0, 0)))
    k = phase_kernel(kernel).astype(x.dtype)
    y = conv(xp, k, "VALID", op).reshape(b, h + 1, w + 1, 2, 2, o)
    # Phase (a, b) of output pixel (i, j) is window (i + a, j + b) of the 2x2 conv.
    rows = [jnp.stack([y[:, a : a + h, c : c + w, a, c] for c in (0, 1)], axis=3) for a in (0, 1)]
    return jnp.stack(rows, axis=2).reshape(
        b, 2 * h, 2 * w, o
    )  # [B, H, 2, W, 2, O] -> [B, 2H, 2W, O]


class UpsampleConv(nn.Module):
    """Conv3x3 'SAME' of the nearest 2x upsampled input, with nn.Conv's parameters and init.

    impl: 'fused' (``upsample_conv``), 'direct' (upsample, then convolve: the s2d decoder's
    low-resolution layers) or 's2d' (the result in space-to-depth layout, [B, H, W, 4
    features]).
    """

    features: int
    impl: str = "fused"
    dtype: Any = jnp.float32
    conv_op: str = "xla"

    @nn.compact
    def __call__(self, x: jnp.ndarray) -> jnp.ndarray:
        """x: [B, H, W, I] -> [B, 2H, 2W, features] (in ``dtype``)."""
        kernel = self.param("kernel", KERNEL_INIT, (3, 3, x.shape[-1], self.features), jnp.float32)
        bias = self.param("bias", nn.initializers.zeros, (self.features,), jnp.float32)
        x = x.astype(self.dtype)
        if self.impl == "s2d":
            y = conv3x3_same(x, s2d_upsample_kernel(kernel).astype(self.dtype), self.conv_op)
            return y + jnp.tile(bias, 4).astype(self.dtype)
        kernel = kernel.astype(self.dtype)
        y = (
            conv3x3_same(upsample2x(x), kernel, self.conv_op)
            if self.impl == "direct"
            else upsample_conv(x, kernel, self.conv_op)
        )
        return y + bias.astype(self.dtype)


class ImageDecoder(nn.Module):
    """Trunk features -> reshape (H/2^n, W/2^n, D/(H W/4^n)), n x (Conv3x3 + ReLU + UpSample2x2),
    refine Conv3x3 + ReLU, Conv3x3 -> 2C channels (C means, C std params)."""

    spec: ModalitySpec
    std_param: str
    dtype: Any = jnp.float32
    upsample_conv: str = "fused"
    conv_op: str = "xla"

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
        op = self.conv_op
        # (name, channels) per conv; convs 1..n each follow an upsampling (the n-th is the first
        # at full resolution). ReLU commutes with the upsampling, so it runs at low res.
        layers = [(f"up{i}", ch) for i, ch in enumerate(self.spec.decoder_features)]
        layers += [(f"refine{i}", ch) for i, ch in enumerate(self.spec.decoder_refine)]
        layers.append(("out", 2 * channels))
        s2d = self.upsample_conv == "s2d" and n > 0  # no upsampling: nothing at full res
        for i, (name, ch) in enumerate(layers):
            if 1 <= i <= n:
                impl = "s2d" if s2d and i == n else ("direct" if s2d else self.upsample_conv)
                x = UpsampleConv(ch, impl, self.dtype, op, name=name)(x)
            elif s2d and i > n:
                x = S2DConv(ch, self.dtype, op, name=name)(x)
            else:
                x = conv3x3(ch, name, self.dtype, op)(x)
            if name != "out":
                x = nn.relu(x)
        x = depth_to_space(x) if s2d else x
        x = x.astype(jnp.float32)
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


def make_decoder(
    spec: ModalitySpec,
    std_param: str,
    dtype: Any = jnp.float32,
    upsample_conv: str = "fused",
    conv_op: str = "xla",
) -> nn.Module:
    """The decoder head for ``spec.kind`` (unbound; named by the attribute it is assigned to)."""
    if spec.kind == "image":
        return ImageDecoder(spec, std_param, dtype, upsample_conv, conv_op)
    return VectorDecoder(spec=spec, std_param=std_param, dtype=dtype)
