"""The MVAE baseline (Zambelli et al. 2020) as the DMBN paper modified it (section 5.2, appendix C).

Every modality enters as the pair [x_t, x_(t+1)] concatenated on its last axis (image [H, W, 6],
joint [14]); per-modality encoders feed one shared Dense + tanh layer whose output is split into the
latent mean and log-std; one shared Dense + ReLU decoder layer is sliced back into per-modality
pieces, and each modality decoder predicts both halves (means only, no std: paper section 5.2).

The network works in *normalised* units: model units (`dmbn_jax.model.modalities.to_model_units`:
images /255, vectors * scale) mapped to [-1, 1] by one global min/max per modality from the training
data (`compute_stats`, `normalize`, `denormalize`). Denoising masks (`corrupt`), the loss and the
autoregressive forward/backward rollout (`rollout`) are pure functions over dicts keyed by modality
name, in the model's modality order (sorted names, as DMBN).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from dmbn_jax.model.decoders import upsample2x
from dmbn_jax.model.encoders import KERNEL_INIT
from dmbn_jax.model.modalities import ModalitySpec, modality_specs_from_config, to_model_units

Array = jax.Array
Stats = dict[str, dict[str, Array]]


def modality_specs(model_config) -> tuple[ModalitySpec, ...]:
    """Validated ModalitySpecs of `config.model`, in model order (sorted names).

    The layout is the DMBN one (`dmbn_jax.model.config`); for the MVAE `encoder.features` are the
    conv channels / hidden widths before the per-modality Dense of `config.model.feature_dim`
    units, `decoder.features` / `decoder.refine` the decoder stages, and `min_std` is unused.
    """
    specs = tuple(modality_specs_from_config(model_config).values())
    for s in specs:
        if s.kind == "vector" and len(s.shape) != 1:
            raise ValueError(f"modality {s.name!r}: MVAE vectors must be 1-D, got shape {s.shape}")
        if s.kind == "image" and len(s.decoder_features) != len(s.encoder_features):
            raise ValueError(
                f"modality {s.name!r}: the MVAE image decoder needs as many stages as the encoder "
                f"({len(s.decoder_features)} != {len(s.encoder_features)})"
            )
    return specs


def pair_shape(spec: ModalitySpec) -> tuple[int, ...]:
    """Per-example shape of [x_t, x_(t+1)]: the last axis doubled ([H, W, 2C] or [2D])."""
    return (*spec.shape[:-1], 2 * spec.shape[-1])


# ----------------------------------------------------------------------------- network


def _conv(features: int, name: str | None = None) -> nn.Conv:
    """Conv3x3, SAME padding; Glorot-uniform kernels and zero biases, as DMBN's layers."""
    return nn.Conv(features, (3, 3), padding="SAME", kernel_init=KERNEL_INIT, name=name)


def _dense(features: int, name: str | None = None) -> nn.Dense:
    return nn.Dense(features, kernel_init=KERNEL_INIT, name=name)


class ImageEncoder(nn.Module):
    """[B, H, W, 2C] -> [B, features]: (Conv3x3 + ReLU + MaxPool2x2) stages, flatten, Dense."""

    spec: ModalitySpec
    features: int

    @nn.compact
    def __call__(self, x: Array) -> Array:
        for i, ch in enumerate(self.spec.encoder_features):
            x = nn.relu(_conv(ch, f"conv{i}")(x))
            x = nn.max_pool(x, (2, 2), strides=(2, 2))
        x = _dense(self.features, "out")(x.reshape(x.shape[0], -1))
        return nn.relu(x) if self.spec.encoder_out_relu else x


class ImageDecoder(nn.Module):
    """[B, F] -> [B, H, W, 2C]: Dense + ReLU to the start grid (2x2x256 = 1024 in the paper),
    (Conv3x3 + ReLU + UpSample2x2) stages, refine Conv3x3 + ReLU, linear Conv3x3 to 2C."""

    spec: ModalitySpec

    @nn.compact
    def __call__(self, h: Array) -> Array:
        height, width, channels = self.spec.shape
        stages = self.spec.decoder_features
        h0, w0 = height // 2 ** len(stages), width // 2 ** len(stages)
        x = nn.relu(_dense(h0 * w0 * stages[0], "dense")(h))
        x = x.reshape(h.shape[0], h0, w0, stages[0])
        for i, ch in enumerate(stages):
            x = upsample2x(nn.relu(_conv(ch, f"up{i}")(x)))
        for i, ch in enumerate(self.spec.decoder_refine):
            x = nn.relu(_conv(ch, f"refine{i}")(x))
        return _conv(2 * channels, "out")(x)


