"""Data types shared by the trainers, the input pipeline and the analysis (brax's
``training/types.py``): a module with no project imports, so the train steps need not import
the input pipeline to name their data."""

from __future__ import annotations

import jax
from flax import struct


@struct.dataclass
class TrajectoryData:
    """Padded trajectories (jax or numpy arrays).

    arrays: name -> [N, Tmax, *shape] (stored dtype, zero padded); t: [N, Tmax] float32 in [0, 1];
    lengths: [N] int32 (number of valid steps, >= 1).
    """

    arrays: dict
    t: jax.Array
    lengths: jax.Array
