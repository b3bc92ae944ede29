"""The DMBN Linen module: encoders -> masked mean per modality -> blend (Eq. 3) -> decoders.

The module takes a ``DMBNConfig`` (model/config.py; ``DMBNConfig.from_config(config.model)``
builds it from a run's ConfigDict). Inputs are in model units (see
``dmbn_jax.model.modalities``). Modality order (columns of ``w`` and ``p``) is
``config.names``: sorted names, e.g. ('image', 'joint').

Parameter tree: ``encoders_<name>``, ``decoders_<name>`` and ``trunk`` (shared Dense on
[R, t]) or ``trunks_<name>`` when ``config.shared_dense`` is False.

Convolutions and dense layers compute in ``config.dtype`` (default float32; parameters always
float32); latents, the masked mean, the blend (Eq. 3) and the returned means/stds are float32.
"""

from collections.abc import Mapping

import flax.linen as nn
import jax.numpy as jnp

from dmbn_jax.model.blending import blend, is_concrete, masked_mean
from dmbn_jax.model.config import DMBNConfig
from dmbn_jax.model.decoders import DecoderTrunk, make_decoder
from dmbn_jax.model.encoders import make_encoder
from dmbn_jax.model.modalities import ModalitySpec

Array = jnp.ndarray


def _check_obs(
    specs: Mapping[str, ModalitySpec],
    obs: Mapping[str, Array],
    obs_t: Array,
    obs_mask: Mapping[str, Array],
) -> None:
    unknown = sorted(set(obs) - set(specs))
    if unknown:
        raise ValueError(f"obs has unknown modalities {unknown}; model has {list(specs)}")
    if obs_t.ndim != 2:
        raise ValueError(f"obs_t must be [B, N], got {obs_t.shape}")
    for name, x in obs.items():
        spec = specs[name]
        if tuple(x.shape) != (*obs_t.shape, *spec.shape):
            raise ValueError(
                f"obs[{name!r}] must be [B, N, *{spec.shape}] = {(*obs_t.shape, *spec.shape)}, "
                f"got {x.shape}"
            )
        if not jnp.issubdtype(x.dtype, jnp.floating):
            raise ValueError(
                f"obs[{name!r}] has dtype {x.dtype}; convert with to_model_units first"
            )
        if name not in obs_mask:
            raise ValueError(f"obs_mask has no entry for observed modality {name!r}")
        if tuple(obs_mask[name].shape) != tuple(obs_t.shape):
            raise ValueError(
                f"obs_mask[{name!r}] must be [B, N] = {obs_t.shape}, got {obs_mask[name].shape}"
            )


