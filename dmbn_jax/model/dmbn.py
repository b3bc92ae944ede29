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

from dmbn_jax.model.blending import blend, masked_mean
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
        stem = self.config.encoder_stem
        self.encoders = {s.name: make_encoder(s, self.latent_dim, dtype, stem) for s in self.specs}
        upsample = self.config.upsample_conv
        self.decoders = {
            s.name: make_decoder(s, self.std_param, dtype, upsample) for s in self.specs
        }
        if self.config.shared_dense:
            self.trunk = DecoderTrunk(features, dtype)
        else:
            self.trunks = {s.name: DecoderTrunk(features, dtype) for s in self.specs}

    def _spec_dict(self) -> dict[str, ModalitySpec]:
        return dict(zip(self.names, self.specs, strict=True))

    def encode(
        self, obs: Mapping[str, Array], obs_t: Array, obs_mask: Mapping[str, Array]
    ) -> dict[str, Array]:
        """Per-observation latents R^m_i.

        obs: name -> [B, N, *shape] (a subset of modalities is allowed), obs_t: [B, N],
        obs_mask: name -> [B, N] bool. Returns name -> [B, N, latent]. Masked-out entries are
        encoded from zeros (so their garbage cannot reach values or gradients).
        """
        specs = self._spec_dict()
        _check_obs(specs, obs, obs_t, obs_mask)
        b, n = obs_t.shape
        out = {}
        for name, x in obs.items():
            keep = obs_mask[name].astype(bool).reshape(b, n, *([1] * len(specs[name].shape)))
            x = jnp.where(keep, x, 0.0).reshape(b * n, *specs[name].shape)
            t = jnp.where(obs_mask[name], obs_t, 0.0).reshape(b * n)
            # float32 latents: Eq. 2-3 run in full precision whatever the compute dtype.
            lat = self.encoders[name](x, t).astype(jnp.float32)
            out[name] = lat.reshape(b, n, self.latent_dim)
        return out

    def aggregate(
        self, obs: Mapping[str, Array], obs_t: Array, obs_mask: Mapping[str, Array]
    ) -> dict[str, tuple[Array, Array]]:
        """Eq. 2 per modality: name -> (R^m [B, latent] (0 where none), count [B] int32)."""
        latents = self.encode(obs, obs_t, obs_mask)
        return {name: masked_mean(lat, obs_mask[name]) for name, lat in latents.items()}

    def represent(
        self,
        obs: Mapping[str, Array],
        obs_t: Array,
        obs_mask: Mapping[str, Array],
        w: Array,
        p: Array,
    ) -> Array:
        """Blended representation R [B, latent] (Eq. 3).

        w (availability), p (blending weights): [B, M] in model order. A modality with
        p_m w_m == 0, with no observation in its mask, or absent from ``obs`` does not
        influence R at all. A row where no modality remains: ValueError on concrete inputs,
        NaN under jit (see ``blend``). During init every modality must be in ``obs``.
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
        agg = self.aggregate(obs, obs_t, masks)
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
    ) -> dict[str, tuple[Array, Array]]:
        """Predict every modality at every target time; see ``represent`` and ``decode``."""
        return self.decode(self.represent(obs, obs_t, obs_mask, w, p), t_target)
