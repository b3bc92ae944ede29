"""The MVAE baseline as the DMBN paper ran it (section 5.2, appendix C; authors' PyTorch code).

Model: per-modality inputs [x_t, x_(t+1)] (image 128x128x6, joint 14), DMBN's encoder/decoder
stages (image conv 32-64-64-128-128-256, Dense 128 + ReLU; joint 32-64-64-128-128-256-128),
shared Dense 256 + tanh -> (mu, log sigma) of a 128-d latent, shared Dense 256 + ReLU split
128/128 into the decoders, which predict both halves (means only). Loss: MSE averaged over the
modalities in [-1, 1] units (one global min/max per modality), no KL (kl_weight 0), z = mu.
Denoising: per example one of {none, t, t+1} halves set to -2 (uniform), whole-modality dropout
0.5 to the value 0, all modalities kept where every one would be dropped (authors' rule).
Training: batch 128 of (t, t+1) pairs, 200 epochs over the training pairs, Adam with AMSGrad.

Learning rate: 5e-4 (default) is what the authors' MVAE code used; the paper's appendix C says
1e-3. ``--config=experiments/configs/mvae.py:appendix`` selects 1e-3 (or set
``--config.train.learning_rate``). The joint modality is not rescaled (the authors' MVAE has no
x10 on the hand column); set ``--config.model.modalities.joint.scale`` to change that.

Evaluation is DMBN's protocol: condition on the step before contact (image only, joint only,
both), roll the whole trajectory out forward and backward, errors per pixel (MSE, [0, 1]) and
per joint value (MSE, raw units), same metric names as DMBN.

Usage: python -m experiments.train --config=experiments/configs/mvae.py --workdir=runs/mvae
"""

import ml_collections

from dmbn_jax.model import image_modality_config, vector_modality_config
from dmbn_jax.training.evaluate import default_eval_config

LEARNING_RATES = {"code": 5e-4, "appendix": 1e-3}


def get_config(variant: str = "code") -> ml_collections.ConfigDict:
    """variant 'code' (lr 5e-4, authors' code) or 'appendix' (lr 1e-3, paper appendix C)."""
    variant = variant or "code"
    if variant not in LEARNING_RATES:
        raise ValueError(
            f"unknown mvae config variant {variant!r}; use one of {list(LEARNING_RATES)}"
        )
    config = ml_collections.ConfigDict()

    config.model = ml_collections.ConfigDict()
    config.model.name = "mvae"
    config.model.feature_dim = 128  # per-modality encoder output, slice of the shared decoder
    config.model.latent_dim = 128
    config.model.sample_latent = False  # True: z = mu + sigma * eps in training (authors: False)
    config.model.kl_weight = 0.0  # the paper's MVAE drops the KL term
    config.model.mask_value = -2.0  # denoising mask of one half of a pair
    config.model.drop_value = 0.0  # a dropped / missing modality
    config.model.clip = True  # rollout: clip every prediction to [-1, 1] before feeding it back
    config.model.modalities = ml_collections.ConfigDict()
    config.model.modalities.image = image_modality_config(
        128, refine=(16, 12), loss_weight=1.0, encoder_out_relu=True
    )
    config.model.modalities.joint = vector_modality_config(
        7,
        scale=1.0,
        decoder=(256, 128, 128, 64, 64, 32),
        loss_weight=1.0,
        encoder_out_relu=True,
    )

    config.data = ml_collections.ConfigDict()
    config.data.source = "reference"  # a dataset directory, or 'reference' (published data)
    config.data.reference_src = ""  # '' = $DMBN_REFERENCE_DATA, else ../shared/reference_data
    config.data.train_split = "train"
    config.data.eval_split = "val"
    config.data.on_device = "auto"  # 'auto' | 'always' | 'never' (host gather per step)
    config.data.device_fraction = 0.5

    config.train = ml_collections.ConfigDict()
    config.train.seed = 0
    config.train.num_epochs = 200
    config.train.steps = 0  # 0 = num_epochs * ceil(training pairs / batch_size)
    config.train.batch_size = 128  # (t, t+1) pairs per step
    config.train.learning_rate = LEARNING_RATES[variant]
    config.train.amsgrad = True  # False: plain Adam
    config.train.half_mask_probs = (1 / 3, 1 / 3, 1 / 3)  # none, t, t+1
    config.train.drop_prob = 0.5
    config.train.log_every = 100
    config.train.eval_every = 2_000
    config.train.checkpoint_every = 2_000
    config.train.keep_checkpoints = 3
    config.train.progress = True
    config.train.allow_config_change = False
    config.train.allow_finished = False  # True: a workdir past train.steps is used as it is

    config.eval = default_eval_config(chunk_episodes=4)  # the DMBN rule and metrics
    return config
