"""MVAE baseline: masks, normalisation, rollout direction, one training step, checkpoints."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pytest

from dmbn_jax.baselines import mvae
from dmbn_jax.model.config import image_modality_config, vector_modality_config

IMAGE = 32


def tiny_model_config(image_size: int = IMAGE) -> ml_collections.ConfigDict:
    """The paper's MVAE model config with tiny widths: 2 image stages (32 -> 8), small MLPs."""
    from experiments.configs import mvae as mvae_config

    config = mvae_config.get_config().model
    config.feature_dim = 16
    config.latent_dim = 8
    config.modalities.image = image_modality_config(
        image_size, encoder=(4, 8), decoder=(8, 4), refine=(4,), encoder_out_relu=True
    )
    config.modalities.joint = vector_modality_config(
        7, encoder=(16, 16), decoder=(16, 16), loss_weight=1.0, encoder_out_relu=True
    )
    return config


@pytest.fixture(autouse=True, scope="module")
def _fast_cpu_rng():
    """The default partitionable threefry compiles random ops several times slower on CPU; the
    code under test does not depend on the bit stream, so these tests use the other one."""
    with jax.threefry_partitionable(False):
        yield


@pytest.fixture(scope="module")
def model() -> mvae.MVAE:
    return mvae.build_model(tiny_model_config())


@pytest.fixture(scope="module")
def params(model):
    return mvae.init_params(model, jax.random.PRNGKey(0))  # the key type training uses


def random_pairs(key, model, batch: int) -> dict:
    keys = jax.random.split(key, len(model.specs))
    return {
        s.name: jax.random.uniform(k, (batch, *mvae.pair_shape(s)), minval=-1.0, maxval=1.0)
        for k, s in zip(keys, model.specs, strict=True)
    }


# ----------------------------------------------------------------------------- network


def test_forward_shapes_and_layout(model, params):
    x = random_pairs(jax.random.key(1), model, 3)
    apply = jax.jit(model.apply)
    recon, mu, logstd = apply({"params": params}, x)
    assert recon["image"].shape == (3, IMAGE, IMAGE, 6)
    assert recon["joint"].shape == (3, 14)
    assert mu.shape == logstd.shape == (3, 8)
    # The shared encoder ends in tanh; z = mu without a sample key.
    assert float(jnp.max(jnp.abs(mu))) <= 1.0
    sampled, _, _ = apply({"params": params}, x, jax.random.key(2))
    assert not np.allclose(sampled["joint"], recon["joint"])
    assert params["shared_encoder"]["kernel"].shape == (2 * 16, 2 * 8)
    assert params["shared_decoder"]["kernel"].shape == (8, 2 * 16)


def test_paper_sizes_match_appendix_c():
    from experiments.configs import mvae as mvae_config

    config = mvae_config.get_config()
    model = mvae.build_model(config.model)
    shapes = jax.eval_shape(lambda: mvae.init_params(model, jax.random.key(0)))
    img, joint = shapes["encoders_image"], shapes["encoders_joint"]
    assert img["conv0"]["kernel"].shape == (3, 3, 6, 32)
    assert img["out"]["kernel"].shape == (1024, 128)
    assert joint["dense0"]["kernel"].shape == (14, 32)
    assert joint["out"]["kernel"].shape == (256, 128)
    assert shapes["shared_encoder"]["kernel"].shape == (256, 256)
    assert shapes["shared_decoder"]["kernel"].shape == (128, 256)
    dec_img, dec_joint = shapes["decoders_image"], shapes["decoders_joint"]
    assert dec_img["dense"]["kernel"].shape == (128, 1024)
    assert dec_img["out"]["kernel"].shape == (3, 3, 12, 6)
    assert dec_joint["dense0"]["kernel"].shape == (128, 256)
    assert dec_joint["out"]["kernel"].shape == (32, 14)


def test_bad_configs_raise():
    config = tiny_model_config()
    config.modalities.image.decoder.features = (8,)
    with pytest.raises(ValueError, match="as many stages"):
        mvae.build_model(config)
    config = tiny_model_config(image_size=34)
    with pytest.raises(ValueError, match="multiple"):
        mvae.build_model(config)


# ----------------------------------------------------------------------------- masks


