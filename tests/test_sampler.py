"""Sampler properties: n, times, no duplicates, p on the simplex, Dirichlet moments, masks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dmbn_jax.training.dmbn.sampler import (
    SamplerConfig,
    TrajectoryData,
    gather_batch,
    packed_size,
    sample_batch,
    sample_counts,
    sample_indices_jit,
)

LENGTHS = np.array([1, 2, 3, 7, 40], np.int32)
TMAX = 40


def _data() -> TrajectoryData:
    """Values encode (episode, step) so gathered values can be checked against indices."""
    n = LENGTHS.shape[0]
    ep = np.arange(n)[:, None, None]
    st = np.arange(TMAX)[None, :, None]
    joint = np.broadcast_to(1000.0 * ep + st, (n, TMAX, 7)).astype(np.float32)
    image = np.broadcast_to(
        (np.arange(TMAX) % 256).astype(np.uint8)[None, :, None, None, None], (n, TMAX, 2, 2, 3)
    ).copy()
    t = np.zeros((n, TMAX), np.float32)
    for i, length in enumerate(LENGTHS):
        t[i, :length] = np.linspace(0, 1, length)
    return TrajectoryData(arrays={"image": image, "joint": joint}, t=t, lengths=LENGTHS)


def _cfg(**kw) -> SamplerConfig:
    base = dict(batch_size=512, obs_max=5, num_targets=3, modalities=("image", "joint"))
    base.update(kw)
    return SamplerConfig(**base)


def _indices(key: int, cfg: SamplerConfig):
    return jax.device_get(sample_indices_jit(jax.random.PRNGKey(key), LENGTHS, tmax=TMAX, cfg=cfg))


@pytest.fixture(scope="module")
def drawn():
    cfg = _cfg()
    return cfg, _indices(0, cfg)


def test_n_within_bounds_and_capped_by_length(drawn):
    cfg, idx = drawn
    n = idx.obs_valid.sum(axis=1)
    length = LENGTHS[idx.episode]
    assert n.min() >= 1
    assert np.all(n <= np.minimum(cfg.obs_max, length))
    # the valid slots come first
    assert np.all(idx.obs_valid == (np.arange(cfg.obs_max)[None] < n[:, None]))
    # long episodes: every n in 1..obs_max occurs, roughly uniformly
    counts = np.bincount(n[length >= cfg.obs_max], minlength=cfg.obs_max + 1)[1:]
    assert counts.min() > 0.5 * counts.mean()


def _counts(cfg: SamplerConfig, length: int, draws: int = 3000) -> np.ndarray:
    """[draws, B] counts of `sample_counts` for trajectories of one length."""
    lengths = jnp.full((cfg.batch_size,), length, jnp.int32)
    keys = jax.random.split(jax.random.PRNGKey(11), draws)
    draw = jax.jit(jax.vmap(lambda k: sample_counts(k, lengths, cfg)))
    return np.asarray(draw(keys))


def _chi2_uniform(values: np.ndarray, k: int) -> float:
    freq = np.bincount(values, minlength=k + 1)[1:]
    assert freq.sum() == values.size, "a value outside 1..k"
    expected = values.size / k
    return float(np.sum((freq - expected) ** 2 / expected))


def test_packed_size():
    assert [packed_size(_cfg(batch_size=b)) for b in (1, 5, 7, 128)] == [5, 15, 24, 387]
    assert packed_size(_cfg(batch_size=4, obs_max=1)) == 4


@pytest.mark.parametrize("batch_size", [10, 7, 3])
def test_counts_balanced_with_uniform_marginals(batch_size):
    """Blocks of obs_max trajectories hold a permutation of 1..obs_max (a last partial block
    r distinct counts), so the batch total is bounded by packed_size; every trajectory's n is
    still U{1..obs_max} (chi-square, 4 dof: 18.5 is the 0.1 % level)."""
    cfg = _cfg(batch_size=batch_size)
    counts = _counts(cfg, length=40)
    full = batch_size // 5 * 5
    for block in range(full // 5):
        block_counts = np.sort(counts[:, 5 * block : 5 * block + 5], axis=1)
        assert np.all(block_counts == np.arange(1, 6))
    tail = np.sort(counts[:, full:], axis=1)
    assert np.all(np.diff(tail, axis=1) > 0), "repeated count in the partial block"
    assert counts.sum(axis=1).max() <= packed_size(cfg)
    for b in (0, batch_size - 1):
        assert _chi2_uniform(counts[:, b], 5) < 18.5


def test_counts_of_short_episodes_uniform_up_to_their_length():
    cfg = _cfg(batch_size=10)
    counts = _counts(cfg, length=3)
    assert counts.max() == 3 and counts.sum(axis=1).max() <= packed_size(cfg)
    assert _chi2_uniform(counts[:, 0], 3) < 13.8  # 2 dof, 0.1 %
    assert _chi2_uniform(counts[:, 9], 3) < 13.8


def test_times_valid_and_distinct(drawn):
    cfg, idx = drawn
    length = LENGTHS[idx.episode]
    for b in range(cfg.batch_size):
        obs = idx.obs_idx[b][idx.obs_valid[b]]
        assert np.all((obs >= 0) & (obs < length[b]))
        assert len(set(obs.tolist())) == len(obs), "duplicate observation time"
    assert np.all((idx.target_idx >= 0) & (idx.target_idx < length[:, None]))
    assert idx.target_idx.shape == (cfg.batch_size, cfg.num_targets)
    assert set(np.unique(idx.episode)) == set(range(len(LENGTHS)))


def test_blend_on_simplex_uniform_for_two(drawn):
    cfg, idx = drawn
    assert idx.p.shape == (cfg.batch_size, 2)
    assert np.all(idx.p >= 0)
    np.testing.assert_allclose(idx.p.sum(axis=1), 1.0, atol=1e-5)
    p0 = np.sort(idx.p[:, 0])  # Dirichlet(1, 1): p0 ~ U(0, 1); Kolmogorov-Smirnov distance
    ks = np.max(np.abs(p0 - (np.arange(1, p0.size + 1) / p0.size)))
    assert ks < 1.63 / np.sqrt(p0.size)  # 1% level
    np.testing.assert_array_equal(idx.w, 1.0)


@pytest.mark.parametrize("alpha", [1.0, 0.5])
def test_dirichlet_three_modalities_and_drop(alpha):
    cfg = _cfg(
        batch_size=4000,
        modalities=("a", "b", "c"),
        dirichlet_alpha=alpha,
        availability="drop",
        drop_prob=0.6,
    )
    idx = _indices(1, cfg)
    p, w = idx.p, idx.w
    assert p.shape == (4000, 3)
    np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-5)
    a0 = 3 * alpha
    var = alpha * (a0 - alpha) / (a0**2 * (a0 + 1))
    np.testing.assert_allclose(p.mean(axis=0), 1 / 3, atol=0.02)
    np.testing.assert_allclose(p.var(axis=0), var, rtol=0.15)
    # availability: 0/1, at least one kept; P(kept) = (1 - d) + d^M / M (all-dropped rows keep
    # one at random)
    assert set(np.unique(w)) <= {0.0, 1.0}
    assert np.all(w.sum(axis=1) >= 1)
    np.testing.assert_allclose(w.mean(axis=0), 0.4 + 0.6**3 / 3, atol=0.03)


def test_gather_matches_indices_and_host_path(drawn):
    cfg = drawn[0]
    data = _data()
    batch = jax.jit(lambda k, d: sample_batch(k, d, cfg))(jax.random.PRNGKey(3), data)
    idx = _indices(3, cfg)
    host = gather_batch(data, idx, cfg.modalities)  # numpy path
    for a, b in zip(jax.tree.leaves(batch), jax.tree.leaves(host), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    joint = np.asarray(batch.obs["joint"])[..., 0]
    np.testing.assert_array_equal(joint, 1000.0 * idx.episode[:, None] + idx.obs_idx)
    np.testing.assert_array_equal(
        np.asarray(batch.targets["joint"])[..., 0],
        1000.0 * idx.episode[:, None] + idx.target_idx,
    )
    np.testing.assert_array_equal(batch.obs_t, data.t[idx.episode[:, None], idx.obs_idx])
    assert batch.obs["image"].dtype == jnp.uint8
    np.testing.assert_array_equal(batch.obs_mask["image"], idx.obs_valid)


def test_unobserved_targets_never_observed_and_uniform():
    cfg = _cfg(batch_size=4000, num_targets=4, target_sampling="unobserved")
    idx = _indices(11, cfg)
    length = LENGTHS[idx.episode]
    counts = np.zeros(TMAX)
    for b in range(cfg.batch_size):
        obs = set(idx.obs_idx[b][idx.obs_valid[b]].tolist())
        tgt = idx.target_idx[b]
        assert np.all((tgt >= 0) & (tgt < length[b]))
        if len(obs) < length[b]:
            assert not obs & set(tgt.tolist()), (b, obs, tgt)
        else:  # every step observed (a 1-step episode): targets from all steps
            assert len(obs) == length[b]
        if length[b] == TMAX:
            counts[tgt] += 1
    # Each step of the long episode is a target with probability 1 - E[n]/40 per draw: uniform.
    assert counts.min() > 0.6 * counts.mean()


def test_default_targets_include_observed_steps(drawn):
    cfg, idx = drawn
    hits = [
        bool(set(idx.obs_idx[b][idx.obs_valid[b]].tolist()) & set(idx.target_idx[b].tolist()))
        for b in range(cfg.batch_size)
        if LENGTHS[idx.episode[b]] <= 3
    ]
    assert any(hits)


def test_deterministic_per_key(drawn):
    cfg = drawn[0]
    a, b, c = _indices(5, cfg), _indices(5, cfg), _indices(6, cfg)
    np.testing.assert_array_equal(a.obs_idx, b.obs_idx)
    assert not np.array_equal(np.asarray(a.target_idx), np.asarray(c.target_idx))


def test_paper_setting_batch_one():
    cfg = _cfg(batch_size=1, num_targets=1)
    batch = jax.jit(lambda k, d: sample_batch(k, d, cfg))(jax.random.PRNGKey(7), _data())
    assert batch.obs["joint"].shape == (1, 5, 7)
    assert batch.targets["image"].shape == (1, 1, 2, 2, 3)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(obs_max=0), "obs_max"),
        (dict(batch_size=0), "batch_size"),
        (dict(num_targets=0), "num_targets"),
        (dict(availability="some"), "availability"),
        (dict(dirichlet_alpha=0.0), "dirichlet_alpha"),
        (dict(modalities=("a", "a")), "duplicate"),
        (dict(target_sampling="some"), "target_sampling"),
    ],
)
def test_config_errors(kw, match):
    with pytest.raises(ValueError, match=match):
        _cfg(**kw)


def test_time_jitter_shifts_only_the_observation_times():
    """time_jitter draws nothing else differently: the same steps, targets and blends; the
    observations' times move by at most j (clipped to [0, 1]), the targets' not at all."""
    data = _data()
    plain, jittered = _cfg(), _cfg(time_jitter=0.1)
    a, b = _indices(5, plain), _indices(5, jittered)
    for name in ("episode", "obs_idx", "obs_valid", "target_idx", "w", "p"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.any(a.obs_dt)
    assert 0 < np.abs(b.obs_dt).max() <= 0.1
    ba, bb = gather_batch(data, a, plain.modalities), gather_batch(data, b, plain.modalities)
    np.testing.assert_array_equal(ba.target_t, bb.target_t)
    np.testing.assert_array_equal(ba.obs["image"], bb.obs["image"])
    shift = np.asarray(bb.obs_t) - np.asarray(ba.obs_t)
    assert np.abs(shift).max() <= 0.1 + 1e-6 and np.abs(shift).max() > 0
    assert np.all((np.asarray(bb.obs_t) >= 0) & (np.asarray(bb.obs_t) <= 1))
    with pytest.raises(ValueError, match="time_jitter"):
        _cfg(time_jitter=-0.1)
