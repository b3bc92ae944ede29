"""Metrics, t-SNE wrappers, result tables and small experiment helpers, against hand values."""

from __future__ import annotations

import numpy as np
import pytest

from dmbn_jax.analysis import metrics
from dmbn_jax.analysis.results import ResultsDir, csv_text, markdown_table, read_csv
from dmbn_jax.analysis.tsne import effective_perplexity, tsne_2d, tsne_groups

# ----------------------------------------------------------------------------- per-step errors


def test_image_errors_hand_values():
    true = np.array([[[[255], [0]]]], np.uint8)  # one step, 1 x 2 pixels, 1 channel
    pred = np.array([[[[0.5], [0.25]]]], np.float32)
    # squared errors 0.25 and 0.0625 -> 0.15625; absolute 0.5, 0.25 -> 0.375 * 255 = 95.625
    np.testing.assert_allclose(metrics.image_mse(pred, true), [0.15625])
    np.testing.assert_allclose(metrics.image_mae_255(pred, true), [95.625])
    # float truth in [0, 1] is taken as is
    np.testing.assert_allclose(metrics.image_mse(pred, true.astype(np.float32) / 255), [0.15625])
    with pytest.raises(ValueError, match="differ in shape"):
        metrics.image_mse(pred[..., :1, :], true)
    with pytest.raises(ValueError, match="uint8 or float"):
        metrics.image_mse(pred, true.astype(np.int32))


def test_vector_errors_hand_values():
    pred = np.array([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]])
    true = np.array([[1.0, 0.0, 0.0], [1.0, -1.0, 1.0]])
    np.testing.assert_allclose(metrics.vector_mse(pred, true), [13 / 3, 1.0])
    np.testing.assert_allclose(metrics.vector_mae(pred, true), [5 / 3, 1.0])
    errs = metrics.step_errors("vector", pred, true, 1)
    assert sorted(errs) == ["mae", "mse"]
    assert sorted(metrics.step_errors("image", np.zeros((2, 1, 1, 3)), np.zeros((2, 1, 1, 3)), 3))
    with pytest.raises(ValueError, match="unknown modality kind"):
        metrics.step_errors("audio", pred, true, 1)


def test_episode_means_and_spread():
    err = np.array([[1.0, 2.0, 100.0], [3.0, 5.0, 7.0]])
    mask = np.array([[True, True, False], [True, True, True]])
    np.testing.assert_allclose(metrics.episode_means(err, mask), [1.5, 5.0])
    with pytest.raises(ValueError, match="no valid step"):
        metrics.episode_means(err, np.zeros_like(mask))
    assert metrics.mean_and_spread([1.0, 2.0, 3.0]) == (2.0, 1.0)
    assert metrics.mean_and_spread([4.0]) == (4.0, 0.0)
    with pytest.raises(ValueError):
        metrics.mean_and_spread([])


def test_error_by_offset_hand_values():
    err = np.array([[1.0, 2.0, 3.0, 4.0, 0.0], [10.0, 20.0, 0.0, 0.0, 0.0]])
    mask = np.array([[1, 1, 1, 1, 0], [1, 1, 0, 0, 0]], bool)
    cond = np.array([1, 0])
    both = metrics.error_by_offset(err, mask, cond)
    # ep0: |t-1| = 1,0,1,2 -> errors 1,2,3,4; ep1: |t-0| = 0,1 -> 10,20
    np.testing.assert_array_equal(both["offset"], [0, 1, 2])
    np.testing.assert_array_equal(both["count"], [2, 3, 1])
    np.testing.assert_allclose(both["mean"], [(2 + 10) / 2, (1 + 3 + 20) / 3, 4])
    np.testing.assert_allclose(both["std"][0], 4.0)
    np.testing.assert_allclose(both["sem"][0], 4.0 / np.sqrt(2))
    fwd = metrics.error_by_offset(err, mask, cond, "forward")
    np.testing.assert_array_equal(fwd["offset"], [0, 1, 2])
    np.testing.assert_allclose(fwd["mean"], [6.0, 11.5, 4.0])
    bwd = metrics.error_by_offset(err, mask, cond, "backward")
    np.testing.assert_array_equal(bwd["offset"], [0, 1])
    np.testing.assert_allclose(bwd["mean"], [6.0, 1.0])
    with pytest.raises(ValueError, match="direction"):
        metrics.error_by_offset(err, mask, cond, "sideways")
    with pytest.raises(ValueError, match="inside their episodes"):
        metrics.error_by_offset(err, mask, np.array([1, 2]))


# ----------------------------------------------------------------------------- latent space


def test_pairwise_distances_against_brute_force():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(7, 4)), rng.normal(size=(5, 4))
    brute = np.linalg.norm(a[:, None] - b[None], axis=-1)
    np.testing.assert_allclose(metrics.pairwise_distances(a, b, chunk=3), brute, atol=1e-12)


def test_blending_ratio_hand_values():
    za = np.array([[0.0, 0.0], [2.0, 0.0]])
    zb = np.array([[1.0, 0.0], [3.0, 0.0]])
    # same state: |0-1| = |2-3| = 1; different states: |0-3| = 3, |2-1| = 1 -> mean 2
    assert metrics.blending_distances(za, zb) == (1.0, 2.0)
    assert metrics.blending_ratio(za, zb) == 0.5
    assert metrics.blending_ratio(za, za) == 0.0  # identical encodings: perfectly blended
    # two separate clusters (one per modality): about 1
    rng = np.random.default_rng(1)
    states = rng.normal(size=(200, 8))
    sep = metrics.blending_ratio(states * 0.01, states * 0.01 + 100.0)
    assert 0.99 < sep <= 1.0
    # subsampling keeps the value for a structure that does not depend on the subset
    assert metrics.blending_ratio(states, states + 0.0, max_states=50) == 0.0
    with pytest.raises(ValueError, match="at least 2"):
        metrics.blending_ratio(za[:1], zb[:1])
    with pytest.raises(ValueError, match="identical"):
        metrics.blending_ratio(np.zeros((3, 2)), np.zeros((3, 2)))