def test_mask_half_sets_the_right_half():
    x = jnp.arange(2 * 3 * 4, dtype=jnp.float32).reshape(3, 2, 4) + 1.0  # [B, 2, 2C], C = 2
    out = mvae.mask_half(x, jnp.array([0, 1, 2]), -2.0)
    np.testing.assert_array_equal(out[0], x[0])
    np.testing.assert_array_equal(out[1, :, :2], -2.0)
    np.testing.assert_array_equal(out[1, :, 2:], x[1, :, 2:])
    np.testing.assert_array_equal(out[2, :, :2], x[2, :, :2])
    np.testing.assert_array_equal(out[2, :, 2:], -2.0)


def test_corrupt_masks_and_dropout_rates(model):
    batch = 20000
    x = {
        "image": jax.random.uniform(jax.random.key(3), (batch, 2, 2, 6), minval=0.1, maxval=1.0),
        "joint": jax.random.uniform(jax.random.key(4), (batch, 14), minval=0.1, maxval=1.0),
    }
    corrupt = jax.jit(
        lambda k, x: mvae.corrupt(k, x, drop_prob=0.5, mask_value=-2.0, drop_value=0.0)
    )
    out, info = corrupt(jax.random.key(5), x)
    half = np.asarray(info["half"])
    keep = {n: np.asarray(v) for n, v in info["keep"].items()}
    for name, v in out.items():
        v, orig, d = np.asarray(v), np.asarray(x[name]), x[name].shape[-1] // 2
        flat, oflat = v.reshape(batch, -1, 2 * d), orig.reshape(batch, -1, 2 * d)
        dropped = ~keep[name]
        assert np.all(v[dropped] == 0.0)
        k = keep[name]
        t_hidden = k & (half == mvae.HALF_T)
        t1_hidden = k & (half == mvae.HALF_T1)
        none = k & (half == mvae.HALF_NONE)
        assert np.all(flat[t_hidden][..., :d] == -2.0)
        np.testing.assert_array_equal(flat[t_hidden][..., d:], oflat[t_hidden][..., d:])
        assert np.all(flat[t1_hidden][..., d:] == -2.0)
        np.testing.assert_array_equal(flat[t1_hidden][..., :d], oflat[t1_hidden][..., :d])
        np.testing.assert_array_equal(flat[none], oflat[none])
    # At least one modality always remains; half choices uniform over {none, t, t+1}.
    assert np.all(keep["image"] | keep["joint"])
    np.testing.assert_allclose(np.bincount(half, minlength=3) / batch, 1 / 3, atol=0.015)
    # Each dropped w.p. 0.5, all kept where both would drop: P(drop one) = 0.25, P(both) = 0.5.
    np.testing.assert_allclose((~keep["image"]).mean(), 0.25, atol=0.015)
    np.testing.assert_allclose((~keep["joint"]).mean(), 0.25, atol=0.015)
    np.testing.assert_allclose((keep["image"] & keep["joint"]).mean(), 0.5, atol=0.015)


# ----------------------------------------------------------------------------- normalisation


def test_normalisation_round_trip(model):
    rng = np.random.default_rng(0)
    arrays = {
        "image": rng.integers(10, 200, (3, 5, IMAGE, IMAGE, 3), dtype=np.uint8),
        "joint": rng.normal(0.0, 1.0, (3, 5, 7)).astype(np.float32),
    }
    mask = np.ones((3, 5), bool)
    mask[2, 3:] = False
    arrays["joint"][2, 3:] = 100.0  # padding must not enter the stats
    stats = mvae.compute_stats(model.specs, arrays, mask)
    np.testing.assert_allclose(stats["joint"]["max"], arrays["joint"][mask].max(), rtol=1e-6)
    np.testing.assert_allclose(stats["image"]["min"], arrays["image"][mask].min() / 255, rtol=1e-6)
    valid = {k: v[mask] for k, v in arrays.items()}
    normed = mvae.normalize(model.specs, stats, valid)
    for v in normed.values():
        np.testing.assert_allclose([v.min(), v.max()], [-1.0, 1.0], atol=1e-5)
    back = mvae.denormalize(model.specs, stats, normed)
    np.testing.assert_allclose(back["image"], valid["image"] / 255.0, atol=1e-5)
    np.testing.assert_allclose(back["joint"], valid["joint"], atol=1e-5)


