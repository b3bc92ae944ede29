"""Space-to-depth (s2d) convolutions: a full-resolution 3x3 conv computed at half resolution.

A map [B, 2H, 2W, C] in s2d layout is [B, H, W, 4C]: each 2x2 pixel block's phases as channels,
ordered (row phase, column phase, channel). A 3x3 'SAME' conv of the full map is one 3x3 'SAME'
conv of its s2d layout with a [3, 3, 4 C_in, 4 C_out] kernel made from the 3x3 kernel (most of
it zeros): 4x the multiply-adds, but a quarter of the positions and 4x the channels, which
matrix units (tensor cores) use far better when C is small (6-32), and the layout change
itself is one reshape/transpose. Used by the image decoder's full-resolution layers and the
image encoder's first stage (config.model.upsample_conv / encoder_stem = 's2d').
"""

import jax
import jax.numpy as jnp
import numpy as np


def space_to_depth(x: jnp.ndarray) -> jnp.ndarray:
    """[B, 2H, 2W, C] -> [B, H, W, 4C], channels ordered (row phase, column phase, channel)."""
    b, h, w, c = x.shape
    x = x.reshape(b, h // 2, 2, w // 2, 2, c).transpose(0, 1, 3, 2, 4, 5)
    return x.reshape(b, h // 2, w // 2, 4 * c)


def depth_to_space(x: jnp.ndarray) -> jnp.ndarray:
    """Inverse of ``space_to_depth``: [B, H, W, 4C] -> [B, 2H, 2W, C]."""
    b, h, w, c4 = x.shape
    x = x.reshape(b, h, w, 2, 2, c4 // 4).transpose(0, 1, 3, 2, 4, 5)
    return x.reshape(b, 2 * h, 2 * w, c4 // 4)


# Full-res row 2i + a + d (d in -1..1) is half-res row i + u, phase q, with 2u + q = a + d:
# _S2D_TAPS[u + 1, q, a, d + 1] = 1 selects, for output phase a, the 3x3 tap d that half-res
# offset u and input phase q stand for (one 3x3 conv at half res covers every phase's window).
_S2D_TAPS = np.zeros((3, 2, 2, 3), np.float32)
for _u in (-1, 0, 1):
    for _q in (0, 1):
        for _a in (0, 1):
            if -1 <= 2 * _u + _q - _a <= 1:
                _S2D_TAPS[_u + 1, _q, _a, 2 * _u + _q - _a + 1] = 1.0


def s2d_kernel(kernel: jnp.ndarray) -> jnp.ndarray:
    """3x3 kernel [3, 3, I, O] -> [3, 3, 4I, 4O] acting on space-to-depth maps.

    conv3x3_same(space_to_depth(x), s2d_kernel(k)) == space_to_depth(conv3x3_same(x, k)).
    """
    k = jnp.einsum("uqad,vpcx,dxio->uvqpiaco", _S2D_TAPS, _S2D_TAPS, kernel)
    return k.reshape(3, 3, 4 * kernel.shape[2], 4 * kernel.shape[3])


def s2d_upsample_kernel(kernel: jnp.ndarray) -> jnp.ndarray:
    """3x3 kernel [3, 3, I, O] -> [3, 3, I, 4O]: conv3x3_same of the half-res x gives
    space_to_depth(conv3x3_same(upsample2x(x), k)) (every input phase of an upsampled map is x).
    """
    k = jnp.einsum("uqad,vpcx,dxio->uviaco", _S2D_TAPS, _S2D_TAPS, kernel)
    return k.reshape(3, 3, kernel.shape[2], 4 * kernel.shape[3])


def conv3x3_same(x: jnp.ndarray, kernel: jnp.ndarray) -> jnp.ndarray:
    """3x3 'SAME' (zero padded) convolution, NHWC x HWIO, no bias."""
    return jax.lax.conv_general_dilated(
        x, kernel, (1, 1), "SAME", dimension_numbers=("NHWC", "HWIO", "NHWC")
    )
