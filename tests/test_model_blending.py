"""Masked mean (Eq. 2) and blending (Eq. 3) as plain functions."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dmbn_jax.model import blend, masked_mean


def _rng(seed=0):
    return np.random.default_rng(seed)


def test_masked_mean_matches_numpy_and_counts():
    x = _rng().normal(size=(3, 5, 4)).astype(np.float32)
    mask = np.array([[1, 1, 0, 0, 0], [1, 1, 1, 1, 1], [0, 0, 0, 0, 0]], bool)
    mean, count = masked_mean(jnp.asarray(x), jnp.asarray(mask))
    np.testing.assert_allclose(mean[0], x[0, :2].mean(0), rtol=1e-6)
    np.testing.assert_allclose(mean[1], x[1].mean(0), rtol=1e-6)
    np.testing.assert_array_equal(mean[2], np.zeros(4))  # no observation: finite 0
    np.testing.assert_array_equal(count, [2, 5, 0])


def test_masked_mean_invariant_to_order_and_padding():
    rng = _rng(1)
    x = rng.normal(size=(2, 4, 6)).astype(np.float32)
    mask = np.array([[1, 1, 1, 0], [1, 0, 1, 1]], bool)
    ref, _ = masked_mean(jnp.asarray(x), jnp.asarray(mask))
    perm = rng.permutation(4)
    permuted, _ = masked_mean(jnp.asarray(x[:, perm]), jnp.asarray(mask[:, perm]))
    np.testing.assert_allclose(permuted, ref, rtol=1e-6, atol=1e-7)
    # Extra padding slots holding garbage, including NaN and inf, change nothing.
    pad = np.full((2, 3, 6), np.nan, np.float32)
    pad[:, 1] = np.inf
    padded, _ = masked_mean(
        jnp.asarray(np.concatenate([x, pad], 1)),
        jnp.asarray(np.concatenate([mask, np.zeros((2, 3), bool)], 1)),
    )
    np.testing.assert_allclose(padded, ref, rtol=1e-6, atol=1e-7)
    # Garbage in already-masked slots too.
    x_bad = x.copy()
    x_bad[~mask] = np.nan
    np.testing.assert_array_equal(masked_mean(jnp.asarray(x_bad), jnp.asarray(mask))[0], ref)


def _eq3(reps, w, p):
    """Eq. 3 by hand, one row at a time."""
    out = np.zeros(reps.shape[:1] + reps.shape[2:])
    for b in range(reps.shape[0]):
        num = sum(p[b, m] * w[b, m] * reps[b, m] for m in range(reps.shape[1]))
        out[b] = num / sum(p[b, m] * w[b, m] for m in range(reps.shape[1]))
    return out


@pytest.mark.parametrize("m", [2, 3])
def test_blend_matches_eq3(m):
    rng = _rng(m)
    reps = rng.normal(size=(4, m, 5)).astype(np.float32)
    w = rng.uniform(0.1, 1.0, size=(4, m)).astype(np.float32)
    p = rng.dirichlet(np.ones(m), size=4).astype(np.float32)
    got = blend(jnp.asarray(reps), jnp.asarray(w), jnp.asarray(p))
    np.testing.assert_allclose(got, _eq3(reps, w, p), rtol=1e-5, atol=1e-6)
    # Authors' special case: w = 1, p = (c, 1 - c) -> c R_0 + (1 - c) R_1.
    if m == 2:
        c = p[:, :1]
        got = blend(jnp.asarray(reps), jnp.ones((4, 2)), jnp.asarray(p))
        np.testing.assert_allclose(got, c * reps[:, 0] + (1 - c) * reps[:, 1], rtol=1e-5)
    # Scaling all of p (or all of w) in a row leaves R unchanged (normalised average).
    np.testing.assert_allclose(
        blend(jnp.asarray(reps), jnp.asarray(w), jnp.asarray(3.0 * p)),
        blend(jnp.asarray(reps), jnp.asarray(w), jnp.asarray(p)),
        rtol=1e-5,
    )


def test_blend_zero_weight_modality_cannot_leak():
    rng = _rng(5)
    reps = rng.normal(size=(3, 3, 4)).astype(np.float32)
    w = np.array([[1, 0, 1], [0, 1, 1], [1, 1, 0]], np.float32)
    p = np.array([[0.2, 0.5, 0.3], [0.3, 0.3, 0.4], [0.0, 1.0, 1.0]], np.float32)
    ref = blend(jnp.asarray(reps), jnp.asarray(w), jnp.asarray(p))
    bad = reps.copy()
    bad[0, 1], bad[1, 0], bad[2, 2], bad[2, 0] = np.nan, np.inf, -np.inf, np.nan
    got = blend(jnp.asarray(bad), jnp.asarray(w), jnp.asarray(p))
    np.testing.assert_array_equal(got, ref)
    assert np.all(np.isfinite(got))
    np.testing.assert_allclose(got[2], reps[2, 1], rtol=1e-6)  # only modality 1 left in row 2


def test_blend_all_zero_weights_is_an_error_or_nan_under_jit():
    reps = jnp.ones((2, 2, 3))
    w = jnp.array([[1.0, 1.0], [0.0, 1.0]])
    p = jnp.array([[0.5, 0.5], [1.0, 0.0]])
    with pytest.raises(ValueError, match="rows \\[1\\]"):
        blend(reps, w, p)
    with pytest.raises(ValueError, match=">= 0"):
        blend(reps, -w, p)
    out = jax.jit(blend)(reps, w, p)
    assert np.all(np.isfinite(out[0])) and np.all(np.isnan(out[1]))


def test_blend_rejects_bad_shapes():
    with pytest.raises(ValueError, match="blend"):
        blend(jnp.ones((2, 3, 4)), jnp.ones((2, 2)), jnp.ones((2, 2)))