def test_normalisation_errors(model):
    arrays = {"image": np.zeros((1, 2, IMAGE, IMAGE, 3), np.uint8), "joint": np.ones((1, 2, 7))}
    with pytest.raises(ValueError, match="constant"):
        mvae.compute_stats(model.specs, arrays, np.ones((1, 2), bool))
    with pytest.raises(ValueError, match="no valid steps"):
        mvae.compute_stats(model.specs, arrays, np.zeros((1, 2), bool))
    with pytest.raises(ValueError, match="missing"):
        mvae.compute_stats(model.specs, {"joint": arrays["joint"]}, np.ones((1, 2), bool))


# ----------------------------------------------------------------------------- rollout


class ShiftModel:
    """A stand-in with MVAE's apply signature: per modality, the masked half becomes the other half
    +- 0.01 (t+1 masked: x_t + 0.01; t masked: x_(t+1) - 0.01); an all-zero input (a dropped
    modality) decodes to the constant 0.5. So a forward step adds 0.01, a backward one subtracts."""

    def __init__(self, specs):
        self.specs = specs

    def apply(self, variables, x):
        out = {}
        for name, v in x.items():
            t, t1 = mvae.split_pair(v)
            t_masked = jnp.all(t == -2.0, axis=tuple(range(1, t.ndim)), keepdims=True)
            t1_masked = jnp.all(t1 == -2.0, axis=tuple(range(1, t.ndim)), keepdims=True)
            new_t = jnp.where(t_masked, t1 - 0.01, t)
            new_t1 = jnp.where(t1_masked, t + 0.01, t1)
            pair = mvae.make_pair(new_t, new_t1)
            dropped = jnp.all(v == 0.0, axis=tuple(range(1, v.ndim)), keepdims=True)
            out[name] = jnp.where(dropped, 0.5, pair)
        return out, None, None


@pytest.fixture(scope="module")
def fake_rollout(model):
    """Jitted rollout of the forced model; cond_step traced (one compile per length)."""
    fake = ShiftModel(model.specs)
    return jax.jit(
        lambda cond, avail, c, length: mvae.rollout_normalized(fake, None, cond, avail, c, length),
        static_argnums=3,
    )


@pytest.mark.parametrize("cond_step", [0, 4, 9])
def test_rollout_direction_with_forced_model(fake_rollout, cond_step):
    length = 10
    cond = {"image": jnp.full((IMAGE, IMAGE, 3), 0.2), "joint": jnp.linspace(-0.3, 0.3, 7)}
    avail = {"image": jnp.bool_(True), "joint": jnp.bool_(True)}
    traj = fake_rollout(cond, avail, cond_step, length)
    offset = 0.01 * (jnp.arange(length) - cond_step)
    np.testing.assert_allclose(traj["joint"], cond["joint"][None] + offset[:, None], atol=1e-5)
    np.testing.assert_allclose(
        traj["image"], cond["image"][None] + offset[:, None, None, None], atol=1e-5
    )
    # Missing modality: fed as 0 at every step, so the forced model decodes 0.5 everywhere
    # (step c included: the model's reconstruction stands in for the missing input).
    avail = {"image": jnp.bool_(True), "joint": jnp.bool_(False)}
    traj = fake_rollout(cond, avail, cond_step, length)
    np.testing.assert_allclose(traj["joint"], 0.5, atol=1e-6)
    np.testing.assert_allclose(traj["image"][cond_step], cond["image"], atol=1e-6)


def test_rollout_clips_to_unit_range(fake_rollout):
    cond = {"image": jnp.full((IMAGE, IMAGE, 3), 0.97), "joint": jnp.full((7,), -0.97)}
    avail = {"image": jnp.bool_(True), "joint": jnp.bool_(True)}
    traj = fake_rollout(cond, avail, 2, 10)
    assert float(traj["image"].max()) <= 1.0 and float(traj["joint"].min()) >= -1.0
    np.testing.assert_allclose(traj["image"][-1], 1.0)


