"""Gaussian negative log-likelihood (the DMBN loss), per element, per example, per modality.

A target's NLL is the sum over its values, divided by ``ModalitySpec.loss_positions``: 1 for
``loss_reduction='sum'`` (every one of the H x W x C image values counts), H x W for
'mean_positions' (the authors: log-probability over the channels, averaged over the pixel
positions; a vector has one position, so its NLL is the sum over its values either way). The
total is sum_m loss_weight_m * NLL_m. Everything is in model units. Masked-out targets are
selected away with ``jnp.where``, so garbage in padding cannot reach the loss or its gradient.
"""

import math
from collections.abc import Mapping

import jax.numpy as jnp

from dmbn_jax.model.modalities import ModalitySpec

Array = jnp.ndarray
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def gaussian_nll_elementwise(mean: Array, std: Array, target: Array) -> Array:
    """-log N(target | mean, std^2) per element (same shapes, broadcastable)."""
    z = (target - mean) / std
    return _HALF_LOG_2PI + jnp.log(std) + 0.5 * jnp.square(z)


def gaussian_nll(mean: Array, std: Array, target: Array, mask: Array, positions: int = 1) -> Array:
    """Per-example NLL: summed over features (divided by ``positions``), averaged over valid
    targets.

    mean, std, target: [B, K, *shape]; mask: [B, K] bool; positions: see the module doc.
    Returns [B]; an example with no valid target gives 0.
    """
    if mean.shape != std.shape or mean.shape != target.shape:
        raise ValueError(f"gaussian_nll: shapes differ {mean.shape}, {std.shape}, {target.shape}")
    if mask.shape != mean.shape[:2]:
        raise ValueError(f"gaussian_nll: mask must be [B, K] = {mean.shape[:2]}, got {mask.shape}")
    mask = mask.astype(bool)
    keep = mask.reshape(*mask.shape, *([1] * (mean.ndim - 2)))
    # Select safe values before the log so masked entries give finite 0 gradients too.
    nll = gaussian_nll_elementwise(
        jnp.where(keep, mean, 0.0), jnp.where(keep, std, 1.0), jnp.where(keep, target, 0.0)
    )
    per_target = jnp.sum(jnp.where(keep, nll, 0.0).reshape(*mask.shape, -1), axis=-1) / positions
    count = jnp.sum(mask, axis=1)
    return jnp.sum(jnp.where(mask, per_target, 0.0), axis=1) / jnp.maximum(count, 1)


def _batch_mean(per_example: Array, mask: Array) -> Array:
    """Mean over examples that have at least one valid target (0 if none)."""
    has = jnp.any(mask.astype(bool), axis=1)
    return jnp.sum(jnp.where(has, per_example, 0.0)) / jnp.maximum(jnp.sum(has), 1)


def modality_nlls(
    outputs: Mapping[str, tuple[Array, Array]],
    targets: Mapping[str, Array],
    target_mask: Array | Mapping[str, Array],
    specs: Mapping[str, ModalitySpec],
) -> dict[str, Array]:
    """Unweighted batch-mean NLL per modality (reduced per its spec): name -> scalar.

    outputs: name -> (mean, std) [B, K, *shape] from DMBN; targets: name -> [B, K, *shape]
    (model units); target_mask: [B, K] bool shared by all modalities, or name -> [B, K].
    """
    missing = [n for n in specs if n not in outputs or n not in targets]
    if missing:
        raise ValueError(f"modality_nlls: outputs/targets lack modalities {missing}")
    out = {}
    for name in specs:
        mask = target_mask[name] if isinstance(target_mask, Mapping) else target_mask
        mean, std = outputs[name]
        nll = gaussian_nll(mean, std, targets[name], mask, specs[name].loss_positions)
        out[name] = _batch_mean(nll, mask)
    return out


def dmbn_loss(
    outputs: Mapping[str, tuple[Array, Array]],
    targets: Mapping[str, Array],
    target_mask: Array | Mapping[str, Array],
    specs: Mapping[str, ModalitySpec],
) -> tuple[Array, dict[str, Array]]:
    """Total loss sum_m loss_weight_m * NLL_m and the per-modality unweighted NLLs."""
    nlls = modality_nlls(outputs, targets, target_mask, specs)
    total = sum(specs[name].loss_weight * nll for name, nll in nlls.items())
    return jnp.asarray(total, jnp.float32), nlls
