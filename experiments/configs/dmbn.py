"""DMBN with the paper's architecture and settings (appendix B): 128x128x3 images + 7 joints,
Adam lr 1e-4, obs_max 5, p ~ U(0, 1), w = 1 during training, Gaussian NLL with loss weights
image 1 / joint 0.01, hand-opening column x10.

Differences from the paper: batch_size 32 trajectories x num_targets 4 target times per step
instead of 1 x 1 (the same loss estimator); both actions (the published notebook trains on
pushes only); the recipe: image std fixed at 1 (``std_param='fixed'``), the image NLL averaged
over pixel positions, lr 3e-4 after a 1,000-step warm-up with a cosine decay to 0 at
train.steps. Why, with the measurements: docs/results/recipe.md.
``--config.train.batch_size=1 --config.train.num_targets=1 --config.train.steps=1000000``
reproduces the paper's schedule.

Usage: python -m experiments.train --config=experiments/configs/dmbn.py --workdir=runs/dmbn
       python -m experiments.train --config=experiments/configs/dmbn.py:authors ...

``:authors`` is what the authors' notebook does (reference_notes.md), as one configuration:
image std softplus(sigmoid(raw)), the image NLL averaged over pixel positions (channels summed;
joint NLL summed over its 7 values; weights 1 and 0.01), a ReLU on the image latent, one target
per trajectory that is never an observed step, batch 1, Adam lr 1e-4 (constant), 1M steps.
Both actions are used (their notebook's push-only bug is not reproduced).
"""

import ml_collections

from dmbn_jax.model import paper_model_config
from dmbn_jax.training.evaluate import default_eval_config

VARIANTS = ("", "authors")


def get_config(variant: str = "") -> ml_collections.ConfigDict:
    """'' (default): the paper's model with our recipe; 'authors': the authors' settings."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown dmbn config variant {variant!r}; use one of {VARIANTS}")
    config = ml_collections.ConfigDict()

    config.model = paper_model_config(image_size=128)
    config.model.name = "dmbn"
    config.model.std_param = "fixed"  # image std 1: an MSE (see the module doc)
    config.model.modalities.image.loss_reduction = "mean_positions"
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
    config.train.steps = 50_000
    config.train.batch_size = 32  # global batch: trajectories per step (paper: 1)
    config.train.num_targets = 4  # target times per trajectory (paper: 1)
    config.train.obs_max = 5
    config.train.learning_rate = 3e-4  # the paper: 1e-4, constant
    # 'constant' (paper) | 'cosine': decay to final_lr_fraction x lr at train.steps |
    # 'late_cosine': constant, then that decay over the last third of the run (a config may
    # set train.decay_fraction); all after a linear warm-up over warmup_steps (0 = none).
    config.train.lr_schedule = "cosine"
    config.train.warmup_steps = 1_000
    config.train.final_lr_fraction = 0.0
    config.train.grad_clip_norm = 0.0  # 0 = off (the paper does not clip)
    # 'all': targets from every step; 'unobserved': never an observed step (authors).
    config.train.target_sampling = "all"
    # Collapse detector (training/loop.py): warn when a validation error is >= tolerance x the
    # error of predicting the training mean everywhere (0 = off), or when the gradient norm is
    # below collapse_grad_norm (0 = off).
    config.train.collapse_tolerance = 1.0
    config.train.collapse_grad_norm = 0.0
    # Wall budget in seconds from the start of the loop, compiles included (0 = none): the run
    # evaluates, saves and stops at the first log boundary past it (benchmarks/gpu_quality.sh).
    config.train.time_limit_s = 0.0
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
    if variant == "authors":
        authors_settings(config)
    return config


def authors_settings(config: ml_collections.ConfigDict) -> None:
    """The authors' choices (see the module doc), in place; the architecture is kept."""
    config.model.std_param = "authors"
    config.model.modalities.image.loss_reduction = "mean_positions"
    config.model.modalities.image.encoder.out_relu = True
    config.model.modalities.joint.loss_weight = 0.01
    config.model.modalities.image.loss_weight = 1.0
    config.train.update(
        target_sampling="unobserved",
        batch_size=1,
        num_targets=1,
        learning_rate=1e-4,
        lr_schedule="constant",
        warmup_steps=0,
        steps=1_000_000,
        availability="ones",
        obs_max=5,
    )
