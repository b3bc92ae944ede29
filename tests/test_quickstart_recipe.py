"""The quickstart recipe learns in 150 steps on simulated and on the published data (validation
errors fall; it once collapsed to black frames within ~50 steps: docs/results/collapse.md), and
the authors' settings / ablation variants are what they say."""

import json

import numpy as np
import pytest

from dmbn_jax.analysis import ablation
from experiments import trainers
from experiments.configs import ablation as ablation_config
from experiments.configs import dmbn, quickstart

# Validation image MSE of a black frame on simulated data is ~0.07: the collapsed quickstart.
BLACK_FRAME_LEVEL = 0.05
# Past the collapse (within ~50 steps with the authors' std) and past the recipe's warm-up (100).
STEPS = 150


def _records(workdir, split):
    rows = [json.loads(line) for line in (workdir / "metrics.jsonl").read_text().splitlines()]
    return [r for r in rows if r["split"] == split]


def _short_run(config, workdir):
    config.train.update(steps=STEPS, log_every=25, eval_every=STEPS, checkpoint_every=STEPS)
    config.train.progress = False
    config.figure.enabled = False
    result = trainers.train(config, workdir)
    train = _records(workdir, "train")
    losses = np.array([r["loss"] for r in train])
    assert np.all(np.isfinite(losses))
    assert losses[-4:].mean() < losses[:2].mean()  # the loss falls
    val = _records(workdir, "val")
    first, last = val[0], val[-1]
    assert (first["step"], last["step"]) == (0, STEPS)
    assert result.eval_metrics["image/image_mse"] == pytest.approx(last["image/image_mse"])
    return first, last


def test_quickstart_learns_on_simulated_data(tmp_path):
    config = quickstart.get_config()
    config.data.source = "simulate"
    config.data.simulate_episodes = 20  # splits 16 / 2 / 2 (per action 8 / 1 / 1)
    first, last = _short_run(config, tmp_path)
    # Not the black-frame collapse: the image error fell well below it, and so did the joints'.
    assert last["image/image_mse"] < BLACK_FRAME_LEVEL < first["image/image_mse"]
    assert last["image/joint_mse"] < 0.5 * first["image/joint_mse"]


def test_quickstart_learns_on_published_data(tmp_path, reference_data_dir):
    config = quickstart.get_config()
    config.data.source = "reference"
    config.data.reference_src = str(reference_data_dir)
    first, last = _short_run(config, tmp_path)
    for key in ("image/image_mse", "image/joint_mse", "all/image_mse", "all/joint_mse"):
        assert last[key] < 0.5 * first[key], key


def test_authors_config_is_the_authors_settings():
    config = dmbn.get_config("authors")
    image = config.model.modalities.image
    assert config.model.std_param == "authors"
    assert image.loss_reduction == "mean_positions" and image.encoder.out_relu
    assert (image.loss_weight, config.model.modalities.joint.loss_weight) == (1.0, 0.01)
    assert config.train.target_sampling == "unobserved"
    assert (config.train.batch_size, config.train.num_targets) == (1, 1)
    assert (config.train.learning_rate, config.train.lr_schedule) == (1e-4, "constant")
    with pytest.raises(ValueError, match="variant"):
        dmbn.get_config("nope")


def test_ablation_variants_apply_and_skip_what_the_recipe_has():
    base = quickstart.get_config()
    variants = ablation_config.variants_config()
    names = ablation.selected_variants(variants, base)
    assert names[0] == "recipe"
    for name in names[1:]:  # every variant trained changes the recipe ...
        changed = ablation.apply_overrides(base, variants.overrides[name])
        assert ablation.changes(base, variants.overrides[name])
        assert not ablation.changes(changed, variants.overrides[name])  # ... as it says
    skipped = set(variants.variants) - set(names)
    for name in skipped:  # ... and every one left out is the recipe's own setting
        assert not ablation.changes(base, variants.overrides[name])
    assert skipped  # both directions of each factor are listed: one is the recipe's
    assert ablation.parse_override('a.b="x"') == ("a.b", "x")
    assert ablation.parse_override("a.b=0.5") == ("a.b", 0.5)
    with pytest.raises(ValueError, match="key=value"):
        ablation.parse_override("nothing")
    with pytest.raises(ValueError, match="no 'nope'"):
        ablation.apply_overrides(base, ["nope.x=1"])
