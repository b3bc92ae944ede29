"""Space-to-depth (s2d) convolutions: a full-resolution 3x3 conv computed at half resolution.

A map [B, 2H, 2W, C] in s2d layout is [B, H, W, 4C]: each 2x2 pixel block's phases as channels,
ordered (row phase, column phase, channel). A 3x3 'SAME' conv of the full map is one 3x3 'SAME'
conv of its s2d layout with a [3, 3, 4 C_in, 4 C_out] kernel made from the 3x3 kernel (most of
it zeros): 4x the multiply-adds, but a quarter of the positions and 4x the channels, which
matrix units (tensor cores) use far better when C is small (6-32), and the layout change
itself is one reshape/transpose. Used by the image decoder's full-resolution layers and the
image encoder's first stage (config.model.upsample_conv / encoder_stem = 's2d').
"""

import jax.numpy as jnp
import numpy as np

from dmbn_jax.model.conv import conv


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
_S2D_TAPS = np.zeros((3, 2, 2, 3), np.int32)
for _u in (-1, 0, 1):
    for _q in (0, 1):
        for _a in (0, 1):
            if -1 <= 2 * _u + _q - _a <= 1:
                _S2D_TAPS[_u + 1, _q, _a, 2 * _u + _q - _a + 1] = 1


def tap_index(weights: np.ndarray) -> np.ndarray:
    """0/1 weights [..., 3, 3] over a 3x3 kernel's taps -> int32 [..., T]: the taps each entry
    sums, as indices into the 9 taps (row-major), padded with 9 (a zero tap)."""
    w = np.asarray(weights).reshape(*weights.shape[:-2], 9)
    idx = np.full((*w.shape[:-1], max(int(w.sum(-1).max()), 1)), 9, np.int32)
    for pos in np.ndindex(w.shape[:-1]):
        taps = np.flatnonzero(w[pos])
        idx[pos][: taps.size] = taps
    return idx


def tap_sums(kernel: jnp.ndarray, index: np.ndarray) -> jnp.ndarray:
    """kernel [3, 3, I, O], index [..., T] (``tap_index``) -> [..., I, O]: sums of taps.

    A gather and a sum, not an einsum: no float32 dot of the parameters in a 16-bit step, and
    exact (each entry adds its few taps in the kernel's dtype)."""
    i, o = kernel.shape[2:]
    taps = jnp.concatenate([kernel.reshape(9, i, o), jnp.zeros((1, i, o), kernel.dtype)])
    return jnp.sum(taps[index], axis=-3)


# tap_index of the s2d kernel, [u, v, q, p, a, c, T] and of the upsampling one [u, v, a, c, T]
# (an upsampled map's input phases q, p are all x: their taps add up).
_S2D_WEIGHTS = np.einsum("uqad,vpcx->uvqpacdx", _S2D_TAPS, _S2D_TAPS)
_S2D_INDEX = tap_index(_S2D_WEIGHTS)
_S2D_UPSAMPLE_INDEX = tap_index(_S2D_WEIGHTS.sum(axis=(2, 3)))


def s2d_kernel(kernel: jnp.ndarray) -> jnp.ndarray:
    """3x3 kernel [3, 3, I, O] -> [3, 3, 4I, 4O] acting on space-to-depth maps.

    conv3x3_same(space_to_depth(x), s2d_kernel(k)) == space_to_depth(conv3x3_same(x, k)).
    """
    i, o = kernel.shape[2:]
    k = tap_sums(kernel, _S2D_INDEX)  # [u, v, q, p, a, c, I, O]
    return k.transpose(0, 1, 2, 3, 6, 4, 5, 7).reshape(3, 3, 4 * i, 4 * o)


def s2d_upsample_kernel(kernel: jnp.ndarray) -> jnp.ndarray:
    """3x3 kernel [3, 3, I, O] -> [3, 3, I, 4O]: conv3x3_same of the half-res x gives
    space_to_depth(conv3x3_same(upsample2x(x), k)) (every input phase of an upsampled map is x).
    """
    i, o = kernel.shape[2:]
    k = tap_sums(kernel, _S2D_UPSAMPLE_INDEX)  # [u, v, a, c, I, O]
    return k.transpose(0, 1, 4, 2, 3, 5).reshape(3, 3, i, 4 * o)


def conv3x3_same(x: jnp.ndarray, kernel: jnp.ndarray, op: str = "xla") -> jnp.ndarray:
    """3x3 'SAME' (zero padded) convolution, NHWC x HWIO, no bias (``op``: model/conv.py)."""
    return conv(x, kernel, "SAME", op)