class VectorEncoder(nn.Module):
    """[B, 2D] -> [B, features]: Dense + ReLU hidden layers, Dense (+ ReLU per spec)."""

    spec: ModalitySpec
    features: int

    @nn.compact
    def __call__(self, x: Array) -> Array:
        for i, width in enumerate(self.spec.encoder_features):
            x = nn.relu(_dense(width, f"dense{i}")(x))
        x = _dense(self.features, "out")(x)
        return nn.relu(x) if self.spec.encoder_out_relu else x


class VectorDecoder(nn.Module):
    """[B, F] -> [B, 2D]: Dense + ReLU hidden layers, then a linear Dense."""

    spec: ModalitySpec

    @nn.compact
    def __call__(self, h: Array) -> Array:
        for i, width in enumerate(self.spec.decoder_features):
            h = nn.relu(_dense(width, f"dense{i}")(h))
        return _dense(2 * self.spec.shape[-1], "out")(h)


class MVAE(nn.Module):
    """Multimodal VAE over [x_t, x_(t+1)] pairs (appendix C).

    Per-modality encoders -> concat [B, M * feature_dim] -> shared Dense(2 * latent_dim) + tanh,
    split into (mu, logstd) -> z -> shared Dense(M * feature_dim) + ReLU, sliced feature_dim per
    modality -> per-modality decoders. __call__(x, sample_key=None), x: name -> [B, *pair_shape]
    (normalised, masked), returns (recon: name -> [B, *pair_shape], mu, logstd [B, latent_dim]).
    z = mu unless `sample_key` is given (the paper trains and tests with z = mu, no KL term).
    """

    specs: tuple[ModalitySpec, ...]
    feature_dim: int = 128
    latent_dim: int = 128

    def setup(self):
        enc = {"image": ImageEncoder, "vector": VectorEncoder}
        dec = {"image": ImageDecoder, "vector": VectorDecoder}
        self.encoders = {s.name: enc[s.kind](s, self.feature_dim) for s in self.specs}
        self.decoders = {s.name: dec[s.kind](s) for s in self.specs}
        self.shared_encoder = _dense(2 * self.latent_dim)
        self.shared_decoder = _dense(len(self.specs) * self.feature_dim)

    def encode(self, x: Mapping[str, Array]) -> tuple[Array, Array]:
        """name -> [B, *pair_shape] -> (mu [B, latent_dim], logstd [B, latent_dim])."""
        h = jnp.concatenate([self.encoders[s.name](x[s.name]) for s in self.specs], axis=-1)
        h = jnp.tanh(self.shared_encoder(h))
        return h[:, : self.latent_dim], h[:, self.latent_dim :]

    def decode(self, z: Array) -> dict[str, Array]:
        """[B, latent_dim] -> name -> [B, *pair_shape]."""
        h = nn.relu(self.shared_decoder(z))
        f = self.feature_dim
        return {
            s.name: self.decoders[s.name](h[:, i * f : (i + 1) * f])
            for i, s in enumerate(self.specs)
        }

    def __call__(self, x: Mapping[str, Array], sample_key: Array | None = None):
        mu, logstd = self.encode(x)
        z = mu
        if sample_key is not None:
            z = mu + jnp.exp(logstd) * jax.random.normal(sample_key, mu.shape, mu.dtype)
        return self.decode(z), mu, logstd


def build_model(model_config) -> MVAE:
    """The MVAE of `config.model` (fields: modalities, feature_dim, latent_dim)."""
    return MVAE(
        specs=modality_specs(model_config),
        feature_dim=int(model_config.feature_dim),
        latent_dim=int(model_config.latent_dim),
    )


def init_params(model: MVAE, key: Array) -> dict:
    """Parameters of `model`, initialised on one zero pair per modality."""
    return _init(model, key)


