"""How much device memory a DMBN train step needs, estimated from its settings before anything
is compiled, so that a batch far too large for the device is one clear config error rather
than an out-of-memory failure after minutes of compiling.

The estimate counts the float32 image feature maps one step keeps for its backward pass:
every encoded observation (B x obs_max frames) through the conv encoder, every target
(B x num_targets frames) through the upsampling decoder, plus the parameters with their
gradients and Adam moments; vector modalities are small beside them. Its weights (bytes per
map element and per parameter) are a least-squares fit to XLA's own figure
(``compiled.memory_analysis()``: temp + arguments + outputs of the float32 train step on CPU)
over 8 tiny and paper-size configs (B 2-16, obs_max 2-50, num_targets 1-30), which it matches
within 25 %. It is compared with the whole memory of one device, so only a step that cannot
fit is refused; XLA on a GPU adds its own workspace on top.
"""

from __future__ import annotations

import math
import os

import jax
import numpy as np

from dmbn_jax.model import ModalitySpec
from dmbn_jax.training.dmbn.sampler import Batch
from dmbn_jax.training.dmbn.settings import Settings

# Fitted bytes per element: encoder maps (conv out, ReLU, pool, their gradients), decoder maps,
# and per parameter (parameters, gradients, Adam moments, their updated copies).
ENCODER_BYTES = 18.0
DECODER_BYTES = 10.0
PARAM_BYTES = 44.0


def encoder_elements(spec: ModalitySpec) -> int:
    """Feature-map elements one image observation keeps through the encoder."""
    h, w, c = spec.shape
    total = (c + 1) * h * w  # the input with its time plane
    for i, ch in enumerate(spec.encoder_features):
        total += ch * (h * w) // 4**i
    return total


def decoder_elements(spec: ModalitySpec) -> int:
    """Feature-map elements one image target keeps through the decoder."""
    h, w, c = spec.shape
    n = len(spec.decoder_features)
    layers = [*spec.decoder_features, *spec.decoder_refine, 2 * c]
    total = 0
    for i, ch in enumerate(layers):
        scale = 4 ** (n - min(i, n))  # layer i runs at 1/2^(n - i) resolution, then full
        total += ch * (h * w) // scale
    return total + 2 * c * h * w  # the mean and std outputs


def step_bytes(settings: Settings, num_params: int = 0, data_devices: int = 1) -> int:
    """Estimated bytes of one train step on one device (the global batch split over
    ``data_devices``); num_params: the model's parameter count (0: left out)."""
    sampler = settings.sampler
    batch = math.ceil(sampler.batch_size / max(data_devices, 1))
    total = PARAM_BYTES * num_params
    for spec in settings.model.modalities:
        if spec.kind == "image":
            total += ENCODER_BYTES * batch * sampler.obs_max * encoder_elements(spec)
            total += DECODER_BYTES * batch * sampler.num_targets * decoder_elements(spec)
    return int(total)


def host_memory_bytes() -> int | None:
    """Physical memory of this machine (the CPU backend's device memory), None if unknown."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def check_step_memory(
    settings: Settings, device_bytes: int | None, num_params: int = 0, data_devices: int = 1
) -> int:
    """ValueError('invalid config: ...') if the step's estimate exceeds ``device_bytes`` (one
    device's memory; None: this host's memory). Returns the estimate."""
    need = step_bytes(settings, num_params, data_devices)
    limit = device_bytes if device_bytes is not None else host_memory_bytes()
    if limit is not None and need > limit:
        s = settings.sampler
        images = [sp for sp in settings.model.modalities if sp.kind == "image"]
        size = "x".join(str(d) for d in images[0].shape) if images else "-"
        raise ValueError(
            f"invalid config: a train step needs about {need / 2**30:.1f} GiB of device memory "
            f"(train.batch_size {s.batch_size} / {data_devices} device(s) x (train.obs_max "
            f"{s.obs_max} observations + train.num_targets {s.num_targets} targets) of "
            f"{size} images), more than the {limit / 2**30:.1f} GiB of one device; lower "
            "train.batch_size, train.obs_max or train.num_targets, or use more devices"
        )
    return need


def abstract_batch(settings: Settings) -> Batch:
    """ShapeDtypeStructs of one global training batch in stored units (for lowering a step)."""
    s, specs = settings.sampler, settings.model.specs
    b, n, k, m = s.batch_size, s.obs_max, s.num_targets, len(specs)

    def shaped(shape, dtype):
        return jax.ShapeDtypeStruct(shape, dtype)

    def values(lead, spec):
        return shaped((*lead, *spec.shape), np.uint8 if spec.kind == "image" else np.float32)

    return Batch(
        obs={name: values((b, n), spec) for name, spec in specs.items()},
        obs_t=shaped((b, n), np.float32),
        obs_mask={name: shaped((b, n), np.bool_) for name in specs},
        w=shaped((b, m), np.float32),
        p=shaped((b, m), np.float32),
        targets={name: values((b, k), spec) for name, spec in specs.items()},
        target_t=shaped((b, k), np.float32),
    )


def xla_step_bytes(batch_step, state, settings: Settings) -> int:
    """XLA's own figure for one compiled train step (temp + arguments + outputs): what the
    estimate is calibrated against. batch_step: the jitted (state, batch) step; state: a
    TrainState or its shapes. Compiles the step (seconds to minutes)."""
    compiled = batch_step.lower(state, abstract_batch(settings)).compile()
    stats = compiled.memory_analysis()
    return int(stats.temp_size_in_bytes + stats.argument_size_in_bytes + stats.output_size_in_bytes)
