"""Retrieval baselines: same-time search, resampling, exact recovery of training trajectories."""

import jax.numpy as jnp
import numpy as np
import pytest

from dmbn_jax.baselines import retrieval

LENGTHS = np.array([5, 9, 7, 12], np.int32)
TMAX = 12


def _trajectories(seed=0):
    """Random images [N, Tmax, 4, 4, 3] uint8 and joints [N, Tmax, 7] (zero padded)."""
    rng = np.random.default_rng(seed)
    n = LENGTHS.size
    images = rng.integers(0, 256, (n, TMAX, 4, 4, 3), dtype=np.uint8)
    joints = rng.normal(size=(n, TMAX, 7)).astype(np.float32)
    valid = np.arange(TMAX)[None] < LENGTHS[:, None]
    images[~valid], joints[~valid] = 0, 0.0
    return images, joints


def test_same_time_steps_maps_normalised_time():
    steps = retrieval.same_time_steps(jnp.int32(3), jnp.int32(7), jnp.asarray(LENGTHS))
    expect = np.round(3 * (LENGTHS - 1) / 6).astype(int)
    np.testing.assert_array_equal(steps, expect)
    # a one-step query episode maps onto step 0
    np.testing.assert_array_equal(
        retrieval.same_time_steps(jnp.int32(0), jnp.int32(1), jnp.asarray(LENGTHS)), 0
    )


@pytest.mark.parametrize("mode", ["nearest", "linear"])
def test_resample_same_length_is_identity_and_ends_match(mode):
    _, joints = _trajectories()
    traj = jnp.asarray(joints[3])
    same = retrieval.resample(traj, jnp.int32(12), TMAX, jnp.int32(12), mode)
    np.testing.assert_array_equal(same, joints[3])
    short = np.asarray(retrieval.resample(traj, jnp.int32(12), 8, jnp.int32(5), mode))
    np.testing.assert_array_equal(short[0], joints[3, 0])
    np.testing.assert_array_equal(short[4], joints[3, 11])
    np.testing.assert_array_equal(short[5:], np.broadcast_to(short[4], (3, 7)))  # padding
    if mode == "linear":  # step 1 of 5 reads position 11 / 4 = 2.75 of the source
        np.testing.assert_allclose(short[1], joints[3, 2] + 0.75 * (joints[3, 3] - joints[3, 2]))


@pytest.mark.parametrize("episode, step", [(0, 0), (1, 4), (2, 6), (3, 11), (3, 5)])
def test_query_from_training_set_returns_that_trajectory_exactly(episode, step):
    images, joints = _trajectories()
    out, index, dist = retrieval.retrieve(
        jnp.asarray(images[episode, step][None]),
        jnp.asarray(images),
        jnp.asarray(LENGTHS),
        {"image": jnp.asarray(images), "joint": jnp.asarray(joints)},
        jnp.asarray([step], jnp.int32),
        jnp.asarray([LENGTHS[episode]], jnp.int32),
        out_steps=TMAX,
        modes=(("image", "nearest"), ("joint", "linear")),
    )
    assert int(index[0]) == episode and float(dist[0]) == 0.0
    n = LENGTHS[episode]
    np.testing.assert_array_equal(out["image"][0, :n], images[episode, :n])
    np.testing.assert_array_equal(out["joint"][0, :n], joints[episode, :n])
    assert out["image"].dtype == jnp.uint8


def test_nearest_is_the_closest_at_the_same_time_and_is_resampled():
    images, joints = _trajectories(1)
    # A query of a 6-step episode at step 2 (time 0.4): trajectory 1 (9 steps) is read at step
    # round(3.2) = 3; make its frame there the closest.
    query = images[1, 3].astype(np.int32) + 1
    out, index, dist = retrieval.retrieve(
        jnp.asarray(np.clip(query, 0, 255).astype(np.uint8)[None]),
        jnp.asarray(images),
        jnp.asarray(LENGTHS),
        {"joint": jnp.asarray(joints)},
        jnp.asarray([2], jnp.int32),
        jnp.asarray([6], jnp.int32),
        out_steps=8,
        modes=(("joint", "nearest"),),
    )
    assert int(index[0]) == 1
    frames = images[np.arange(4), np.round(2 * (LENGTHS - 1) / 5).astype(int)].astype(np.float32)
    d = ((frames - np.clip(query, 0, 255)[None]) ** 2).reshape(4, -1).sum(1)
    assert int(np.argmin(d)) == 1 and float(dist[0]) == pytest.approx(d.min())
    src = np.round(np.arange(6) * 8 / 5).astype(int)  # 6 output steps over 9 source steps
    np.testing.assert_array_equal(out["joint"][0, :6], joints[1, src])


def test_bad_mode():
    with pytest.raises(ValueError, match="resample mode"):
        retrieval.resample(jnp.zeros((3, 2)), jnp.int32(3), 3, jnp.int32(3), "cubic")


def test_nearest_frame_searches_every_valid_step_and_never_padding():
    rng = np.random.default_rng(3)
    features = rng.integers(0, 255, (4, 7, 5, 5, 3)).astype(np.uint8)
    lengths = np.array([7, 3, 5, 6], np.int32)
    e, s, d = retrieval.nearest_frame(features[2, 4], features, lengths)
    assert (int(e), int(s), float(d)) == (2, 4, 0.0)  # a training frame finds itself, any time
    features[1, 5] = 0  # padding of episode 1 (length 3), identical to the query
    e, s, d = retrieval.nearest_frame(np.zeros((5, 5, 3), np.uint8), features, lengths)
    assert (int(e), int(s)) != (1, 5) and int(s) < lengths[int(e)]
    brute = [
        (float(np.sum(np.square(features[i, t].astype(np.float32)))), i, t)
        for i in range(4)
        for t in range(lengths[i])
    ]
    assert (int(e), int(s)) == min(brute)[1:] and float(d) == pytest.approx(min(brute)[0])
