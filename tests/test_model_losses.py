"""Gaussian NLL against scipy, masking, per-modality weighting."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import norm

from dmbn_jax.model import (
    dmbn_loss,
    gaussian_nll,
    gaussian_nll_elementwise,
    modality_nlls,
    modality_specs_from_config,
    tiny_model_config,
)


def _case(seed, shape):
    rng = np.random.default_rng(seed)
    mean = rng.normal(size=shape).astype(np.float32)
    std = rng.uniform(0.05, 2.0, size=shape).astype(np.float32)
    target = rng.normal(size=shape).astype(np.float32)
    return mean, std, target


def test_elementwise_matches_scipy():
    mean, std, target = _case(0, (50,))
    got = gaussian_nll_elementwise(jnp.asarray(mean), jnp.asarray(std), jnp.asarray(target))
    np.testing.assert_allclose(got, -norm.logpdf(target, mean, std), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("shape", [(3, 4, 7), (2, 3, 5, 6, 3)])
def test_per_example_nll_matches_scipy(shape):
    mean, std, target = _case(1, shape)
    mask = np.ones(shape[:2], bool)
    mask[0, 1:] = False
    mask[-1, :] = False  # no valid target -> 0
    got = gaussian_nll(*map(jnp.asarray, (mean, std, target)), jnp.asarray(mask))
    ref = -norm.logpdf(target, mean, std).reshape(*shape[:2], -1).sum(-1)
    expect = [ref[b][mask[b]].mean() if mask[b].any() else 0.0 for b in range(shape[0])]
    np.testing.assert_allclose(got, expect, rtol=1e-5, atol=1e-4)


def test_masked_targets_cannot_leak_into_value_or_gradient():
    mean, std, target = _case(2, (2, 3, 7))
    mask = np.array([[1, 0, 1], [1, 1, 0]], bool)
    ref = gaussian_nll(*map(jnp.asarray, (mean, std, target)), jnp.asarray(mask))
    bad_t, bad_s = target.copy(), std.copy()
    bad_t[~mask], bad_s[~mask] = np.nan, 0.0
    got = gaussian_nll(jnp.asarray(mean), jnp.asarray(bad_s), jnp.asarray(bad_t), mask)
    np.testing.assert_array_equal(got, ref)
    grad = jax.jit(
        jax.grad(lambda m: gaussian_nll(m, jnp.asarray(bad_s), jnp.asarray(bad_t), mask).sum())
    )(jnp.asarray(mean))
    assert np.all(np.isfinite(grad)) and np.all(np.asarray(grad)[~mask] == 0)


def test_dmbn_loss_weights_and_per_modality_nll():
    cfg = tiny_model_config(image_size=64)
    specs = modality_specs_from_config(cfg)
    shapes = {k: (2, 3, *s.shape) for k, s in specs.items()}
    outputs, targets = {}, {}
    for i, (k, shape) in enumerate(shapes.items()):
        mean, std, target = _case(10 + i, shape)
        outputs[k] = (jnp.asarray(mean), jnp.asarray(std))
        targets[k] = jnp.asarray(target)
    mask = jnp.asarray(np.array([[1, 1, 0], [1, 0, 0]], bool))
    total, nlls = dmbn_loss(outputs, targets, mask, specs)
    for k in specs:
        per_example = gaussian_nll(*outputs[k], targets[k], mask)
        np.testing.assert_allclose(nlls[k], per_example.mean(), rtol=1e-6)
    expect = 1.0 * nlls["image"] + 0.01 * nlls["joint"]
    np.testing.assert_allclose(total, expect, rtol=1e-6)
    # A per-modality mask dict selects targets per modality.
    per_mod = modality_nlls(
        outputs, targets, {"image": mask, "joint": jnp.ones((2, 3), bool)}, specs
    )
    np.testing.assert_allclose(per_mod["image"], nlls["image"], rtol=1e-6)
    assert not np.isclose(per_mod["joint"], nlls["joint"])
    with pytest.raises(ValueError, match="joint"):
        dmbn_loss({"image": outputs["image"]}, targets, mask, specs)


@pytest.mark.parametrize("reduction", ["sum", "mean_positions"])
def test_loss_reduction_against_hand_computation(reduction):
    """Authors' reduction: image log-prob over the 3 channels averaged over the H x W pixel
    positions, joint log-prob summed over its 7 values; weights 1 and 0.01."""
    cfg = tiny_model_config(image_size=8, stages=3)
    cfg.modalities.image.loss_reduction = reduction
    cfg.modalities.joint.loss_reduction = reduction  # a vector has one position: no change
    specs = modality_specs_from_config(cfg)
    b, k = 2, 3
    outputs, targets, hand = {}, {}, {}
    for name, spec in specs.items():
        mean, std, target = _case(20 + len(name), (b, k, *spec.shape))
        outputs[name], targets[name] = (jnp.asarray(mean), jnp.asarray(std)), jnp.asarray(target)
        logp = norm.logpdf(target.astype(np.float64), mean, std)
        if spec.kind == "image":  # [B, K, H, W, C]: channels summed, positions summed or averaged
            per_position = -logp.sum(axis=-1)
            per_target = (
                per_position.mean((2, 3))
                if reduction == "mean_positions"
                else (per_position.sum((2, 3)))
            )
        else:
            per_target = -logp.sum(axis=-1)
        hand[name] = per_target.mean()  # every target valid: mean over B and K
    mask = jnp.ones((b, k), bool)
    total, nlls = dmbn_loss(outputs, targets, mask, specs)
    for name in specs:
        np.testing.assert_allclose(nlls[name], hand[name], rtol=2e-5)
    np.testing.assert_allclose(total, 1.0 * hand["image"] + 0.01 * hand["joint"], rtol=2e-5)
    assert specs["image"].loss_positions == (64 if reduction == "mean_positions" else 1)
    assert specs["joint"].loss_positions == 1


def test_loss_reduction_ratio_is_the_number_of_positions():
    cfg = tiny_model_config(image_size=16, stages=4)
    mean, std, target = _case(5, (2, 2, 16, 16, 3))
    mask = jnp.ones((2, 2), bool)
    args = (jnp.asarray(mean), jnp.asarray(std), jnp.asarray(target), mask)
    np.testing.assert_allclose(gaussian_nll(*args), 256 * gaussian_nll(*args, positions=256))
    cfg.modalities.image.loss_reduction = "median"
    with pytest.raises(ValueError, match="loss_reduction"):
        modality_specs_from_config(cfg)
