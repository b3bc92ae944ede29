"""DMBN with the paper's architecture and settings (appendix B): 128x128x3 images + 7 joints,
Adam lr 1e-4, obs_max 5, p ~ U(0, 1), w = 1 during training, Gaussian NLL with loss weights
image 1 / joint 0.01, hand-opening column x10.

Differences from the paper, on purpose:
- batch_size 32 trajectories x num_targets 4 target times per step instead of 1 x 1: the
  same estimator of the same loss, with less gradient noise and far better accelerator use.
  200k steps see 25.6M target samples (the paper's 1M steps at batch 1 saw 1M).
  ``--config.train.batch_size=1 --config.train.num_targets=1 --config.train.steps=1000000``
  reproduces the paper's schedule exactly.
- The published notebook trains on pushes only (a bug); here both actions are used.

Usage: python -m experiments.train --config=experiments/configs/dmbn.py --workdir=runs/dmbn
"""

import ml_collections

from dmbn_jax.model import paper_model_config
from dmbn_jax.training.evaluate import default_eval_config


def get_config() -> ml_collections.ConfigDict:
    config = ml_collections.ConfigDict()

    config.model = paper_model_config(image_size=128)
    config.model.name = "dmbn"
    config.model.dtype = "float32"  # compute dtype of conv/dense; params stay float32
    # Same parameters and values either way; 's2d' decoder tail and encoder stem train fastest
    # on a GPU (2.2x 'direct' on an H200), 'fused' / 'direct' are faster on a CPU
    # (measurements: BUILD.md, "Convolution paths").
    config.model.upsample_conv = "s2d"
    config.model.encoder_stem = "s2d"

    config.data = ml_collections.ConfigDict()
    # A dataset directory, 'reference' (published data), 'simulate' or 'auto' (experiments/
    # datasets.py resolves it; training receives the dataset).
    config.data.source = "reference"
    # '' = $DMBN_REFERENCE_DATA, else ../shared/reference_data/data2020 beside the repository
    config.data.reference_src = ""
    config.data.train_split = "train"
    config.data.eval_split = "val"
    # 'auto' | 'always' (a copy per device) | 'sharded' (split by episode over the devices)
    # | 'never' (host gather per step); see dmbn_jax/training/input_pipeline.py
    config.data.on_device = "auto"
    config.data.device_fraction = 0.5  # 'auto': on device if it takes <= this of its memory

    config.train = ml_collections.ConfigDict()
    config.train.seed = 0
    config.train.steps = 200_000
    config.train.batch_size = 32  # global batch: trajectories per step (paper: 1)
    config.train.num_targets = 4  # target times per trajectory (paper: 1)
    config.train.obs_max = 5
    config.train.learning_rate = 1e-4
    config.train.grad_clip_norm = 0.0  # 0 = off (the paper does not clip)
    config.train.availability = "ones"  # 'ones' (paper) | 'drop'
    config.train.drop_prob = 0.5  # per-modality drop probability for 'drop'
    config.train.dirichlet_alpha = 1.0  # p ~ Dirichlet(alpha 1_M); M = 2: p ~ U(0, 1)
    config.train.log_every = 100
    config.train.eval_every = 5_000
    config.train.checkpoint_every = 5_000
    config.train.keep_checkpoints = 3
    config.train.progress = True
    config.train.allow_config_change = False
    config.train.allow_finished = False  # True: a workdir past train.steps is used as it is
    config.train.debug_nan_step = -1  # >= 0: NaN targets at that step (tests the guard)
    config.train.debug_nan_modality = "joint"

    config.eval = default_eval_config(chunk_episodes=2)

    config.figure = ml_collections.ConfigDict()
    config.figure.enabled = True  # quickstart figure at the end of training
    config.figure.split = "val"
    config.figure.episode = 0  # position within the split
    config.figure.num_frames = 8
    return config
