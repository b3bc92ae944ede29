"""Models and training settings the experiment commands (experiments/exp_*.py) train when no
trained workdir is given: ``config.dmbn`` and ``config.mvae`` are complete training configs
(what ``python -m experiments.train`` takes), in three sizes.

--config=experiments/configs/experiments.py:paper   the paper's models (configs/dmbn.py,
                                                    configs/mvae.py): 128x128 images
--config=experiments/configs/experiments.py:small   64x64 images, narrow layers (the quickstart
                                                    DMBN and a matching MVAE); CPU scale, on 2
                                                    shared CPU cores (load 2-5): the DMBN ~5.5
                                                    min, the MVAE on 80 trajectories ~26 min;
                                                    exp_horizon 33 min in all
--config=experiments/configs/experiments.py:tiny    32x32 images, a few channels, 3 steps; for
                                                    tests and smoke runs on a CPU

Any field can be overridden, e.g. --config.dmbn.train.batch_size=8; --train_steps sets both
models' train.steps and --data both data sources.
"""

import ml_collections

from dmbn_jax.model import image_modality_config, vector_modality_config
from dmbn_jax.model.config import PAPER_JOINT_SCALE
from experiments.configs import ablation, dmbn, mvae, quickstart

VARIANTS = ("paper", "small", "tiny")


def _small(config: ml_collections.ConfigDict) -> None:
    d = config.dmbn
    # The quickstart's model at 64x64 (the MVAE's image size: both answer one evaluation set)
    # and its recipe, at the 2,500 steps this study's hour was measured with.
    d.model = quickstart.quickstart_model_config(64)
    q = quickstart.get_config().train
    for key in ("batch_size", "num_targets", "learning_rate"):
        d.train[key] = q[key]
    d.train.lr_schedule = "constant"  # measured so; the quickstart's late decay is not, here
    d.train.steps = 2_500
    d.train.update(warmup_steps=q.warmup_steps, eval_every=1_250, checkpoint_every=1_250)
    config.ablation.train_steps = 1_500  # its 9 variants in about an hour on 2 CPU cores
    # 5.2 on 2 CPU cores within an hour (measured: 41 min at load ~2): 10, 20 and all 80
    # training trajectories, one seed. Each size trains a DMBN (2,500 steps, ~5 min) and an
    # MVAE for its full 50 epochs, whose steps grow with the size (n=80: 2,100 steps, ~20 min).
    config.missing_modality.sizes = (10, 20, 80)
    config.missing_modality.seeds = (0,)
    m = config.mvae
    m.model.feature_dim = 64
    m.model.latent_dim = 64
    m.model.modalities.image = image_modality_config(
        64,
        encoder=(8, 16, 16, 32, 32, 32),
        decoder=(32, 32, 32, 16, 16, 8),
        refine=(8,),
        encoder_out_relu=True,
    )
    m.model.modalities.joint = vector_modality_config(
        7, scale=1.0, encoder=(64, 64), decoder=(128, 64), loss_weight=1.0, encoder_out_relu=True
    )
    m.train.num_epochs = 50


def _tiny(config: ml_collections.ConfigDict) -> None:
    config.ablation.train_steps = 0
    config.missing_modality.sizes = (2, 3)
    config.missing_modality.seeds = (0, 1)
    d = config.dmbn
    d.model.latent_dim = 8
    d.model.decoder_dense = 32
    d.model.modalities.image = image_modality_config(
        32, encoder=(4, 4, 4), decoder=(4, 4, 4), refine=()
    )
    d.model.modalities.joint = vector_modality_config(
        7, scale=PAPER_JOINT_SCALE, encoder=(8,), decoder=(8,), loss_weight=0.01
    )
    d.train.update(steps=3, batch_size=2, num_targets=2, log_every=1, progress=False)
    d.train.update(eval_every=1_000, checkpoint_every=1_000)
    d.eval.at_start = False
    d.figure.enabled = False
    m = config.mvae
    m.model.feature_dim = 8
    m.model.latent_dim = 8
    m.model.modalities.image = image_modality_config(
        32, encoder=(4, 4, 4), decoder=(4, 4, 4), refine=(), encoder_out_relu=True
    )
    m.model.modalities.joint = vector_modality_config(
        7, scale=1.0, encoder=(8,), decoder=(8,), loss_weight=1.0, encoder_out_relu=True
    )
    m.train.update(steps=3, batch_size=8, log_every=1, progress=False)
    m.train.update(eval_every=1_000, checkpoint_every=1_000)
    m.eval.at_start = False
    for c in (d, m):
        # Host-side batches: the compiled step does not depend on the dataset's size, so the
        # many short runs of the training-set-size sweep share one compilation.
        c.data.on_device = "never"
        c.eval.chunk_episodes = 2


def get_config(variant: str = "paper") -> ml_collections.ConfigDict:
    variant = variant or "paper"
    if variant not in VARIANTS:
        raise ValueError(f"unknown experiments config variant {variant!r}; use one of {VARIANTS}")
    config = ml_collections.ConfigDict()
    config.variant = variant
    config.dmbn = dmbn.get_config()
    config.mvae = mvae.get_config()
    config.ablation = ablation.variants_config()  # what experiments.exp_ablation trains
    # Steps of every ablation variant (0: config.dmbn.train.steps); --train_steps overrides.
    config.ablation.train_steps = 20_000  # paper: minutes per variant on one H100 (bf16)
    # The sweep of experiments.exp_missing_modality (paper 5.2): one DMBN and one MVAE per
    # training-set size and seed; --sizes / --seeds override.
    config.missing_modality = ml_collections.ConfigDict()
    config.missing_modality.sizes = (5, 10, 20, 40, 80)  # the paper's
    config.missing_modality.seeds = (0, 1, 2)
    if variant == "small":
        _small(config)
    elif variant == "tiny":
        _tiny(config)
    return config
