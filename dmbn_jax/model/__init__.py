"""DMBN model: modality specs, encoders, blending (Eq. 3), decoders, Gaussian NLL.

The pure model: it imports nothing else of the project (tests/test_layering.py). Public API:
``DMBN(DMBNConfig.from_config(config.model))`` with ``__call__``/``encode``/``aggregate``/
``represent``/``decode``; ``blend``; ``gaussian_nll``, ``dmbn_loss``; the unit converters
``to_model_units`` / ``from_model_units`` / ``std_from_model_units``; the ConfigDict builders
``paper_model_config``, ``image_modality_config``, ``vector_modality_config``.
"""

from dmbn_jax.model.blending import blend, check_blend_weights, masked_mean
from dmbn_jax.model.config import (
    DMBNConfig,
    image_modality_config,
    paper_model_config,
    tiny_model_config,
    vector_modality_config,
)
from dmbn_jax.model.decoders import std_from_raw
from dmbn_jax.model.dmbn import DMBN
from dmbn_jax.model.losses import dmbn_loss, gaussian_nll, gaussian_nll_elementwise, modality_nlls
from dmbn_jax.model.modalities import (
    ModalitySpec,
    from_model_units,
    modality_names,
    modality_specs_from_config,
    std_from_model_units,
    to_model_units,
)
from dmbn_jax.model.params import count_params, dummy_inputs

__all__ = [
    "DMBN",
    "DMBNConfig",
    "ModalitySpec",
    "blend",
    "check_blend_weights",
    "count_params",
    "dmbn_loss",
    "dummy_inputs",
    "from_model_units",
    "gaussian_nll",
    "gaussian_nll_elementwise",
    "image_modality_config",
    "masked_mean",
    "modality_names",
    "modality_nlls",
    "modality_specs_from_config",
    "paper_model_config",
    "std_from_model_units",
    "std_from_raw",
    "tiny_model_config",
    "to_model_units",
    "vector_modality_config",
]
