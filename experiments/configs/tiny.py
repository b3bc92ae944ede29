"""A tiny DMBN training config (a two-stage model on 16x16 images) for tests, benchmarks and
smoke runs on a CPU.

python -m experiments.train --config=experiments/configs/tiny.py:<dataset dir> --workdir=...
"""

from __future__ import annotations

import os

import ml_collections

from dmbn_jax.model import image_modality_config, vector_modality_config
from dmbn_jax.model.config import PAPER_JOINT_SCALE
from experiments.configs import dmbn


def tiny_train_config(
    dataset: str | os.PathLike, image_size: int = 16, steps: int = 20
) -> ml_collections.ConfigDict:
    """A full training config on ``dataset`` with a tiny two-stage model, for tests and smoke
    runs on CPU."""
    config = dmbn.get_config()
    model = ml_collections.ConfigDict()
    model.name = "dmbn"
    model.dtype = "float32"
    model.latent_dim = 32
    model.decoder_dense = 64  # the decoder starts at (S/4)x(S/4) from this many features
    model.shared_dense = True
    model.std_param = "softplus"
    model.modalities = ml_collections.ConfigDict()
    model.modalities.image = image_modality_config(
        image_size, encoder=(4, 8), decoder=(8, 4), refine=()
    )
    model.modalities.joint = vector_modality_config(
        7, scale=PAPER_JOINT_SCALE, encoder=(32,), decoder=(32,)
    )
    config.model = model
    config.data.source = str(dataset)
    config.train.steps = steps
    config.train.batch_size = 4
    config.train.num_targets = 2
    config.train.learning_rate = 3e-3
    # constant lr: the recipe's 1,000-step warm-up would leave a 20-step run at lr ~ 0
    config.train.update(lr_schedule="constant", warmup_steps=0)
    config.train.log_every = 5
    config.train.eval_every = 10
    config.train.checkpoint_every = 10
    config.train.progress = False
    config.eval.chunk_episodes = 2
    config.figure.enabled = False
    return config


def get_config(dataset: str = "") -> ml_collections.ConfigDict:
    """``tiny_train_config`` on the dataset directory given after the file name."""
    if not dataset:
        raise ValueError(
            "tiny.py needs a dataset directory after its name: "
            "--config=experiments/configs/tiny.py:<dataset dir>"
        )
    return tiny_train_config(dataset)
