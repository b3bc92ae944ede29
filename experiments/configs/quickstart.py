"""Quickstart: a small DMBN trained on CPU in minutes, then the quickstart figure.

python -m experiments.train --config=experiments/configs/quickstart.py --workdir=runs/quickstart

Data: the published DMBN data (imported once into <workdir>/data) when it is found, else a
40-episode dataset collected with our MuJoCo world into <workdir>/sim (a fresh machine), unless
--config.data.source=<dataset dir | reference | simulate> is given. Images are block-averaged
128 -> 64. The model keeps the paper's structure (conv encoder/decoder stages, mean
aggregation, blending, Gaussian NLL) with four stages instead of six, far fewer channels, and a
10x learning rate (warm-up, then cosine decay), so that a few thousand steps on two CPU cores
show learning.

The recipe: image std fixed at 1 (``std_param='fixed'``, an MSE) and the image NLL averaged
over pixel positions (the authors' reduction); why, with the measurements on both data
sources: docs/results/recipe.md.
Writes <workdir>/quickstart.png: a validation episode conditioned on one image before contact.
"""

import ml_collections

from dmbn_jax.model import image_modality_config, vector_modality_config
from dmbn_jax.model.config import PAPER_JOINT_SCALE
from experiments.configs import dmbn


def quickstart_model_config() -> ml_collections.ConfigDict:
    model = ml_collections.ConfigDict()
    model.name = "dmbn"
    model.dtype = "float32"
    model.latent_dim = 64
    # Four stages each way: the decoder starts from a 4x4x32 grid (4 * 4 * 32 = 512 features).
    # With six stages a 64x64 decoder would start from 1x1, where nearest upsampling makes every
    # position equal and only the convs' zero padding can create layout: blobs, not scenes.
    model.decoder_dense = 512
    model.shared_dense = True
    # Pixels weighted equally (an MSE), as the authors' nearly constant std does, without its
    # runaway gradient (see the module doc and model/decoders.py).
    model.std_param = "fixed"
    model.modalities = ml_collections.ConfigDict()
    model.modalities.image = image_modality_config(
        64,
        encoder=(8, 16, 32, 32),
        decoder=(32, 32, 16, 8),
        refine=(),
        loss_reduction="mean_positions",
    )
    model.modalities.joint = vector_modality_config(
        7, scale=PAPER_JOINT_SCALE, encoder=(64, 64), decoder=(128, 64), loss_weight=0.01
    )
    return model


def get_config() -> ml_collections.ConfigDict:
    config = dmbn.get_config()
    config.model = quickstart_model_config()
    config.train.steps = 2500
    config.train.batch_size = 8
    config.train.num_targets = 4
    config.train.learning_rate = 1e-3
    config.train.update(lr_schedule="cosine", warmup_steps=100, final_lr_fraction=0.0)
    config.train.log_every = 50
    config.train.eval_every = 1250
    config.train.checkpoint_every = 1250
    config.eval.chunk_episodes = 5
    # 'auto': the published data when ../shared has it, else 40 episodes from our simulator.
    config.data.source = "auto"
    config.data.simulate_episodes = 40
    config.data.simulate_image_size = 64
    config.data.simulate_seed = 0
    return config
