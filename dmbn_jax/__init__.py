"""Deep Modality Blending Networks in JAX.

The query API (see README.md, "Querying a trained model"):

    import dmbn_jax
    config, params = dmbn_jax.restore("runs/quickstart")
    out = dmbn_jax.predict(params, config, {"image": (t_obs, frames)}, {"image": 1.0}, t_query)

``restore``, ``predict`` and ``predict_batch`` come from ``dmbn_jax.inference``,
``load_dataset`` from ``dmbn_jax.data``. They are imported on first use, so that
``import dmbn_jax.data`` (the simulator's render workers) stays free of JAX and orbax.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

__version__ = "0.1.0"  # pyproject.toml reads it from here

_EXPORTS = {
    "restore": "dmbn_jax.inference",
    "predict": "dmbn_jax.inference",
    "predict_batch": "dmbn_jax.inference",
    "load_dataset": "dmbn_jax.data",
}
__all__ = ["__version__", "load_dataset", "predict", "predict_batch", "restore"]

if TYPE_CHECKING:
    from dmbn_jax.data import load_dataset
    from dmbn_jax.inference import predict, predict_batch, restore


def __getattr__(name: str):
    if name in _EXPORTS:
        # lazy: the exports pull in JAX, Flax and orbax; `import dmbn_jax.data` must not
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'dmbn_jax' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})
