"""Figures: one joint naming with units, axis labels and a legend entry for the band, colours
from the colour-blind-safe palette; the quickstart figure, its frame strip and TensorBoard
images."""

from __future__ import annotations

import matplotlib.colors as mcolors
import numpy as np
import pytest
from matplotlib.figure import Figure

from dmbn_jax.figures import plots as figures
from dmbn_jax.figures import quickstart as qf


def _line_colors(fig: Figure) -> set[str]:
    return {mcolors.to_hex(line.get_color()) for ax in fig.axes for line in ax.get_lines()}


def _legend_texts(fig: Figure) -> list[str]:
    legends = list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend()]
    return [t.get_text() for legend in legends for t in legend.get_texts()]


PALETTE = {mcolors.to_hex(c) for c in figures.PALETTE.values()}


def test_joint_labels_have_units_and_one_naming():
    labels = figures.vector_labels("joint", 7)
    assert labels == list(figures.JOINT_LABELS)
    assert all(label.endswith("(rad)") for label in labels[:6])
    assert labels[6].startswith("hand opening")
    assert figures.vector_labels("object_pos", 3) == [
        "object_pos[0]",
        "object_pos[1]",
        "object_pos[2]",
    ]
    assert "rad\u00b2" in figures.error_label("joint", "mse", "vector")
    assert "rad\u00b2" not in figures.error_label("joint", "mae", "vector")


def test_model_and_action_colours_come_from_the_palette():
    for colours in (figures.MODEL_COLORS, figures.ACTION_COLORS, figures.MODALITY_COLORS):
        assert {mcolors.to_hex(c) for c in colours.values()} <= PALETTE
    assert len(set(figures.MODEL_COLORS.values())) == len(figures.MODEL_COLORS)
    assert figures.ACTION_COLORS["push"] != figures.ACTION_COLORS["grasp"]


def test_band_figures_say_what_the_band_is():
    x = np.array([2, 4, 8])
    curves = {("image", "DMBN"): (x, np.ones(3), 0.1 * np.ones(3))}
    fig = figures.missing_modality_figure([("image", "image", "image")], curves)
    assert "\u00b11\u03c3 over seeds" in _legend_texts(fig)
    assert fig.axes[0].get_xlabel() and fig.axes[0].get_ylabel()
    horizon = {("joint", "MVAE"): {"offset": x, "mean": np.ones(3), "sem": np.ones(3)}}
    fig = figures.horizon_figure(horizon, [("joint", "vector")])
    assert "\u00b11 standard error" in _legend_texts(fig)
    assert _line_colors(fig) <= PALETTE


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    """A randomly initialised tiny DMBN, its config and a 16 px learnable dataset."""
    from learnable_data import write_learnable_dataset

    from dmbn_jax.data import load_dataset
    from dmbn_jax.model import DMBNConfig
    from dmbn_jax.training.dmbn.trainer import model_programs
    from experiments.configs.tiny import tiny_train_config

    path = write_learnable_dataset(
        tmp_path_factory.mktemp("fig") / "data", num_episodes=4, image_size=16, lengths=(8, 10)
    )
    config = tiny_train_config(path)
    params = model_programs(DMBNConfig.from_config(config.model)).init(0)["params"]
    return params, config, load_dataset(path)


def test_quickstart_figure_labels_legend_colours_and_strip(tiny_model, tmp_path):
    params, config, dataset = tiny_model
    images = qf.quickstart_images(params, config, dataset, step=10)
    assert images["quickstart"].dtype == np.uint8 and images["quickstart"].shape[2] == 3
    strip = images["frames"]
    frames = len(figures.frame_steps(9, 7, always=(0,)))  # at most 8 frames of a <= 10-step episode
    assert strip.dtype == np.uint8 and strip.shape[0] == 2 * 128 + qf.STRIP_GAP
    assert (strip.shape[1] + qf.STRIP_GAP) % (128 + qf.STRIP_GAP) == 0 and frames >= 1

    data, episode, cond, split = qf._figure_episode(config, dataset, None, None)
    fig, _ = qf.quickstart_figure(params, config, data, episode, cond)
    curve_axes = [ax for ax in fig.axes if ax.get_lines()]
    assert [ax.get_title() for ax in curve_axes] == list(figures.JOINT_LABELS)
    assert all(ax.get_xlabel() for ax in curve_axes[-4:])  # the bottom row names the time axis
    assert set(_legend_texts(fig)) == {
        "true",
        "predicted mean",
        figures.BAND_LABEL,
        "observed image",
    }
    assert _line_colors(fig) <= PALETTE

    out = qf.write_quickstart_figure(tmp_path, dataset, params=params, config=config)
    assert out == tmp_path / qf.FIGURE_NAME and out.stat().st_size > 0
    with pytest.raises(FileExistsError):
        qf.write_quickstart_figure(tmp_path, dataset, params=params, config=config)
    assert sorted(p.name for p in tmp_path.iterdir()) == [qf.FIGURE_NAME]  # no temp file left


def test_frame_strip_puts_prediction_above_truth():
    true = np.zeros((3, 2, 2, 3), np.uint8)
    pred = np.ones((3, 2, 2, 3), np.float32)
    strip = qf.frame_strip(true, pred, [0, 2], scale=2)
    assert strip.shape == (2 * 4 + qf.STRIP_GAP, 2 * (4 + qf.STRIP_GAP) - qf.STRIP_GAP, 3)
    assert (strip[:4, :4] == 255).all() and (strip[4 + qf.STRIP_GAP :, :4] == 0).all()
