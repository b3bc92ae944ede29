"""Inference: restore round trip, predict == a plain loop over the model, batched form, units."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from learnable_data import learnable_episode

from dmbn_jax import inference
from dmbn_jax.model import DMBN, DMBNConfig, from_model_units, std_from_model_units
from dmbn_jax.training import checkpoint as ckpt_lib
from dmbn_jax.training.dmbn.trainer import build_programs, initial_state
from experiments.configs.tiny import tiny_train_config

S = 16


@pytest.fixture(scope="module")
def setup():
    """Tiny model with perturbed (non-init) params, and one synthetic episode at 16x16."""
    config = tiny_train_config("unused", image_size=S)
    state = initial_state(config, build_programs(config))
    rng = np.random.default_rng(1)
    noisy = jax.tree.map(
        lambda x: jnp.asarray(x + 0.05 * rng.normal(size=x.shape).astype(np.float32)),
        state.params,
    )
    state = state.replace(params=noisy)
    ep = learnable_episode(length=12, image_size=S, theta=0.7)
    return config, state, ep.arrays


def _obs(arrays, steps_img=(3,), steps_joint=(3,)):
    t = np.linspace(0, 1, arrays["joint"].shape[0]).astype(np.float32)
    si, sj = list(steps_img), list(steps_joint)
    return {
        "image": (t[si], arrays["image"][si]),
        "joint": (t[sj], arrays["joint"][sj]),
    }, t


def test_checkpoint_round_trip_bit_identical(setup, tmp_path):
    config, state, arrays = setup
    ckpt = ckpt_lib.Checkpointer(tmp_path)
    ckpt.save(state)
    ckpt.close()
    ckpt_lib.save_config(tmp_path, config)
    restored_config, params = inference.restore(tmp_path, which="latest")
    assert ckpt_lib.config_to_dict(restored_config) == ckpt_lib.config_to_dict(config)
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(state.params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    obs, t = _obs(arrays)
    a = inference.predict(state.params, config, obs, [1.0, 1.0], t)
    b = inference.predict(params, restored_config, obs, [1.0, 1.0], t)
    for name in a:
        for x, y in zip(a[name], b[name], strict=True):
            np.testing.assert_array_equal(x, y)
    # no best checkpoint: 'best' falls back to the latest
    _, best = inference.restore(tmp_path)
    np.testing.assert_array_equal(jax.tree.leaves(best)[0], jax.tree.leaves(params)[0])


def test_predict_equals_plain_loop(setup):
    config, state, arrays = setup
    model_config = DMBNConfig.from_config(config.model)
    specs = model_config.specs
    model = DMBN(model_config)
    obs, t = _obs(arrays, steps_img=(2,), steps_joint=(5, 8))  # different N and times
    w = np.array([1.0, 0.5], np.float32)
    out = inference.predict(state.params, config, obs, w, t)
    assert out["image"][0].shape == (t.size, S, S, 3) and out["joint"][1].shape == (t.size, 7)
    # The same by hand: one model call per query time, each modality in its own slots.
    obs_t = np.array([[t[2], t[5], t[8]]], np.float32)
    img = np.zeros((1, 3, S, S, 3), np.float32)
    img[0, 0] = arrays["image"][2] / 255.0
    joint = np.zeros((1, 3, 7), np.float32)
    joint[0, 1:] = arrays["joint"][[5, 8]] * specs["joint"].scale_array()
    masks = {"image": np.array([[1, 0, 0]], bool), "joint": np.array([[0, 1, 1]], bool)}
    p = np.full((1, 2), 0.5, np.float32)
    apply = jax.jit(model.apply)
    for q in range(t.size):
        ref = apply(
            {"params": state.params},
            {"image": img, "joint": joint},
            obs_t,
            masks,
            w[None],
            p,
            t[None, q : q + 1],
        )
        np.testing.assert_allclose(out["image"][0][q], ref["image"][0][0, 0], atol=1e-5)
        np.testing.assert_allclose(out["image"][1][q], ref["image"][1][0, 0], atol=1e-5)
        raw_mean = from_model_units("joint", specs, ref["joint"][0][0, 0])
        raw_std = std_from_model_units("joint", specs, ref["joint"][1][0, 0])
        np.testing.assert_allclose(out["joint"][0][q], raw_mean, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(out["joint"][1][q], raw_std, rtol=1e-5, atol=1e-5)


def test_predict_batch_masks_and_units(setup):
    config, state, arrays = setup
    obs_a, t = _obs(arrays, steps_img=(1,), steps_joint=(1,))
    obs_b, _ = _obs(arrays, steps_img=(9,), steps_joint=(9,))
    w = {"image": 1.0, "joint": 0.0}  # image only; the joint observations must not matter
    single = [inference.predict(state.params, config, o, w, t) for o in (obs_a, obs_b)]
    # padded batched form: two slots per modality, the second masked out and full of garbage
    batched = {}
    for name in ("image", "joint"):
        vals = np.stack([obs_a[name][1][0], obs_b[name][1][0]])
        garbage = np.full_like(vals, 77)
        batched[name] = (
            np.array([[obs_a[name][0][0], 0.3], [obs_b[name][0][0], 0.9]], np.float32),
            np.stack([vals, garbage], axis=1),
            np.array([[True, False], [True, False]]),
        )
    out = inference.predict_batch(state.params, config, batched, w, t)
    for s in range(2):
        for name in ("image", "joint"):
            np.testing.assert_allclose(out[name][0][s], single[s][name][0], atol=1e-5)
    # Three sets in chunks of two (the last one padded): the same as one call of three.
    three = {n: tuple(np.concatenate([a, a[:1]]) for a in item) for n, item in batched.items()}
    whole = inference.predict_batch(state.params, config, three, w, t)
    chunked = inference.predict_batch(state.params, config, three, w, t, max_frames=2 * len(t))
    on_device = inference.predict_batch(
        state.params, config, three, w, t, max_frames=2 * len(t), to_host=False
    )
    for name in ("image", "joint"):
        for a, b, d in zip(whole[name], chunked[name], on_device[name], strict=True):
            assert a.shape == b.shape == d.shape and a.shape[0] == 3
            assert isinstance(d, jax.Array)
            np.testing.assert_allclose(a, b, atol=1e-6)
            np.testing.assert_array_equal(np.asarray(d), b)
    with pytest.raises(ValueError, match="max_frames"):
        inference.predict_batch(state.params, config, three, w, t, max_frames=0)
    # Means only (stds=False), chunked too: the same means, no stds computed or copied.
    means = inference.predict_batch(
        state.params, config, three, w, t, stds=False, max_frames=2 * len(t)
    )
    for name in ("image", "joint"):
        assert means[name][1] is None
        np.testing.assert_array_equal(means[name][0], chunked[name][0])
    np.testing.assert_array_equal(
        inference.predict(state.params, config, obs_a, {"image": 1.0}, t)["joint"][0],
        single[0]["joint"][0],
    )
    # float images in [0, 1] are accepted like uint8; uint8 output on request
    as_float = {**obs_a, "image": (obs_a["image"][0], obs_a["image"][1] / np.float32(255))}
    f = inference.predict(state.params, config, as_float, w, t, image_uint8=True)
    assert f["image"][0].dtype == np.uint8
    np.testing.assert_allclose(f["image"][0], np.round(single[0]["image"][0] * 255), atol=1)


def test_predict_errors_and_cache(setup):
    config, state, arrays = setup
    obs, t = _obs(arrays)
    with pytest.raises(ValueError, match="no available modality"):
        inference.predict(state.params, config, {"joint": obs["joint"]}, [1.0, 0.0], t)
    with pytest.raises(ValueError, match="unknown modalities"):
        inference.predict(state.params, config, {"sound": obs["joint"]}, [1.0, 1.0], t)
    with pytest.raises(ValueError, match="values"):
        bad = {"joint": (obs["joint"][0], obs["joint"][1][:, :6])}
        inference.predict(state.params, config, bad, [1.0, 1.0], t)
    with pytest.raises(ValueError, match="availability"):
        inference.predict(state.params, config, obs, [1.0, 1.0, 1.0], t)
    before = inference.predict_fn.cache_info()
    inference.predict(state.params, config, obs, [1.0, 1.0], t)
    after = inference.predict_fn.cache_info()
    assert after.hits == before.hits + 1 and after.misses == before.misses


@pytest.mark.parametrize(
    "change, match",
    [
        (
            lambda o, t: ({**o, "joint": (o["joint"][0] + 2.0, o["joint"][1])}, t),
            r"times must be in \[0, 1\]",
        ),
        (lambda o, t: (o, t * 2.0), r"query_times must be in \[0, 1\]"),
        (lambda o, t: (o, np.array([np.nan, 0.5])), "query_times contain NaN"),
        (lambda o, t: (o, np.zeros(0, np.float32)), "query_times is empty"),
        (lambda o, t: (o, t[None]), r"query_times must be \[Q\], got shape \(1, 12\)"),
        (
            lambda o, t: ({**o, "joint": (o["joint"][0], np.full_like(o["joint"][1], np.nan))}, t),
            r"observations\['joint'\] values contain NaN",
        ),
        (
            lambda o, t: ({**o, "image": (o["image"][0], o["image"][1].astype(np.float32))}, t),
            r"float images must be in \[0, 1\], got .* \(0-255 images: pass them as uint8\)",
        ),
        (
            lambda o, t: ({**o, "image": (o["image"][0], o["image"][1].astype(np.int16))}, t),
            r"images must be uint8 \(0-255\) or float in \[0, 1\], got int16",
        ),
        (
            lambda o, t: ({**o, "joint": tuple(a[None] for a in o["joint"])}, t),
            r"observations\['joint'\]: t \[N\], values \[N, \*\(7,\)\], mask \[N\] expected, "
            r"got \(1, 1\)",
        ),
        (lambda o, t: ({**o, "joint": ("a", o["joint"][1])}, t), "times must be numbers"),
    ],
)
def test_predict_checks_its_inputs_before_compiling(setup, change, match, monkeypatch):
    config, state, arrays = setup
    obs, t = change(*_obs(arrays))
    monkeypatch.setattr(inference, "predict_fn", None)  # nothing may reach the model
    with pytest.raises(ValueError, match=match):
        inference.predict(state.params, config, obs, [1.0, 1.0], t)


def test_predict_batch_checks_in_batched_shapes_and_ignores_padding(setup, monkeypatch):
    config, state, arrays = setup
    obs, t = _obs(arrays)
    batched = {n: tuple(np.asarray(a)[None] for a in item) for n, item in obs.items()}
    with pytest.raises(ValueError, match=r"t \[S, N\], values \[S, N, \*\(7,\)\]"):
        inference.predict_batch(state.params, config, {"joint": obs["joint"]}, [1.0, 1.0], t)
    with pytest.raises(ValueError, match=r"query_times must be \[Q\] or \[S, Q\]"):
        inference.predict_batch(state.params, config, batched, [1.0, 1.0], t[None, None])
    with pytest.raises(ValueError, match="blend must be finite"):
        inference.predict_batch(state.params, config, batched, [1.0, 1.0], t, blend=[np.nan, 1])
    # NaN and out-of-range times in masked-out slots are padding: zeroed, never seen.
    t_j, v_j = obs["joint"]
    padded = {
        **batched,
        "joint": (
            np.array([[t_j[0], np.nan]], np.float32),
            np.stack([np.concatenate([v_j, np.full_like(v_j, np.nan)])]),
            np.array([[True, False]]),
        ),
    }
    out = inference.predict_batch(state.params, config, padded, [1.0, 1.0], t)
    ref = inference.predict(state.params, config, obs, [1.0, 1.0], t)
    for name in ref:
        np.testing.assert_allclose(out[name][0][0], ref[name][0], atol=1e-5)


def test_params_of_another_model_are_named_before_compiling(setup, monkeypatch):
    config, state, arrays = setup
    obs, t = _obs(arrays)
    other = config.copy_and_resolve_references()
    other.model.latent_dim = 16  # another run's model
    monkeypatch.setattr(inference, "predict_fn", None)  # nothing may compile
    with pytest.raises(ValueError, match=r"params do not fit the config's model: params\[") as e:
        inference.predict(state.params, other, obs, [1.0, 1.0], t)
    assert "has shape" in str(e.value) and "this model's is" in str(e.value)
    fewer = {k: v for k, v in state.params.items() if k != sorted(state.params)[0]}
    with pytest.raises(ValueError, match="is missing"):
        inference.predict(fewer, config, obs, [1.0, 1.0], t)