def test_knn_label_agreement():
    z = np.array([[0.0], [0.1], [10.0], [10.1]])
    assert metrics.knn_label_agreement(z, ["a", "a", "b", "b"]) == 1.0
    assert metrics.knn_label_agreement(z, ["a", "b", "a", "b"]) == 0.0
    # excluding each point's own group: the nearest other-group point is across the gap
    groups = np.array([0, 0, 1, 1])
    assert metrics.knn_label_agreement(z, ["a", "a", "b", "b"], 1, groups) == 0.0
    assert metrics.knn_label_agreement(z, ["a", "a", "a", "a"], 2, groups) == 1.0
    with pytest.raises(ValueError, match="k must be"):
        metrics.knn_label_agreement(z, ["a"] * 4, 3, groups)


# ----------------------------------------------------------------------------- t-SNE


def test_tsne_is_seeded_and_shaped():
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.normal(size=(20, 5)), rng.normal(size=(20, 5)) + 20.0])
    a = tsne_2d(x, seed=3, perplexity=5.0, max_iter=250)
    b = tsne_2d(x, seed=3, perplexity=5.0, max_iter=250)
    assert a.shape == (40, 2) and a.dtype == np.float32
    np.testing.assert_array_equal(a, b)
    # the two well-separated clusters stay apart in the map: every point's nearest neighbour
    # there is from its own cluster
    assert metrics.knn_label_agreement(a, np.repeat([0, 1], 20)) == 1.0
    groups = tsne_groups({"u": x[:20], "v": x[20:]}, seed=3, perplexity=5.0, max_iter=250)
    assert groups["u"].shape == (20, 2) and groups["v"].shape == (20, 2)
    assert effective_perplexity(10, 30.0) == 3.0
    with pytest.raises(ValueError, match="at least 2"):
        tsne_2d(x[:1])
    with pytest.raises(ValueError, match="NaN"):
        tsne_2d(np.full((5, 2), np.nan))


# ----------------------------------------------------------------------------- tables, outputs


def test_tables_and_results_dir(tmp_path):
    rows = [{"a": 1, "b": 0.123456789, "c": "x"}, {"a": 2, "b": float("nan"), "c": "y"}]
    md = markdown_table(rows)
    assert md.splitlines()[0] == "| a | b | c |"
    assert "| 1 | 0.1235 | x |" in md and "| 2 | nan | y |" in md
    (tmp_path / "t.csv").write_text(csv_text(rows))
    back = read_csv(tmp_path / "t.csv")
    assert float(back[0]["b"]) == 0.123456789 and back[1]["c"] == "y"

    with ResultsDir(tmp_path, "exp") as out:
        out.write_table("table", rows)
    final = tmp_path / "results" / "exp"
    assert sorted(p.name for p in final.iterdir()) == ["table.csv", "table.md"]
    with pytest.raises(FileExistsError, match="--overwrite"):
        ResultsDir(tmp_path, "exp")
    # a failing run leaves the old results untouched and no staging folder behind
    with pytest.raises(RuntimeError), ResultsDir(tmp_path, "exp", overwrite=True) as out:
        out.write_text("new.txt", "new")
        raise RuntimeError("boom")
    assert sorted(p.name for p in final.iterdir()) == ["table.csv", "table.md"]
    assert [p.name for p in (tmp_path / "results").iterdir()] == ["exp"]
    with ResultsDir(tmp_path, "exp", overwrite=True) as out:
        out.write_text("new.txt", "new")
    assert [p.name for p in final.iterdir()] == ["new.txt"]


# ----------------------------------------------------------------------------- experiment helpers


def test_frame_and_snapshot_steps():
    from dmbn_jax.analysis.horizon import summary_steps
    from dmbn_jax.analysis.latent import PAPER_STEPS, snapshot_steps
    from dmbn_jax.figures.plots import frame_steps

    assert frame_steps(10, 4) == [0, 3, 6, 9]
    assert frame_steps(3, 8) == [0, 1, 2]
    assert frame_steps(10, 3, always=(2,)) == [0, 2, 4, 9]  # quickstart: + the observed step
    assert snapshot_steps(150_000) == list(PAPER_STEPS)
    assert snapshot_steps(300_000) == [0, 14_000, 50_000, 150_000, 300_000]
    assert snapshot_steps(6) == [0, 1, 3, 6]  # 7k/150k * 6 rounds to 0: merged with 0
    assert snapshot_steps(6, (5, 0, 5)) == [0, 5]
    assert summary_steps(25) == [1, 2, 5, 10, 20]
    assert summary_steps(1) == [1]


def test_subset_order_is_balanced_nested_and_seeded():
    from dmbn_jax.analysis.missing_modality import subset_order

    actions = ["push"] * 6 + ["grasp"] * 4
    order = subset_order(actions, seed=0)
    assert sorted(order.tolist()) == list(range(10))
    for n in range(1, 9):  # every prefix is as balanced as the counts allow
        prefix = [actions[i] for i in order[:n]]
        assert abs(prefix.count("push") - prefix.count("grasp")) <= 1
    np.testing.assert_array_equal(order, subset_order(actions, seed=0))
    assert not np.array_equal(order, subset_order(actions, seed=1))
