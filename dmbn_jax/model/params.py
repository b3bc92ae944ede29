"""Helpers around model variables: example inputs (for init / eval_shape) and parameter counts."""

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from dmbn_jax.model.config import DMBNConfig


def dummy_inputs(config: DMBNConfig, batch: int = 1, num_obs: int = 1, num_targets: int = 1):
    """Zero inputs of the right shapes for ``DMBN.init``: (obs, obs_t, obs_mask, w, p, t_target).

    All observations are marked present, w = 1 and p = 1/M.
    """
    specs = config.specs
    m = len(specs)
    obs = {k: jnp.zeros((batch, num_obs, *s.shape), jnp.float32) for k, s in specs.items()}
    mask = {k: jnp.ones((batch, num_obs), bool) for k in specs}
    obs_t = jnp.zeros((batch, num_obs), jnp.float32)
    w = jnp.ones((batch, m), jnp.float32)
    p = jnp.full((batch, m), 1.0 / m, jnp.float32)
    t_target = jnp.zeros((batch, num_targets), jnp.float32)
    return obs, obs_t, mask, w, p, t_target


def count_params(params: Any) -> int:
    """Total number of scalars in a pytree of arrays or ShapeDtypeStructs."""
    return int(sum(np.prod(x.shape, dtype=np.int64) for x in jax.tree.leaves(params)))
