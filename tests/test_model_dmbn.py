"""The DMBN module on tiny configs: shapes, masking, Eq. 3 in the model, jit/vmap, 3 modalities."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dmbn_jax.model import (
    DMBN,
    DMBNConfig,
    blend,
    dmbn_loss,
    modality_specs_from_config,
    tiny_model_config,
    vector_modality_config,
)
from dmbn_jax.model.decoders import upsample2x, upsample_conv
from dmbn_jax.model.s2d import depth_to_space, s2d_kernel, s2d_upsample_kernel, space_to_depth


def _dmbn(cfg):
    """The model of a config.model ConfigDict (the typed config built once, as training does)."""
    return DMBN(DMBNConfig.from_config(cfg))


B, N, K = 3, 4, 5
# Two conv stages keep compile times low; the six-stage layout has its own shape test.
SIZE, STAGES = 16, 2


def _init(model, inputs, seed=0):
    """Jitted init with an 'rbg' key: threefry init compiles slowly on a loaded 2-core CPU."""
    return jax.jit(model.init)(jax.random.key(seed, impl="rbg"), *inputs)


def _inputs(cfg, seed=0, b=B, n=N, k=K):
    rng = np.random.default_rng(seed)
    specs = modality_specs_from_config(cfg)
    obs = {
        name: jnp.asarray(rng.uniform(0, 1, size=(b, n, *s.shape)).astype(np.float32))
        for name, s in specs.items()
    }
    obs_t = jnp.asarray(np.sort(rng.uniform(0, 1, size=(b, n)), axis=1).astype(np.float32))
    mask = np.ones((b, n), bool)
    mask[0, 2:] = False  # padding in row 0
    obs_mask = {name: jnp.asarray(mask) for name in specs}
    m = len(specs)
    w = jnp.ones((b, m), jnp.float32)
    p = jnp.asarray(rng.dirichlet(np.ones(m), size=b).astype(np.float32))
    t_target = jnp.asarray(rng.uniform(0, 1, size=(b, k)).astype(np.float32))
    return obs, obs_t, obs_mask, w, p, t_target


@pytest.fixture(scope="module")
def tiny():
    cfg = tiny_model_config(image_size=SIZE, stages=STAGES)
    model = _dmbn(cfg)
    inputs = _inputs(cfg)
    variables = _init(model, inputs)
    return cfg, model, variables, inputs


@pytest.fixture(scope="module")
def apply_jit(tiny):
    return jax.jit(tiny[1].apply)


@pytest.fixture(scope="module")
def method_jit(tiny):
    """name -> jitted ``model.apply(variables, ..., method=DMBN.<name>)``."""
    _, model, variables, _ = tiny
    names = ("encode", "aggregate", "represent", "decode")
    return {
        n: jax.jit(functools.partial(model.apply, variables, method=getattr(DMBN, n)))
        for n in names
    }


@pytest.fixture(scope="module")
def grad_jit(tiny):
    """Gradient of a sum of all outputs w.r.t. the parameters, given (obs, w, p)."""
    _, model, variables, (_, obs_t, obs_mask, _, _, t_target) = tiny

    def loss(params, obs, w, p):
        out = model.apply({"params": params}, obs, obs_t, obs_mask, w, p, t_target)
        return sum(jnp.sum(m) + jnp.sum(s) for m, s in out.values())

    return jax.jit(jax.grad(loss))


def _assert_same(a, b):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(x, y)


def test_output_shapes_and_ranges(tiny, method_jit):
    cfg, model, variables, inputs = tiny
    out = model.apply(variables, *inputs)  # eager: also runs blend's concrete weight check
    assert set(out) == {"image", "joint"}
    assert out["image"][0].shape == out["image"][1].shape == (B, K, SIZE, SIZE, 3)
    assert out["joint"][0].shape == out["joint"][1].shape == (B, K, 7)
    mean, std = out["image"]
    assert np.all((mean >= 0) & (mean <= 1))
    for name, (_, std) in out.items():
        assert np.all(std > cfg.modalities[name].min_std), name
    lat = method_jit["encode"](*inputs[:3])
    assert {k: v.shape for k, v in lat.items()} == {"image": (B, N, 8), "joint": (B, N, 8)}
    r = method_jit["represent"](*inputs[:5])
    assert r.shape == (B, 8)
    dec = method_jit["decode"](r, inputs[5])
    for x, y in zip(jax.tree.leaves(dec), jax.tree.leaves(out), strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6)


def test_six_stage_tiny_model_at_64():
    cfg = tiny_model_config(image_size=64)
    model = _dmbn(cfg)
    inputs = _inputs(cfg, b=2, n=2, k=3)
    variables = _init(model, inputs)
    assert [k for k in variables["params"]["encoders_image"]] == [f"conv{i}" for i in range(6)] + [
        "out"
    ]
    out = jax.jit(model.apply)(variables, *inputs)
    assert out["image"][0].shape == out["image"][1].shape == (2, 3, 64, 64, 3)
    assert np.all(np.isfinite(out["image"][1])) and np.all(out["image"][1] > 0.01)


def test_targets_are_queried_independently(tiny, method_jit):
    """Decoding K times at once equals decoding each time on its own."""
    _, _, _, inputs = tiny
    r = method_jit["represent"](*inputs[:5])
    full = method_jit["decode"](r, inputs[5])
    one = method_jit["decode"](r, inputs[5][:, 2:3])
    for name in full:
        np.testing.assert_allclose(one[name][0][:, 0], full[name][0][:, 2], rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("dead", ["image", "joint"])
def test_unavailable_modality_values_are_irrelevant(tiny, apply_jit, grad_jit, dead):
    cfg, model, variables, (obs, obs_t, obs_mask, w, p, t_target) = tiny
    idx = list(modality_specs_from_config(cfg)).index(dead)
    w = w.at[1, idx].set(0.0)  # row 1: modality unavailable
    p = p.at[2, idx].set(0.0)  # row 2: blending weight 0
    ref = apply_jit(variables, obs, obs_t, obs_mask, w, p, t_target)
    for fill in (0.5, np.nan, np.inf):
        changed = dict(obs)
        changed[dead] = obs[dead].at[1:].set(fill)
        _assert_same(apply_jit(variables, changed, obs_t, obs_mask, w, p, t_target), ref)
    # NaN in an unavailable modality cannot reach the gradients either.
    grads = grad_jit(variables["params"], changed, w, p)
    assert all(np.all(np.isfinite(g)) for g in jax.tree.leaves(grads))


def test_padding_values_are_irrelevant(tiny, apply_jit):
    _, _, variables, (obs, obs_t, obs_mask, w, p, t_target) = tiny
    ref = apply_jit(variables, obs, obs_t, obs_mask, w, p, t_target)
    bad = {k: v.at[0, 2:].set(np.nan) for k, v in obs.items()}
    _assert_same(
        apply_jit(variables, bad, obs_t.at[0, 2:].set(np.nan), obs_mask, w, p, t_target), ref
    )


def test_representation_invariant_to_order_and_padding(tiny, method_jit):
    _, _, _, (obs, obs_t, obs_mask, w, p, _) = tiny
    rep = method_jit["represent"]
    ref = rep(obs, obs_t, obs_mask, w, p)
    perm = np.array([3, 1, 0, 2])
    permuted = rep(
        {k: v[:, perm] for k, v in obs.items()},
        obs_t[:, perm],
        {k: v[:, perm] for k, v in obs_mask.items()},
        w,
        p,
    )
    np.testing.assert_allclose(permuted, ref, rtol=1e-5, atol=1e-6)
    pad = 3
    padded = rep(
        {k: jnp.concatenate([v, jnp.full((B, pad, *v.shape[2:]), 7.0)], 1) for k, v in obs.items()},
        jnp.concatenate([obs_t, jnp.full((B, pad), 0.3)], 1),
        {k: jnp.concatenate([v, jnp.zeros((B, pad), bool)], 1) for k, v in obs_mask.items()},
        w,
        p,
    )
    np.testing.assert_allclose(padded, ref, rtol=1e-5, atol=1e-6)


def test_represent_is_eq3_of_modality_means(tiny, method_jit):
    _, _, _, (obs, obs_t, obs_mask, _, _, _) = tiny
    w = jnp.array([[1.0, 0.5], [0.2, 1.0], [1.0, 1.0]])
    p = jnp.array([[0.3, 0.7], [0.5, 0.5], [0.9, 0.1]])
    agg = method_jit["aggregate"](obs, obs_t, obs_mask)
    lat = method_jit["encode"](obs, obs_t, obs_mask)
    mask0 = np.asarray(obs_mask["image"][0])
    np.testing.assert_allclose(agg["image"][0][0], lat["image"][0][mask0].mean(0), rtol=1e-5)
    reps = np.stack([agg["image"][0], agg["joint"][0]], axis=1)
    expect = (p[:, :, None] * w[:, :, None] * reps).sum(1) / (p * w).sum(1, keepdims=True)
    got = method_jit["represent"](obs, obs_t, obs_mask, w, p)
    np.testing.assert_allclose(got, expect, rtol=1e-5, atol=1e-6)


def test_modality_without_observations_is_excluded(tiny):
    _, model, variables, (obs, obs_t, obs_mask, w, p, _) = tiny
    rep = lambda *a: model.apply(variables, *a, method=DMBN.represent)  # noqa: E731
    no_joint = dict(obs_mask, joint=jnp.zeros_like(obs_mask["joint"]))
    ref = rep(obs, obs_t, obs_mask, w.at[:, 1].set(0.0), p)
    np.testing.assert_array_equal(rep(obs, obs_t, no_joint, w, p), ref)
    np.testing.assert_array_equal(rep({"image": obs["image"]}, obs_t, obs_mask, w, p), ref)
    with pytest.raises(ValueError, match="sum_m p_m w_m == 0"):
        rep(obs, obs_t, no_joint, w.at[:, 0].set(0.0), p)


def test_jit_and_vmap_equal_python_loop(tiny, apply_jit):
    _, model, variables, inputs = tiny
    batched = apply_jit(variables, *inputs)

    def one(o, t, m, w, p, tt):  # unbatched example -> unbatched outputs
        add = lambda x: x[None]  # noqa: E731
        out = model.apply(variables, *jax.tree.map(add, (o, t, m, w, p, tt)))
        return jax.tree.map(lambda x: x[0], out)

    vmapped = jax.jit(jax.vmap(one))(*inputs)
    for b in range(B):
        looped = one(*jax.tree.map(lambda x, b=b: x[b], inputs))
        for got in (batched, vmapped):
            for x, y in zip(jax.tree.leaves(got), jax.tree.leaves(looped), strict=True):
                np.testing.assert_allclose(x[b], y, rtol=1e-5, atol=1e-6)


def test_three_modalities_need_no_code_change():
    cfg = tiny_model_config(image_size=SIZE, stages=STAGES)
    cfg.modalities.touch = vector_modality_config(3, encoder=(8,), decoder=(8,), loss_weight=0.1)
    specs = modality_specs_from_config(cfg)
    assert list(specs) == ["image", "joint", "touch"]
    model = _dmbn(cfg)
    obs, obs_t, obs_mask, w, p, t_target = _inputs(cfg, seed=3)
    assert w.shape == (B, 3)
    variables = _init(model, (obs, obs_t, obs_mask, w, p, t_target), 1)
    assert "encoders_touch" in variables["params"] and "decoders_touch" in variables["params"]
    w = w.at[0, 2].set(0.0).at[1, 0].set(0.3)

    @jax.jit
    def run(obs, obs_t, obs_mask, w, p, t_target):
        apply = functools.partial(model.apply, variables)
        agg = apply(obs, obs_t, obs_mask, method=DMBN.aggregate)
        r = apply(obs, obs_t, obs_mask, w, p, method=DMBN.represent)
        out = apply(obs, obs_t, obs_mask, w, p, t_target)
        targets = {k: v[:, :2] for k, v in obs.items()}
        loss = dmbn_loss(
            apply(obs, obs_t, obs_mask, w, p, obs_t[:, :2]),
            targets,
            obs_mask["image"][:, :2],
            specs,
        )
        return agg, r, out, loss

    agg, r, out, (total, nlls) = run(obs, obs_t, obs_mask, w, p, t_target)
    assert out["touch"][0].shape == (B, K, 3) and out["image"][0].shape == (B, K, SIZE, SIZE, 3)
    reps = jnp.stack([agg[k][0] for k in specs], axis=1)
    np.testing.assert_allclose(r, blend(reps, w, p), rtol=1e-5, atol=1e-6)
    assert set(nlls) == set(specs) and np.isfinite(total)


def test_unshared_trunk_and_authors_std():
    cfg = tiny_model_config(image_size=SIZE, stages=STAGES, shared_dense=False, std_param="authors")
    cfg.modalities.image.min_std = 0.0
    model = _dmbn(cfg)
    inputs = _inputs(cfg, b=2, n=2, k=2)
    variables = _init(model, inputs, 2)
    params = variables["params"]
    assert "trunk" not in params and {"trunks_image", "trunks_joint"} <= set(params)
    out = jax.jit(model.apply)(variables, *inputs)
    std = np.asarray(out["image"][1])
    # softplus(sigmoid(.)) lies in (log 2, log(1 + e)) = (0.693, 1.313).
    assert np.all((std > np.log(2.0)) & (std < np.log1p(np.e)))


def test_module_is_hashable_and_frozen():
    cfg = tiny_model_config(image_size=SIZE, stages=STAGES)
    model = _dmbn(cfg)
    assert hash(model) == hash(_dmbn(cfg))  # usable as a static jit argument
    cfg.latent_dim = 16  # later edits of the caller's config do not reach the module
    assert model.config.latent_dim == 8


def test_bad_inputs_raise(tiny):
    cfg, model, variables, (obs, obs_t, obs_mask, w, p, t_target) = tiny
    with pytest.raises(ValueError, match="init needs every modality"):
        model.init(jax.random.key(0), {"joint": obs["joint"]}, obs_t, obs_mask, w, p, t_target)
    with pytest.raises(ValueError, match="to_model_units"):
        bad = dict(obs, image=(obs["image"] * 255).astype(jnp.uint8))
        model.apply(variables, bad, obs_t, obs_mask, w, p, t_target)
    with pytest.raises(ValueError, match="obs\\['joint'\\]"):
        model.apply(
            variables, dict(obs, joint=obs["joint"][..., :6]), obs_t, obs_mask, w, p, t_target
        )
    with pytest.raises(ValueError, match="w and p"):
        model.apply(variables, obs, obs_t, obs_mask, w[:, :1], p, t_target)
    with pytest.raises(ValueError, match="unknown modalities"):
        model.apply(variables, dict(obs, sound=obs["joint"]), obs_t, obs_mask, w, p, t_target)


def test_bfloat16_compute_keeps_float32_params_and_outputs(tiny, apply_jit):
    cfg, model, variables, inputs = tiny
    cfg16 = tiny_model_config(image_size=SIZE, stages=STAGES, dtype="bfloat16")
    model16 = _dmbn(cfg16)
    # Same parameter tree, all float32, whatever the compute dtype.
    shapes16 = jax.eval_shape(model16.init, jax.random.key(0, impl="rbg"), *inputs)
    assert jax.tree.structure(shapes16) == jax.tree.structure(variables)
    assert {x.dtype for x in jax.tree.leaves(shapes16)} == {jnp.dtype(jnp.float32)}

    apply16 = jax.jit(model16.apply)
    out32, out16 = apply_jit(variables, *inputs), apply16(variables, *inputs)
    for name, (mean, std) in out16.items():
        assert mean.dtype == std.dtype == jnp.float32, name
        assert np.all(np.isfinite(mean)) and np.all(np.isfinite(std)), name
        assert np.max(np.abs(mean - out32[name][0])) < 0.05, name
        assert np.max(np.abs(std - out32[name][1])) < 0.05, name
        assert np.max(np.abs(mean - out32[name][0])) > 0, name  # bf16 really was used

    def convs(text):
        return [ln for ln in text.splitlines() if "stablehlo.convolution" in ln]

    hlo16 = convs(apply16.lower(variables, *inputs).as_text())
    hlo32 = convs(apply_jit.lower(variables, *inputs).as_text())
    assert hlo16 and all("bf16" in ln for ln in hlo16)
    assert hlo32 and not any("bf16" in ln for ln in hlo32)


def test_model_dtype_default_and_validation(tiny, apply_jit):
    cfg, _, variables, inputs = tiny
    old = tiny_model_config(image_size=SIZE, stages=STAGES)
    del old["dtype"]  # configs written before the key existed compute in float32
    out_old = jax.jit(_dmbn(old).apply)(variables, *inputs)
    _assert_same(out_old, apply_jit(variables, *inputs))
    with pytest.raises(ValueError, match="float32.*bfloat16.*'float64'"):
        _dmbn(tiny_model_config(image_size=SIZE, stages=STAGES, dtype="float64"))


def test_packed_encoding_gives_the_masked_values_and_gradients(
    tiny, apply_jit, grad_jit, method_jit
):
    """max_obs: only the present observations are encoded, packed; same outputs and grads."""
    _, model, variables, inputs = tiny
    obs, obs_t, obs_mask, w, p, t_target = inputs
    present = int(np.sum(obs_mask["image"]))
    assert present < B * N  # row 0 has padding
    packed = jax.jit(functools.partial(model.apply, max_obs=present))
    _assert_close(packed(variables, *inputs), apply_jit(variables, *inputs))

    def loss(params):
        out = model.apply({"params": params}, obs, obs_t, obs_mask, w, p, t_target, present)
        return sum(jnp.sum(m) + jnp.sum(s) for m, s in out.values())

    grads = jax.jit(jax.grad(loss))(variables["params"])
    _assert_close(grads, grad_jit(variables["params"], obs, w, p), rtol=1e-4, atol=1e-5)
    agg = functools.partial(model.apply, variables, method=DMBN.aggregate, max_obs=present)
    masked = method_jit["aggregate"](obs, obs_t, obs_mask)
    _assert_close(jax.jit(agg)(obs, obs_t, obs_mask), masked)
    enc = functools.partial(model.apply, variables, method=DMBN.encode, max_obs=present)
    np.testing.assert_array_equal(jax.jit(enc)(obs, obs_t, obs_mask)["image"][0, 2:], 0.0)
    # More observations than max_obs: a clear error on concrete masks, NaN under jit.
    with pytest.raises(ValueError, match=f"more than max_obs={present - 1}"):
        model.apply(variables, *inputs, max_obs=present - 1)
    too_few = jax.jit(functools.partial(model.apply, max_obs=present - 1))(variables, *inputs)
    assert np.all(np.isnan(too_few["image"][0]))


def _assert_close(a, b, rtol=1e-5, atol=1e-6):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=atol)


@pytest.mark.parametrize("shape", [(2, 1, 1, 3), (1, 3, 5, 2), (2, 4, 4, 6)])
def test_fused_upsample_conv_equals_conv_of_upsampled(shape):
    x = jax.random.normal(jax.random.key(0, impl="rbg"), shape)
    kernel = jax.random.normal(jax.random.key(1, impl="rbg"), (3, 3, shape[-1], 5))
    up = jnp.repeat(jnp.repeat(x, 2, axis=1), 2, axis=2)
    ref = jax.lax.conv_general_dilated(
        up, kernel, (1, 1), "SAME", dimension_numbers=("NHWC", "HWIO", "NHWC")
    )
    out = upsample_conv(x, kernel)
    assert out.shape == ref.shape
    np.testing.assert_allclose(out, ref, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("shape", [(2, 2, 2, 3), (1, 6, 4, 2)])
def test_s2d_convs_equal_full_resolution_convs(shape):
    x = jax.random.normal(jax.random.key(0, impl="rbg"), shape)
    kernel = jax.random.normal(jax.random.key(1, impl="rbg"), (3, 3, shape[-1], 5))

    def conv(x, k):
        return jax.lax.conv_general_dilated(
            x, k, (1, 1), "SAME", dimension_numbers=("NHWC", "HWIO", "NHWC")
        )

    np.testing.assert_array_equal(depth_to_space(space_to_depth(x)), x)
    ref = space_to_depth(conv(x, kernel))
    np.testing.assert_allclose(conv(space_to_depth(x), s2d_kernel(kernel)), ref, atol=1e-5)
    ref_up = space_to_depth(conv(upsample2x(x), kernel))
    np.testing.assert_allclose(conv(x, s2d_upsample_kernel(kernel)), ref_up, atol=1e-5)


@pytest.mark.parametrize(
    "impl, stem, op",
    [("s2d", "direct", "xla"), ("fused", "s2d", "xla"), ("s2d", "s2d", "xla"),
     ("fused", "direct", "gemm"), ("s2d", "s2d", "gemm")],
)  # fmt: skip
def test_conv_impls_share_params_and_values(tiny, apply_jit, grad_jit, impl, stem, op):
    """Every upsample_conv / encoder_stem / conv_op gives the fused/direct/xla model's params
    and values."""
    cfg, _, variables, inputs = tiny
    assert (cfg.upsample_conv, cfg.encoder_stem, cfg.get("conv_op")) == ("fused", "direct", None)
    other = tiny_model_config(image_size=SIZE, stages=STAGES, upsample_conv=impl, encoder_stem=stem)
    other.conv_op = op
    direct = _dmbn(other)
    # Same init (names, shapes and values): checkpoints restore into either layout.
    _assert_same(_init(direct, inputs), variables)
    out_f, out_d = apply_jit(variables, *inputs), jax.jit(direct.apply)(variables, *inputs)
    for name in out_f:
        for a, b in zip(out_f[name], out_d[name], strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    _, obs_t, obs_mask, w, p, t_target = inputs

    def loss(params):
        out = direct.apply({"params": params}, inputs[0], obs_t, obs_mask, w, p, t_target)
        return sum(jnp.sum(m) + jnp.sum(s) for m, s in out.values())

    g_d = jax.jit(jax.grad(loss))(variables["params"])
    g_f = grad_jit(variables["params"], inputs[0], w, p)
    for a, b in zip(jax.tree.leaves(g_f), jax.tree.leaves(g_d), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match="upsample_conv.*'s2d'.*'bilinear'"):
        _dmbn(tiny_model_config(image_size=SIZE, stages=STAGES, upsample_conv="bilinear"))
    with pytest.raises(ValueError, match="encoder_stem.*'s2d'.*'fft'"):
        _dmbn(tiny_model_config(image_size=SIZE, stages=STAGES, encoder_stem="fft"))
    bad = tiny_model_config(image_size=SIZE, stages=STAGES)
    bad.conv_op = "winograd"
    with pytest.raises(ValueError, match="conv_op.*'gemm'.*'winograd'"):
        _dmbn(bad)


@pytest.mark.parametrize("op, grouped", [("xla", True), ("gemm", False)])
def test_vmapped_seeds_grouped_convs_only_with_xla(tiny, op, grouped):
    """Stacked parameters of 2 seeds, vmapped (lowered only): the 'gemm' conv op makes every
    convolution a batched matmul, 'xla' turns them into grouped convolutions. That each
    seed gets its own run: tests/test_seed_study.py."""
    _, _, _, inputs = tiny
    cfg = tiny_model_config(image_size=SIZE, stages=STAGES, upsample_conv="s2d", encoder_stem="s2d")
    cfg.conv_op = op
    model = _dmbn(cfg)
    params = jax.eval_shape(lambda: _init(model, inputs)["params"])
    stacked = jax.tree.map(lambda x: jax.ShapeDtypeStruct((2, *x.shape), x.dtype), params)

    def loss(p):
        out = model.apply({"params": p}, *inputs)
        return sum(jnp.sum(m) + jnp.sum(s) for m, s in out.values())

    hlo = jax.jit(jax.vmap(jax.grad(loss))).lower(stacked).as_text()
    assert ("feature_group_count" in hlo or "batch_group_count" in hlo) == grouped
    assert ("convolution" in hlo) == (op == "xla")  # 'gemm': no convolution at all
