"""DMBN with the image modality only (paper 5.7, Table 1's "Only Image Model"): the paper's
architecture and settings (configs/dmbn.py) without the joint encoder and decoder.

python -m experiments.train --config=experiments/configs/dmbn_image_only.py --workdir=runs/img

With one modality there is nothing to blend (p = 1, w = 1). The validation conditioning step
("just before contact") then uses the object's motion alone: the hand opening is a joint value,
which this model does not load (for grasps the step comes later than with the joint model).
"""

import ml_collections

from experiments.configs import dmbn

DROPPED = "joint"


def image_only(config: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
    """A copy of a DMBN training config with the joint modality removed (and its uses)."""
    config = config.copy_and_resolve_references()
    modalities = config.model.modalities
    if DROPPED not in modalities or "image" not in modalities:
        raise ValueError(f"expected image and {DROPPED} modalities, got {sorted(modalities)}")
    config.model.modalities = ml_collections.ConfigDict({"image": modalities.image})
    config.eval.hand_modality = ""
    config.eval.hand_index = -1
    if config.train.get("debug_nan_modality") == DROPPED:
        config.train.debug_nan_modality = "image"
    return config


def get_config() -> ml_collections.ConfigDict:
    return image_only(dmbn.get_config())
