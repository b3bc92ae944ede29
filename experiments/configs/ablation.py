"""Variants that ``python -m experiments.exp_ablation`` trains: the DMBN recipe of
``config.dmbn`` (experiments.py), then one factor changed at a time, then the authors' choices
all at once. Each variant is a dict of overrides of ``config.dmbn`` (dotted keys).

The factors: the image loss reduction (ours: sum over every value; the authors:
channels summed, averaged over pixel positions), the image-encoder output ReLU (the authors
have one), target sampling (the authors never pick an observed step), the image std
parameterisation (the authors': softplus of a sigmoid; free softplus; fixed), the learning-rate
schedule (warm-up + cosine decay vs constant) and the availability during training.
"""

import json

import ml_collections

IMAGE = "model.modalities.image"

# name -> (what it changes, overrides of config.dmbn). 'recipe' first: the reference row.
VARIANTS = {
    "recipe": ("the default recipe (configs/quickstart.py, dmbn.py)", {}),
    "loss_sum": ("image NLL summed over all values", {f"{IMAGE}.loss_reduction": "sum"}),
    "loss_mean_positions": (
        "image NLL averaged over pixel positions (authors)",
        {f"{IMAGE}.loss_reduction": "mean_positions"},
    ),
    "encoder_relu": ("ReLU on the image latent (authors)", {f"{IMAGE}.encoder.out_relu": True}),
    "no_encoder_relu": ("no ReLU on the image latent", {f"{IMAGE}.encoder.out_relu": False}),
    "targets_unobserved": (
        "targets never observed steps (authors)",
        {"train.target_sampling": "unobserved"},
    ),
    "targets_all": ("targets from all steps", {"train.target_sampling": "all"}),
    "std_authors": ("image std softplus(sigmoid) (authors)", {"model.std_param": "authors"}),
    "std_softplus": ("image std free softplus", {"model.std_param": "softplus"}),
    "std_fixed": ("image std fixed at 1 (MSE)", {"model.std_param": "fixed"}),
    "lr_constant": (
        "constant lr, no warm-up (paper)",
        {"train.lr_schedule": "constant", "train.warmup_steps": 0},
    ),
    "availability_drop": ("modalities dropped in training", {"train.availability": "drop"}),
    "separate_trunks": (
        "one Dense trunk per decoder (paper tables)",
        {"model.shared_dense": False},
    ),
    "authors": (
        "all the authors' choices (our B x K, steps, lr)",
        {
            "model.std_param": "authors",
            f"{IMAGE}.loss_reduction": "mean_positions",
            f"{IMAGE}.encoder.out_relu": True,
            "train.target_sampling": "unobserved",
            "train.lr_schedule": "constant",
            "train.warmup_steps": 0,
            "train.availability": "ones",
        },
    ),
}


# What exp_ablation trains by default (the rest: --variants=...). Both directions of a factor are
# listed; the one the recipe already has is left out.
DEFAULT = (
    "recipe",
    "loss_sum",
    "loss_mean_positions",
    "encoder_relu",
    "no_encoder_relu",
    "targets_unobserved",
    "targets_all",
    "std_authors",
    "std_softplus",
    "std_fixed",
    "lr_constant",
    "separate_trunks",
    "authors",
)


def variants_config(names: tuple[str, ...] = DEFAULT) -> ml_collections.ConfigDict:
    """``config.ablation``: ``variants`` (names, in table order; a variant whose overrides the
    recipe already has is left out when the ablation runs) and, per name, ``what`` and
    ``overrides`` ("key=value" strings, values as JSON: true, 0.5, "sum")."""
    unknown = sorted(set(names) - set(VARIANTS))
    if unknown:
        raise ValueError(f"unknown ablation variants {unknown}; known: {list(VARIANTS)}")
    config = ml_collections.ConfigDict()
    config.variants = tuple(names)
    config.what = ml_collections.ConfigDict({n: VARIANTS[n][0] for n in names})
    config.overrides = ml_collections.ConfigDict(
        {n: tuple(f"{k}={json.dumps(v)}" for k, v in VARIANTS[n][1].items()) for n in names}
    )
    return config