def test_rollout_real_model_jit_vmap(model, params):
    rng = np.random.default_rng(1)
    arrays = {
        "image": rng.integers(0, 256, (2, 6, IMAGE, IMAGE, 3), dtype=np.uint8),
        "joint": rng.normal(0.0, 1.0, (2, 6, 7)).astype(np.float32),
    }
    stats = mvae.compute_stats(model.specs, arrays, np.ones((2, 6), bool))
    length = 12

    @jax.jit
    def one(image, joint, c, joint_available):
        cond = {"image": image, "joint": joint}
        avail = {"joint": joint_available}
        return mvae.rollout(model, params, stats, cond, c, length, available=avail)

    images, joints = jnp.asarray(arrays["image"][:, 0]), jnp.asarray(arrays["joint"][:, 0])
    steps = jnp.array([3, 11])
    out = jax.vmap(one)(images, joints, steps, jnp.array([True, False]))
    assert out["image"].shape == (2, length, IMAGE, IMAGE, 3)
    assert out["joint"].shape == (2, length, 7)
    assert np.isfinite(np.asarray(out["image"])).all()
    # Step c holds the conditioning input (model units) where available.
    np.testing.assert_allclose(out["image"][0, 3], images[0] / 255.0, atol=1e-5)
    np.testing.assert_allclose(out["image"][1, 11], images[1] / 255.0, atol=1e-5)
    np.testing.assert_allclose(out["joint"][0, 3], joints[0], atol=1e-5)
    assert not np.allclose(out["joint"][1, 11], joints[1], atol=1e-3)  # missing: predicted
    # Within [min, max] of the training data after de-normalising.
    assert float(out["joint"].max()) <= float(stats["joint"]["max"]) + 1e-5
    # Image only (joint absent from cond_obs) is the same as joint unavailable.
    alone = mvae.rollout(model, params, stats, {"image": images[1]}, 11, length)
    np.testing.assert_allclose(alone["joint"], out["joint"][1], atol=1e-5)
    with pytest.raises(ValueError, match="none of the model's modalities"):
        mvae.rollout(model, params, stats, {"depth": images[1]}, 11, length)


# ----------------------------------------------------------------------------- training


def tiny_run_config(source: str) -> ml_collections.ConfigDict:
    from experiments.configs import mvae as mvae_config

    config = mvae_config.get_config()
    config.model = tiny_model_config()
    config.data.source = source
    config.train.update(
        steps=3, batch_size=8, log_every=1, eval_every=3, checkpoint_every=3, progress=False
    )
    config.eval.chunk_episodes = 2
    return config


def test_pair_index_and_epoch_batches():
    from dmbn_jax.training.mvae import trainer as mvae_train

    episode, t = mvae_train.pair_index(np.array([3, 1, 4]))
    np.testing.assert_array_equal(episode, [0, 0, 2, 2, 2])
    np.testing.assert_array_equal(t, [0, 1, 0, 1, 2])
    rng = jax.random.key(0)
    # One epoch of ceil(5 / 2) = 3 steps covers every pair (the last batch wraps around).
    seen = np.concatenate([np.asarray(mvae_train.batch_slots(rng, s, 5, 2)) for s in range(3)])
    assert set(seen.tolist()) == set(range(5))
    with pytest.raises(ValueError, match="single step"):
        mvae_train.pair_index(np.array([1, 1]))


def test_one_training_step_lowers_the_loss():
    from dmbn_jax.training.mvae import trainer as mvae_train

    config = tiny_run_config("unused")
    config.train.half_mask_probs = (1.0, 0.0, 0.0)  # no corruption: a fixed objective
    config.train.drop_prob = 0.0
    config.train.learning_rate = 1e-3
    model = mvae.build_model(config.model)
    stats = {n: {"min": jnp.float32(-1.0), "max": jnp.float32(1.0)} for n in ("image", "joint")}
    state = mvae_train.initial_state(model, config, stats)
    target = random_pairs(jax.random.key(7), model, 8)
    loss_fn = mvae_train.make_loss_fn(model, config)
    key = jax.random.key(8)
    loss_only = jax.jit(lambda p: loss_fn(p, target, key)[0])
    before = loss_only(state.params)
    step = jax.jit(lambda s, x: mvae_train.train_step(s, x, loss_fn))
    new_state, metrics = step(state, target)
    after = loss_only(new_state.params)
    assert float(after) < float(before)
    np.testing.assert_allclose(metrics["loss"], before, rtol=1e-5)
    assert float(metrics["finite"]) == 1.0 and int(new_state.step) == 1
    jax.tree.map(np.testing.assert_array_equal, new_state.params["stats"], stats)
    # A non-finite batch leaves the state untouched.
    bad = {**target, "joint": target["joint"].at[0, 0].set(jnp.nan)}
    same, metrics = step(new_state, bad)
    assert float(metrics["finite"]) == 0.0
    jax.tree.map(np.testing.assert_array_equal, same.params, new_state.params)


