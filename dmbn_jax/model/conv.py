"""How every stride-1 convolution of the model is computed (``config.model.conv_op``).

- 'xla' (default): ``lax.conv_general_dilated`` (cuDNN on GPUs, oneDNN/Eigen on CPUs).
- 'gemm': the kh x kw shifted windows of the (padded) input stacked on the channel axis, then
  one matrix product with the [kh kw I, O] kernel. Same parameters and values (up to float
  rounding). Its reason is a seed axis: vmapped over stacked parameters (training/dmbn/
  multi_seed.py), 'xla' becomes a grouped convolution (and its kernel gradient a
  batch-grouped one), which runs far slower per seed on GPUs, while 'gemm' becomes a batched
  matrix product: 4.8x the seed-steps/s of vmapped 'xla' on an H100. It moves 3.2x the bytes,
  so one seed alone is faster with 'xla' (BUILD.md, "Seed studies";
  docs/results/seeds_in_one_program.md); no default uses it.
"""

from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp

CONV_OPS = ("xla", "gemm")
_DIMS = ("NHWC", "HWIO", "NHWC")


def _pads(padding: str | Sequence[tuple[int, int]], kh: int, kw: int) -> list[tuple[int, int]]:
    """'SAME' / 'VALID' / explicit pairs -> [(low, high)] x 2 (stride 1: XLA's SAME split)."""
    if padding == "SAME":
        return [((kh - 1) // 2, kh // 2), ((kw - 1) // 2, kw // 2)]
    if padding == "VALID":
        return [(0, 0), (0, 0)]
    return [tuple(int(v) for v in p) for p in padding]


def gemm_conv(x: jnp.ndarray, kernel: jnp.ndarray, padding: Any = "SAME") -> jnp.ndarray:
    """Stride-1 conv, NHWC x HWIO -> NHWC, as one matmul of the stacked windows.

    x: [B, H, W, I], kernel: [kh, kw, I, O] (same dtype) -> [B, H', W', O]."""
    kh, kw, i, o = kernel.shape
    (top, bottom), (left, right) = _pads(padding, kh, kw)
    x = jnp.pad(x, ((0, 0), (top, bottom), (left, right), (0, 0)))
    h, w = x.shape[1] - kh + 1, x.shape[2] - kw + 1
    windows = [x[:, u : u + h, v : v + w] for u in range(kh) for v in range(kw)]
    stacked = jnp.concatenate(windows, axis=-1)  # [B, H', W', kh kw I], (u, v, i) order
    return jnp.einsum("bhwk,ko->bhwo", stacked, kernel.reshape(kh * kw * i, o))


def conv(x: jnp.ndarray, kernel: jnp.ndarray, padding: Any = "SAME", op: str = "xla"):
    """Stride-1 conv NHWC x HWIO, no bias, by ``op`` (CONV_OPS)."""
    if op == "gemm":
        return gemm_conv(x, kernel, padding)
    if op != "xla":
        raise ValueError(f"conv op must be one of {CONV_OPS}, got {op!r}")
    return jax.lax.conv_general_dilated(x, kernel, (1, 1), padding, dimension_numbers=_DIMS)


def _gemm_general_dilated(
    lhs, rhs, window_strides, padding, lhs_dilation=None, rhs_dilation=None,
    dimension_numbers=None, feature_group_count=1, precision=None, **unused,
):  # fmt: skip
    """``lax.conv_general_dilated``'s signature for nn.Conv: stride 1, no dilation or groups."""
    plain = all(s == 1 for s in window_strides) and feature_group_count == 1
    plain &= all(d == 1 for d in (*(lhs_dilation or ()), *(rhs_dilation or ())))
    if not plain:
        raise ValueError("conv op 'gemm' computes stride-1, undilated, ungrouped convs only")
    return gemm_conv(lhs, rhs, padding)


def conv_general_dilated(op: str) -> Callable:
    """The ``conv_general_dilated`` an nn.Conv of ``op`` uses."""
    if op not in CONV_OPS:
        raise ValueError(f"conv op must be one of {CONV_OPS}, got {op!r}")
    return jax.lax.conv_general_dilated if op == "xla" else _gemm_general_dilated