class DMBN(nn.Module):
    """Deep Modality Blending Network of a ``DMBNConfig`` (validated when it was built)."""

    config: DMBNConfig

    def __post_init__(self) -> None:
        if not isinstance(self.config, DMBNConfig):
            raise TypeError(
                f"DMBN takes a DMBNConfig, got {type(self.config).__name__}; build it once with "
                "DMBNConfig.from_config(config.model)"
            )
        super().__post_init__()

    def setup(self) -> None:
        self.names = self.config.names
        self.specs = self.config.modalities
        self.latent_dim = self.config.latent_dim
        self.std_param = self.config.std_param
        dtype = self.config.compute_dtype
        features = self.config.decoder_dense
        stem, op = self.config.encoder_stem, self.config.conv_op
        self.encoders = {
            s.name: make_encoder(s, self.latent_dim, dtype, stem, op) for s in self.specs
        }
        upsample = self.config.upsample_conv
        self.decoders = {
            s.name: make_decoder(s, self.std_param, dtype, upsample, op) for s in self.specs
        }
        if self.config.shared_dense:
            self.trunk = DecoderTrunk(features, dtype)
        else:
            self.trunks = {s.name: DecoderTrunk(features, dtype) for s in self.specs}

    def _spec_dict(self) -> dict[str, ModalitySpec]:
        return dict(zip(self.names, self.specs, strict=True))

    def encode(
        self,
        obs: Mapping[str, Array],
        obs_t: Array,
        obs_mask: Mapping[str, Array],
        max_obs: int | None = None,
    ) -> dict[str, Array]:
        """Per-observation latents R^m_i.

        obs: name -> [B, N, *shape] (a subset of modalities is allowed), obs_t: [B, N],
        obs_mask: name -> [B, N] bool. Returns name -> [B, N, latent]. Masked-out entries are
        encoded from zeros (so their garbage cannot reach values or gradients).

        max_obs (static): encode only the observations present, packed: at most ``max_obs``
        of a modality in the whole batch (a bound the caller knows, e.g. the training
        sampler's ``packed_size``); masked-out entries are then not encoded and their latents
        are 0. Present ones get the same latents either way. More than ``max_obs`` present:
        ValueError on concrete masks, NaN latents under jit (loud, not silent).
        """
        specs = self._spec_dict()
        _check_obs(specs, obs, obs_t, obs_mask)
        b, n = obs_t.shape
        out = {}
        for name, x in obs.items():
            mask = obs_mask[name].astype(bool).reshape(b * n)
            x, t = x.reshape(b * n, *specs[name].shape), obs_t.reshape(b * n)
            if max_obs is None or max_obs >= b * n:
                lat = self._encode_rows(name, x, t, mask)
            else:
                lat = self._encode_packed(name, x, t, mask, max_obs)
            out[name] = lat.reshape(b, n, self.latent_dim)
        return out

    def _encode_rows(self, name: str, x: Array, t: Array, mask: Array) -> Array:
        """x [R, *shape], t [R], mask [R] -> float32 latents [R, latent] (masked rows from 0)."""
        x = jnp.where(mask.reshape(-1, *([1] * (x.ndim - 1))), x, 0.0)
        # float32 latents: Eq. 2-3 run in full precision whatever the compute dtype.
        return self.encoders[name](x, jnp.where(mask, t, 0.0)).astype(jnp.float32)

    def _encode_packed(self, name: str, x: Array, t: Array, mask: Array, max_obs: int) -> Array:
        """Like ``_encode_rows``, encoding only the (at most max_obs) present rows."""
        rows = mask.shape[0]
        if is_concrete(mask) and int(jnp.sum(mask)) > max_obs:
            raise ValueError(
                f"obs_mask[{name!r}] has {int(jnp.sum(mask))} observations, more than "
                f"max_obs={max_obs}"
            )
        # Slot j of the packed batch holds the j-th present row (unused slots: row 'rows').
        src = jnp.nonzero(mask, size=max_obs, fill_value=rows)[0]
        used = src < rows
        src = jnp.minimum(src, rows - 1)
        packed = self._encode_rows(name, x[src], t[src], used)  # [max_obs, latent]
        slot = jnp.clip(jnp.cumsum(mask) - 1, 0, max_obs - 1)
        lat = jnp.where(mask[:, None], packed[slot], 0.0)
        return jnp.where(jnp.sum(mask) > max_obs, jnp.nan, lat)

    def aggregate(
        self,
        obs: Mapping[str, Array],
        obs_t: Array,
        obs_mask: Mapping[str, Array],
        max_obs: int | None = None,
    ) -> dict[str, tuple[Array, Array]]:
        """Eq. 2 per modality: name -> (R^m [B, latent] (0 where none), count [B] int32).
        max_obs: see ``encode``."""
        latents = self.encode(obs, obs_t, obs_mask, max_obs)
        return {name: masked_mean(lat, obs_mask[name]) for name, lat in latents.items()}

    def represent(
        self,
        obs: Mapping[str, Array],
        obs_t: Array,
        obs_mask: Mapping[str, Array],
        w: Array,
        p: Array,
        max_obs: int | None = None,
    ) -> Array:
        """Blended representation R [B, latent] (Eq. 3).

        w (availability), p (blending weights): [B, M] in model order. A modality with
        p_m w_m == 0, with no observation in its mask, or absent from ``obs`` does not
        influence R at all. A row where no modality remains: ValueError on concrete inputs,
        NaN under jit (see ``blend``). During init every modality must be in ``obs``.
        max_obs: encode only the observations present, at most that many per modality (see
        ``encode``); the same R.
        """
        specs = self._spec_dict()
        _check_obs(specs, obs, obs_t, obs_mask)
        m = len(self.names)
        if w.shape != (obs_t.shape[0], m) or p.shape != w.shape:
            raise ValueError(
                f"w and p must be [B, M] = {(obs_t.shape[0], m)}, got {w.shape}, {p.shape}"
            )
        if self.is_initializing():
            missing = [k for k in specs if k not in obs]
            if missing:
                raise ValueError(f"init needs every modality in obs; missing {missing}")
        active = p * w > 0
        masks = {k: obs_mask[k].astype(bool) & active[:, self.names.index(k), None] for k in obs}
        agg = self.aggregate(obs, obs_t, masks, max_obs)
        zeros = jnp.zeros((obs_t.shape[0], self.latent_dim), jnp.float32)
        reps, seen = [], []
        for name in self.names:
            rep, count = agg.get(name, (zeros, jnp.zeros(obs_t.shape[0], jnp.int32)))
            reps.append(rep)
            seen.append(count > 0)
        w_eff = jnp.where(jnp.stack(seen, axis=1), w, 0.0)
        return blend(jnp.stack(reps, axis=1), w_eff, p)

    def decode(self, r: Array, t_target: Array) -> dict[str, tuple[Array, Array]]:
        """All K target times at once. r: [B, latent], t_target: [B, K].

        Returns name -> (mean [B, K, *shape], std [B, K, *shape]).
        """
        if r.ndim != 2 or t_target.ndim != 2 or t_target.shape[0] != r.shape[0]:
            raise ValueError(
                f"decode: r [B, L] and t_target [B, K], got {r.shape}, {t_target.shape}"
            )
        b, k = t_target.shape
        h = jnp.concatenate(
            [jnp.broadcast_to(r[:, None, :], (b, k, r.shape[-1])), t_target[..., None]], axis=-1
        ).reshape(b * k, r.shape[-1] + 1)
        shared = self.trunk(h) if self.config.shared_dense else None
        out = {}
        for spec in self.specs:
            feats = shared if shared is not None else self.trunks[spec.name](h)
            mean, std = self.decoders[spec.name](feats)
            out[spec.name] = (mean.reshape(b, k, *spec.shape), std.reshape(b, k, *spec.shape))
        return out

    def __call__(
        self,
        obs: Mapping[str, Array],
        obs_t: Array,
        obs_mask: Mapping[str, Array],
        w: Array,
        p: Array,
        t_target: Array,
        max_obs: int | None = None,
    ) -> dict[str, tuple[Array, Array]]:
        """Predict every modality at every target time; see ``represent`` and ``decode``."""
        return self.decode(self.represent(obs, obs_t, obs_mask, w, p, max_obs), t_target)