def test_train_evaluate_checkpoint_and_resume(tmp_path):
    from learnable_data import write_learnable_dataset

    from dmbn_jax.training import checkpoint as ckpt_lib
    from dmbn_jax.training.logging import read_jsonl
    from dmbn_jax.training.mvae import trainer as mvae_train
    from experiments.trainers import get_task

    data = write_learnable_dataset(
        tmp_path / "data", num_episodes=4, image_size=IMAGE, lengths=(6, 8)
    )
    config = tiny_run_config(data)
    workdir = tmp_path / "run"
    assert isinstance(get_task("mvae"), mvae_train.MVAETask)
    result = mvae_train.train_and_evaluate(config, workdir, data)
    assert int(result.state.step) == 3
    for cond in ("image", "joint", "all"):
        for name in ("image", "joint"):
            assert np.isfinite(result.eval_metrics[f"{cond}/{name}_mse"])
    assert np.isfinite(result.eval_metrics["loss"])
    records = read_jsonl(workdir)
    assert [r["step"] for r in records if r["split"] == "train"] == [1, 2, 3]
    # Checkpoints hold the net and the normalisation stats; restore gives them back.
    restored_config, params = mvae_train.restore(workdir, which="latest")
    assert restored_config.model.name == "mvae"
    jax.tree.map(np.testing.assert_array_equal, params, jax.device_get(result.state.params))
    stats = params["stats"]
    assert float(stats["image"]["max"]) <= 1.0 and float(stats["image"]["min"]) >= 0.0
    # Full-state round trip through the training helper's Checkpointer.
    model = mvae.build_model(config.model)
    template = mvae_train.initial_state(model, config, stats)
    ckpt = ckpt_lib.Checkpointer(workdir)
    try:
        state = ckpt.restore(template)
    finally:
        ckpt.close()
    jax.tree.map(
        np.testing.assert_array_equal, jax.device_get(state.opt_state), result.state.opt_state
    )
    # Resuming continues from step 3; a changed model config is refused.
    config.train.steps = 4
    resumed = mvae_train.train_and_evaluate(config, workdir, data)
    assert int(resumed.state.step) == 4
    config.model.latent_dim = 4
    with pytest.raises(ValueError, match="different config"):
        mvae_train.train_and_evaluate(config, workdir, data)


def test_config_errors_before_work(tmp_path):
    from dmbn_jax.training.mvae import trainer as mvae_train
    from experiments.configs import mvae as mvae_config

    config = tiny_run_config(str(tmp_path / "missing"))
    with pytest.raises(FileNotFoundError, match="does not exist"):
        mvae_train.train_and_evaluate(config, tmp_path / "run", config.data.source)
    assert not (tmp_path / "run" / "checkpoints").exists()
    config.train.half_mask_probs = (0.5, 0.5, 0.5)
    with pytest.raises(ValueError, match="half_mask_probs"):
        mvae_train.validate_config(config)
    config = tiny_run_config("unused")
    config.eval.best_metric = "all/nll"  # a DMBN metric; the MVAE has '<cond>/loss'
    with pytest.raises(ValueError, match="best_metric"):
        mvae_train.validate_config(config)
    assert mvae_config.get_config("appendix").train.learning_rate == 1e-3
    assert mvae_config.get_config().train.learning_rate == 5e-4
    with pytest.raises(ValueError, match="variant"):
        mvae_config.get_config("nope")


def test_evaluate_trajectories_averages_the_trainers_loss_key():
    """The shared evaluation averages '<cond>/<loss_key>' (the MVAE's 'loss', DMBN's 'nll'),
    episode-weighted over padded chunks; a key no metric has is an error, not a NaN."""
    from dmbn_jax.training.evaluate import evaluate_trajectories
    from dmbn_jax.training.types import TrajectoryData

    data = TrajectoryData({"x": np.zeros((3, 2, 1), np.float32)}, np.zeros((3, 2)), np.ones(3))

    def chunk(params, part, cond):
        del params
        value = np.asarray(cond, np.float64)  # episode i scores i
        return {"image/loss": value, "all/loss": 2 * value, "all/x_mse": value}

    cond = np.arange(3)
    metrics = evaluate_trajectories(chunk, None, data, cond, chunk_episodes=2, loss_key="loss")
    assert metrics["image/loss"] == pytest.approx(1.0) and metrics["all/loss"] == 2.0
    assert metrics["loss"] == pytest.approx(1.5)
    with pytest.raises(ValueError, match="no '<cond>/nll' metric"):
        evaluate_trajectories(chunk, None, data, cond, chunk_episodes=2)
