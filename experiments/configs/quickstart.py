"""Quickstart: a small DMBN trained on CPU in minutes, then the quickstart figure.

python -m experiments.train --config=experiments/configs/quickstart.py --workdir=runs/quickstart

Data: the published DMBN data (imported once into <workdir>/data) when it is found, else a
100-episode dataset collected with our MuJoCo world into <workdir>/sim (a fresh machine; splits
80 / 10 / 10), unless --config.data.source=<dataset dir | reference | simulate> is given. Images
are block-averaged to 32x32. The model keeps the paper's structure (conv encoder/decoder stages,
mean aggregation, blending, Gaussian NLL) with three stages instead of six and far fewer
channels; ``quickstart_model_config(64)`` is the earlier 64x64 model (four stages).

The CPU recipe (chosen on validation with experiments/learning_curve.py; the measurements:
docs/results/cpu_recipe.md, docs/results/cpu_recipe_late_decay.md, docs/results/recipe.md):
B 8 x K 4, lr 1e-3 constant for two thirds of 18,000 steps then a cosine decay to 0
(``lr_schedule='late_cosine'``), the 'fused' convolution path, image std fixed at 1
(``std_param='fixed'``, an MSE) and the image NLL averaged over pixel positions (the authors'
reduction).
Writes <workdir>/quickstart.png: a validation episode conditioned on one image before contact.
"""

import ml_collections

from dmbn_jax.model import image_modality_config, vector_modality_config
from dmbn_jax.model.config import PAPER_JOINT_SCALE
from experiments.configs import dmbn

# The model's widths per image size: 64 is the earlier quickstart model (four stages, the
# decoder from a 4x4x32 grid), 32 the CPU recipe's (three stages, from a 4x4x64 grid).
WIDTHS = {
    32: dict(encoder=(16, 32, 64), decoder=(64, 32, 16), latent_dim=128),
    64: dict(encoder=(8, 16, 32, 32), decoder=(32, 32, 16, 8), latent_dim=64),
}
IMAGE_SIZE = 32  # the CPU recipe's (docs/results/cpu_recipe.md)


def quickstart_model_config(image_size: int = IMAGE_SIZE) -> ml_collections.ConfigDict:
    """The quickstart model at ``image_size`` (a key of WIDTHS)."""
    if image_size not in WIDTHS:
        raise ValueError(f"quickstart image size must be one of {sorted(WIDTHS)}, got {image_size}")
    widths = WIDTHS[image_size]
    model = ml_collections.ConfigDict()
    model.name = "dmbn"
    model.dtype = "float32"
    model.latent_dim = widths["latent_dim"]
    # The decoder starts from a 4x4 grid: with more stages a small image would start from 1x1,
    # where nearest upsampling makes every position equal and only the convs' zero padding can
    # create layout: blobs, not scenes.
    start = image_size // 2 ** len(widths["decoder"])
    model.decoder_dense = start * start * widths["decoder"][0]
    model.shared_dense = True
    # Pixels weighted equally (an MSE), as the authors' nearly constant std does, without its
    # runaway gradient (see the module doc and model/decoders.py).
    model.std_param = "fixed"
    model.upsample_conv = "fused"  # the fastest path on a CPU (BUILD.md, "Convolution paths")
    model.encoder_stem = "direct"
    model.modalities = ml_collections.ConfigDict()
    model.modalities.image = image_modality_config(
        image_size,
        encoder=widths["encoder"],
        decoder=widths["decoder"],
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
    # The CPU recipe (docs/results/cpu_recipe_late_decay.md): 32x32 images, B 8 x K 4, lr 1e-3
    # (a constant lr beat warm-up + cosine in 3/3 seeds at 1,500 steps), decayed over the last
    # third (a constant lr left the last point noisy), 18,000 steps: about 6-7 min of training
    # on 2 unloaded cores (~45 steps/s), the evaluations and the data aside. 6,000 constant
    # steps lost to pixel-NN on images in 2/2 seeds; these 18,000 win the mean in 2/3.
    config.train.steps = 18000
    config.train.batch_size = 8
    config.train.num_targets = 4
    config.train.learning_rate = 1e-3
    config.train.update(lr_schedule="late_cosine", warmup_steps=0, final_lr_fraction=0.0)
    config.train.log_every = 100
    config.train.eval_every = 1500
    config.train.checkpoint_every = 1500
    config.eval.chunk_episodes = 5
    # 'auto': the published data when ../shared has it, else 100 episodes from our simulator
    # (splits 80 / 10 / 10: a validation split of 10 episodes; ~51 s on 2 cores).
    config.data.source = "auto"
    config.data.simulate_episodes = 100
    config.data.simulate_image_size = 64  # collected at 64 (a multiple of 64), trained at 32
    config.data.simulate_seed = 0
    return config