@functools.partial(jax.jit, static_argnums=0)
def _init(model: MVAE, key: Array) -> dict:
    # One compile per model config and process (random init is slow to compile on CPU).
    x = {s.name: jnp.zeros((1, *pair_shape(s)), jnp.float32) for s in model.specs}
    return model.init(key, x)["params"]


# ----------------------------------------------------------------------------- normalisation


def compute_stats(
    specs: Sequence[ModalitySpec], arrays: Mapping[str, np.ndarray], mask: np.ndarray
) -> Stats:
    """One global min/max per modality (model units) over the valid steps of training data.

    arrays: name -> [N, T, *shape] in dataset units (images uint8); mask: bool [N, T]. Returns
    name -> {'min', 'max'} float32 scalars. ValueError on an empty mask, a missing modality or a
    constant modality (its [-1, 1] mapping would divide by zero).
    """
    mask = np.asarray(mask, bool)
    if not mask.any():
        raise ValueError("compute_stats: no valid steps in the mask")
    stats = {}
    for s in specs:
        if s.name not in arrays:
            raise ValueError(f"compute_stats: modality {s.name!r} missing; have {sorted(arrays)}")
        values = np.asarray(arrays[s.name])[mask]  # [V, *shape], stored dtype
        # Per-feature extremes first (cheap on uint8 images), then to model units; taking both
        # ends keeps this right for negative scales.
        ends = [np.asarray(to_model_units(s.name, s, f(values, axis=0))) for f in (np.min, np.max)]
        lo, hi = float(min(e.min() for e in ends)), float(max(e.max() for e in ends))
        if not hi > lo:
            raise ValueError(f"compute_stats: modality {s.name!r} is constant ({lo}); cannot scale")
        stats[s.name] = {"min": jnp.float32(lo), "max": jnp.float32(hi)}
    return stats


def normalize_model_units(
    specs: Sequence[ModalitySpec], stats: Stats, x: Mapping[str, Array]
) -> dict[str, Array]:
    """Model units -> [-1, 1] per modality (any leading axes; absent modalities are skipped)."""
    out = {}
    for s in specs:
        if s.name in x:
            lo, hi = stats[s.name]["min"], stats[s.name]["max"]
            out[s.name] = 2.0 * (jnp.asarray(x[s.name], jnp.float32) - lo) / (hi - lo) - 1.0
    return out


def normalize(specs: Sequence[ModalitySpec], stats: Stats, x: Mapping[str, Array]) -> dict:
    """Dataset units (images uint8) -> [-1, 1]: `to_model_units`, then the global min/max."""
    units = {s.name: to_model_units(s.name, s, x[s.name]) for s in specs if s.name in x}
    return normalize_model_units(specs, stats, units)


def denormalize(specs: Sequence[ModalitySpec], stats: Stats, x: Mapping[str, Array]) -> dict:
    """[-1, 1] -> model units (float32; images in [0, 1]), the inverse of `normalize_model_units`.

    `dmbn_jax.model.modalities.from_model_units` takes the result on to dataset units.
    """
    out = {}
    for s in specs:
        if s.name in x:
            lo, hi = stats[s.name]["min"], stats[s.name]["max"]
            out[s.name] = (jnp.asarray(x[s.name], jnp.float32) + 1.0) * 0.5 * (hi - lo) + lo
    return out


# ----------------------------------------------------------------------------- pairs and masks

HALF_NONE, HALF_T, HALF_T1 = 0, 1, 2  # which half of the pair a denoising mask hides


def make_pair(x_t: Array, x_t1: Array) -> Array:
    """[..., C] and [..., C] -> [..., 2C]: the MVAE input [x_t, x_(t+1)]."""
    return jnp.concatenate([x_t, x_t1], axis=-1)


def split_pair(x: Array) -> tuple[Array, Array]:
    """[..., 2C] -> ([..., C], [..., C]) = (x_t, x_(t+1))."""
    c = x.shape[-1] // 2
    return x[..., :c], x[..., c:]


def _expand(v: Array, x: Array) -> Array:
    """[B] -> [B, 1, ..., 1] broadcastable against x [B, ...]."""
    return v.reshape(v.shape + (1,) * (x.ndim - v.ndim))


