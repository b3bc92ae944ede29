"""Model configs, modality specs, unit conversion and the paper model's size."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dmbn_jax.model import (
    DMBN,
    DMBNConfig,
    count_params,
    dummy_inputs,
    from_model_units,
    modality_names,
    modality_specs_from_config,
    paper_model_config,
    std_from_model_units,
    tiny_model_config,
    to_model_units,
)


def _dmbn(cfg):
    """The model of a config.model ConfigDict (the typed config built once, as training does)."""
    return DMBN(DMBNConfig.from_config(cfg))


def _conv(cin, cout):
    return 3 * 3 * cin * cout + cout


def _dense(nin, nout):
    return nin * nout + nout


# Appendix B, row by row (the image decoder's last conv has 6 outputs: 3 means + 3 std params,
# as in the authors' code; the table lists only the 3 means).
IMAGE_ENCODER = (
    _conv(4, 32) + _conv(32, 64) + _conv(64, 64) + _conv(64, 128) + _conv(128, 128)
    + _conv(128, 256) + _dense(1024, 128)
)  # fmt: skip
JOINT_ENCODER = (
    _dense(8, 32) + _dense(32, 64) + _dense(64, 64) + _dense(64, 128) + _dense(128, 128)
    + _dense(128, 256) + _dense(256, 128)
)  # fmt: skip
SHARED_DENSE = _dense(129, 1024)
IMAGE_DECODER = (
    _conv(256, 256) + _conv(256, 128) + _conv(128, 128) + _conv(128, 64) + _conv(64, 64)
    + _conv(64, 32) + _conv(32, 16) + _conv(16, 8) + _conv(8, 6)
)  # fmt: skip
JOINT_DECODER = (
    _dense(1024, 512) + _dense(512, 216) + _dense(216, 128) + _dense(128, 32) + _dense(32, 14)
)
PAPER_TOTAL = IMAGE_ENCODER + JOINT_ENCODER + SHARED_DENSE + IMAGE_DECODER + JOINT_DECODER


def test_paper_model_shapes_and_parameter_count():
    cfg = paper_model_config(128)
    model = _dmbn(cfg)
    inputs = dummy_inputs(DMBNConfig.from_config(cfg), batch=2, num_obs=5, num_targets=3)
    variables = jax.eval_shape(model.init, jax.random.key(0), *inputs)
    params = variables["params"]
    per_part = {
        "encoders_image": IMAGE_ENCODER,
        "encoders_joint": JOINT_ENCODER,
        "trunk": SHARED_DENSE,
        "decoders_image": IMAGE_DECODER,
        "decoders_joint": JOINT_DECODER,
    }
    assert set(params) == set(per_part)
    for name, expected in per_part.items():
        assert count_params(params[name]) == expected, name
    total = count_params(params)
    print(f"paper DMBN parameters: {total:,}")
    assert total == PAPER_TOTAL == 2_770_932
    out = jax.eval_shape(model.apply, variables, *inputs)
    assert out["image"][0].shape == out["image"][1].shape == (2, 3, 128, 128, 3)
    assert out["joint"][0].shape == (2, 3, 7)
    assert params["decoders_image"]["up0"]["kernel"].shape == (3, 3, 256, 256)
    assert params["encoders_image"]["out"]["kernel"].shape == (1024, 128)


def test_unshared_dense_adds_one_trunk_per_modality():
    cfg = paper_model_config(128)
    cfg.shared_dense = False
    variables = jax.eval_shape(
        _dmbn(cfg).init, jax.random.key(0), *dummy_inputs(DMBNConfig.from_config(cfg))
    )
    assert count_params(variables["params"]) == PAPER_TOTAL + SHARED_DENSE


def test_specs_order_and_fields():
    cfg = paper_model_config()
    assert modality_names(cfg) == ("image", "joint")
    specs = modality_specs_from_config(cfg)
    assert specs["image"].shape == (128, 128, 3) and specs["image"].kind == "image"
    assert specs["joint"].loss_weight == 0.01 and specs["image"].loss_weight == 1.0
    np.testing.assert_array_equal(specs["joint"].scale_array(), [1, 1, 1, 1, 1, 1, 10])
    assert specs["joint"].encoder_out_relu and not specs["image"].encoder_out_relu
    # Insertion order does not matter; a JSON round trip keeps the specs.
    import json

    import ml_collections

    again = ml_collections.ConfigDict(json.loads(cfg.to_json()))
    assert modality_specs_from_config(again) == specs


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda c: setattr(c.modalities.image, "kind", "audio"), "kind"),
        (lambda c: setattr(c.modalities.image, "shape", (96, 96, 3)), "multiple of"),
        (lambda c: setattr(c.modalities.joint, "scale", (1.0, 2.0)), "scale"),
        (lambda c: setattr(c.modalities.image, "scale", 2.0), "scale must be 1"),
        (lambda c: setattr(c.modalities.joint, "min_std", -1.0), "min_std"),
        (lambda c: setattr(c, "std_param", "exp"), "std_param"),
    ],
)
def test_bad_configs_raise(edit, match):
    cfg = tiny_model_config(image_size=64)
    edit(cfg)
    with pytest.raises(ValueError, match=match):
        DMBNConfig.from_config(cfg)


def test_typed_config_is_frozen_hashable_and_the_only_model_input():
    cfg = tiny_model_config(image_size=64)
    typed = DMBNConfig.from_config(cfg)
    assert typed == DMBNConfig.from_config(cfg) and hash(typed) == hash(DMBNConfig.from_config(cfg))
    assert typed.names == ("image", "joint") and typed.specs == modality_specs_from_config(cfg)
    with pytest.raises(dataclasses.FrozenInstanceError):
        typed.latent_dim = 3
    # Old workdirs' configs (no dtype / upsample_conv / encoder_stem keys) keep loading.
    for key in ("dtype", "upsample_conv", "encoder_stem"):
        del cfg[key]
    old = DMBNConfig.from_config(cfg)
    assert (old.dtype, old.upsample_conv, old.encoder_stem) == ("float32", "fused", "direct")
    # A removed path reads as its replacement (same parameters and values); new configs
    # cannot name it.
    cfg.upsample_conv = "direct"
    assert DMBNConfig.from_config(cfg).upsample_conv == "s2d"
    with pytest.raises(ValueError, match="upsample_conv must be one of"):
        dataclasses.replace(typed, upsample_conv="direct")
    with pytest.raises(TypeError, match="DMBNConfig.from_config"):
        DMBN(cfg).init(jax.random.key(0), *dummy_inputs(typed))
    with pytest.raises(ValueError, match="sorted order"):
        dataclasses.replace(typed, modalities=typed.modalities[::-1])
    with pytest.raises(ValueError, match="latent_dim must be an int >= 1"):
        dataclasses.replace(typed, latent_dim=0)


def test_decoder_dense_must_fit_the_start_grid():
    cfg = tiny_model_config(image_size=128, decoder_dense=30)  # start grid 2x2, 30 % 4 != 0
    with pytest.raises(ValueError, match="not divisible"):
        jax.eval_shape(
            _dmbn(cfg).init, jax.random.key(0), *dummy_inputs(DMBNConfig.from_config(cfg))
        )


def test_unit_conversion_round_trip():
    specs = modality_specs_from_config(paper_model_config(64))
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, size=(2, 64, 64, 3), dtype=np.uint8)
    x = to_model_units("image", specs, img)
    assert x.dtype == jnp.float32 and float(x.max()) <= 1.0 and float(x.min()) >= 0.0
    np.testing.assert_array_equal(from_model_units("image", specs["image"], x), img)
    joint = rng.normal(size=(5, 7)).astype(np.float32)
    scaled = to_model_units("joint", specs, joint)
    np.testing.assert_allclose(scaled[:, 6], joint[:, 6] * 10, rtol=1e-6)
    np.testing.assert_allclose(scaled[:, :6], joint[:, :6], rtol=1e-6)
    np.testing.assert_allclose(from_model_units("joint", specs, scaled), joint, rtol=1e-6)
    std = std_from_model_units("joint", specs, jnp.ones((5, 7)))
    np.testing.assert_allclose(std[0], [1, 1, 1, 1, 1, 1, 0.1], rtol=1e-6)
    np.testing.assert_allclose(
        std_from_model_units("image", specs, jnp.full((64, 64, 3), 0.1)), 25.5, rtol=1e-6
    )
    with pytest.raises(ValueError, match="uint8"):
        to_model_units("image", specs, img.astype(np.float32))
    with pytest.raises(ValueError, match="expected"):
        to_model_units("joint", specs, joint[:, :6])
    with pytest.raises(ValueError, match="unknown modality"):
        to_model_units("touch", specs, joint)
    with pytest.raises(ValueError, match="does not match"):
        to_model_units("image", specs["joint"], joint)
