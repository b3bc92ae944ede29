"""Aggregation of observations (Eq. 2) and modality blending (Eq. 3), as plain functions.

Masked-out values never reach the result: they are selected away with ``jnp.where`` (not
multiplied by 0), so NaN/inf in padding or in an unavailable modality cannot leak.
"""

import jax
import jax.numpy as jnp
import numpy as np


def masked_mean(x: jnp.ndarray, mask: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Mean over observations that exist.

    x: [B, N, L], mask: [B, N] bool. Returns (mean [B, L], count [B] int32); rows with no
    observation give mean 0 (finite) and count 0.
    """
    if x.ndim != 3 or mask.shape != x.shape[:2]:
        raise ValueError(f"masked_mean: x [B, N, L] and mask [B, N], got {x.shape}, {mask.shape}")
    mask = mask.astype(bool)
    total = jnp.sum(jnp.where(mask[..., None], x, 0.0), axis=1)
    count = jnp.sum(mask, axis=1, dtype=jnp.int32)
    mean = jnp.where(count[:, None] > 0, total / jnp.maximum(count, 1)[:, None], 0.0)
    return mean, count


def is_concrete(*xs: jnp.ndarray) -> bool:
    """True when no argument is traced (so values can be checked in Python)."""
    return not any(isinstance(x, jax.core.Tracer) for x in xs)


def check_blend_weights(w: jnp.ndarray, p: jnp.ndarray) -> None:
    """Raise ValueError if w or p is negative/non-finite or some row has sum(p * w) == 0.

    Works on concrete arrays only (``blend`` calls it when it is not traced).
    """
    w, p = np.asarray(w), np.asarray(p)
    if not (np.all(np.isfinite(w)) and np.all(np.isfinite(p))):
        raise ValueError("blend: w and p must be finite")
    if np.any(w < 0) or np.any(p < 0):
        raise ValueError("blend: w and p must be >= 0")
    dead = ~np.any((w * p) > 0, axis=-1)
    if np.any(dead):
        rows = np.argwhere(dead).ravel().tolist()[:10]
        raise ValueError(f"blend: sum_m p_m w_m == 0 in rows {rows}; no modality to blend")


def blend(reps: jnp.ndarray, w: jnp.ndarray, p: jnp.ndarray) -> jnp.ndarray:
    """Eq. 3: R = sum_m p_m w_m R_m / sum_m p_m w_m.

    reps: [..., M, L] per-modality representations, w (availability) and p (blending weights):
    [..., M], all >= 0. Modalities with p_m w_m == 0 do not influence R at all (bit-identical,
    even if their R_m is NaN). If every p_m w_m of a row is 0: ValueError when called on
    concrete arrays; under jit that row of R is NaN (0/0), so the fault is loud, not silent.
    Returns R [..., L].
    """
    if reps.shape[:-1] != w.shape or w.shape != p.shape:
        raise ValueError(
            f"blend: reps [..., M, L], w and p [..., M]; got {reps.shape}, {w.shape}, {p.shape}"
        )
    if is_concrete(w, p):
        check_blend_weights(w, p)
    pw = p * w
    active = pw > 0
    num = jnp.sum(jnp.where(active[..., None], pw[..., None] * reps, 0.0), axis=-2)
    den = jnp.sum(jnp.where(active, pw, 0.0), axis=-1, keepdims=True)
    return num / den