def mask_half(x: Array, half: Array, value: float) -> Array:
    """Set half t (half == 1) or t+1 (half == 2) of each pair to `value`; 0 leaves it.

    x: [B, ..., 2C]; half: int [B].
    """
    c = x.shape[-1] // 2
    first = jnp.arange(x.shape[-1]) < c
    hide = jnp.where(_expand(half == HALF_T, x), first, False)
    hide = hide | jnp.where(_expand(half == HALF_T1, x), ~first, False)
    return jnp.where(hide, jnp.asarray(value, x.dtype), x)


def drop_modalities(x: Mapping[str, Array], keep: Mapping[str, Array], value: float) -> dict:
    """Replace a whole modality by `value` where keep[name] ([B] bool) is False."""
    return {k: jnp.where(_expand(keep[k], v), v, jnp.asarray(value, v.dtype)) for k, v in x.items()}


def sample_keep(key: Array, names: Sequence[str], batch: int, drop_prob: float) -> dict:
    """Whole-modality dropout draws: name -> bool [B].

    Each modality is dropped independently with `drop_prob`; where every modality would be dropped,
    all are kept (as in the authors' MVAE code), so at least one modality always remains.
    """
    drop = jax.random.bernoulli(key, drop_prob, (len(names), batch))
    drop = drop & ~drop.all(axis=0, keepdims=True)
    return {n: ~drop[i] for i, n in enumerate(names)}


def corrupt(
    key: Array,
    x: Mapping[str, Array],
    *,
    half_probs: Sequence[float] = (1 / 3, 1 / 3, 1 / 3),
    drop_prob: float = 0.5,
    mask_value: float = -2.0,
    drop_value: float = 0.0,
) -> tuple[dict, dict]:
    """Training corruption of normalised pairs x: name -> [B, ..., 2C].

    Per example, one half-mask choice among (none, t, t+1) with `half_probs`, shared by all
    modalities of that example (as the authors' code does), sets that half to `mask_value`; then
    whole-modality dropout sets dropped modalities to `drop_value`. Returns (corrupted, info) with
    info = {'half': int [B], 'keep': name -> bool [B]}.
    """
    names = list(x)
    batch = x[names[0]].shape[0]
    k_half, k_drop = jax.random.split(key)
    half = jax.random.choice(k_half, 3, (batch,), p=jnp.asarray(half_probs, jnp.float32))
    keep = sample_keep(k_drop, names, batch, drop_prob)
    masked = {n: mask_half(v, half, mask_value) for n, v in x.items()}
    return drop_modalities(masked, keep, drop_value), {"half": half, "keep": keep}


# ----------------------------------------------------------------------------- loss


def reconstruction_loss(
    specs: Sequence[ModalitySpec], recon: Mapping[str, Array], target: Mapping[str, Array]
) -> tuple[Array, dict]:
    """Loss-weighted MSE averaged over modalities (each modality's MSE a mean over its values).

    recon/target: name -> [B, *pair_shape]. Returns (loss scalar, {name: mse}).
    """
    per = {s.name: jnp.mean(jnp.square(recon[s.name] - target[s.name])) for s in specs}
    loss = sum(s.loss_weight * per[s.name] for s in specs) / len(specs)
    return loss, per


def kl_to_standard_normal(mu: Array, logstd: Array) -> Array:
    """Mean over batch and latent units of KL(N(mu, exp(logstd)^2) || N(0, 1))."""
    return jnp.mean(0.5 * (jnp.square(mu) + jnp.exp(2.0 * logstd) - 1.0) - logstd)


# ----------------------------------------------------------------------------- rollout


def rollout_normalized(
    model: MVAE,
    params: dict,
    cond: Mapping[str, Array],
    available: Mapping[str, Array],
    cond_step: Array,
    length: int,
    *,
    mask_value: float = -2.0,
    drop_value: float = 0.0,
    clip: bool = True,
) -> dict[str, Array]:
    """Autoregressive whole-trajectory prediction in normalised units, for ONE trajectory.

    cond: name -> [*shape] (step `cond_step` of each modality, normalised); available: name -> bool
    scalar (False: the modality is missing and is fed as `drop_value` throughout, as in the
    authors' forecast). Forward: input [x_c, mask], predict x_(c+1), shift it into t, repeat;
    backward: input [mask, x_c], predict x_(c-1), shift it into t+1, repeat. One lax.scan of
    `length` model calls covers both directions: the first length - c go forward (the last of
    them predicts past the end and is dropped), the remaining c go backward. Step c holds the
    conditioning input for available modalities and, for missing ones, the model's
    reconstruction of x_c from the first forward input. Returns name -> [length, *shape].
    Jit/vmap friendly: cond_step may be traced, length must be static.
    """
    if length < 1:
        raise ValueError(f"rollout length must be >= 1, got {length}")
    names = [s.name for s in model.specs]
    cond_step = jnp.asarray(cond_step, jnp.int32)
    n_forward = length - cond_step  # forward iterations, the last one predicts step `length`
    keep = {n: jnp.asarray(available[n], bool)[None] for n in names}

    def predict(x: dict, forward: Array) -> dict:
        """One model call on [x, x] with the half to predict masked; clipped output pairs."""
        half = jnp.where(forward, HALF_T1, HALF_T)[None]
        inp = {n: mask_half(make_pair(x[n], x[n])[None], half, mask_value) for n in names}
        out, _, _ = model.apply({"params": params}, drop_modalities(inp, keep, drop_value))
        return {n: (jnp.clip(v, -1.0, 1.0) if clip else v)[0] for n, v in out.items()}

    start = {n: jnp.asarray(cond[n], jnp.float32) for n in names}

    def body(carry, i):
        fwd_state, bwd_state, recon_c = carry
        forward = i < n_forward
        state = jax.tree.map(lambda f, b: jnp.where(forward, f, b), fwd_state, bwd_state)
        out = predict(state, forward)
        halves = {n: split_pair(v) for n, v in out.items()}
        pred = {n: jnp.where(forward, h[1], h[0]) for n, h in halves.items()}
        fwd_state = jax.tree.map(lambda p, f: jnp.where(forward, p, f), pred, fwd_state)
        bwd_state = jax.tree.map(lambda p, b: jnp.where(forward, b, p), pred, bwd_state)
        recon_c = {n: jnp.where(i == 0, halves[n][0], recon_c[n]) for n in names}
        target = jnp.where(forward, cond_step + 1 + i, cond_step - 1 - (i - n_forward))
        return (fwd_state, bwd_state, recon_c), (pred, target)

    init = (start, start, start)
    (_, _, recon_c), (preds, targets) = jax.lax.scan(body, init, jnp.arange(length))
    traj = {}
    for n in names:
        at_c = jnp.where(keep[n][0], start[n], recon_c[n])
        t = jnp.zeros((length, *start[n].shape), jnp.float32)
        t = t.at[targets].set(preds[n], mode="drop")  # target == length: past the end
        traj[n] = t.at[cond_step].set(at_c)
    return traj


def rollout(
    model: MVAE,
    params: dict,
    stats: Stats,
    cond_obs: Mapping[str, Array],
    cond_step: Array,
    length: int,
    available: Mapping[str, Array] | None = None,
    **kwargs,
) -> dict[str, Array]:
    """Whole trajectory [length, *shape] per modality, in model units, from one step.

    cond_obs: name -> [*shape] in dataset units (uint8 image, raw joints) at step `cond_step`; a
    modality absent from cond_obs, or with available[name] False, is missing (fed as the dropout
    value 0). Returns model units (float32; images in [0, 1], vectors raw * scale), clipped to the
    training min/max. See `rollout_normalized` for the scheme; jit with `length` static.
    """
    specs = model.specs
    if not any(s.name in cond_obs for s in specs):
        raise ValueError("rollout: cond_obs holds none of the model's modalities")
    available = dict(available or {})
    cond, avail = {}, {}
    for s in specs:
        if s.name in cond_obs:
            cond[s.name] = normalize(specs, stats, {s.name: cond_obs[s.name]})[s.name]
            avail[s.name] = jnp.asarray(available.get(s.name, True), bool)
        else:
            cond[s.name] = jnp.zeros(s.shape, jnp.float32)
            avail[s.name] = jnp.bool_(False)
    traj = rollout_normalized(model, params, cond, avail, cond_step, length, **kwargs)
    return denormalize(specs, stats, traj)
