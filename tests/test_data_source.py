"""config.data.source: 'simulate' collects with our world; 'auto' falls back to it."""

import ml_collections
import pytest

from dmbn_jax.training import data_source


def _data_config(source: str, reference_src: str = "") -> ml_collections.ConfigDict:
    return ml_collections.ConfigDict(
        {
            "source": source,
            "reference_src": reference_src,
            "simulate_episodes": 4,
            "simulate_image_size": 64,
            "simulate_seed": 0,
        }
    )


def test_simulate_collects_once_and_reuses(tmp_path):
    ds = data_source.resolve_dataset(_data_config("simulate"), tmp_path)
    assert ds.num_episodes == 4
    assert ds.modalities["image"]["shape"] == [64, 64, 3]
    assert sorted(set(ds.actions)) == ["grasp", "push"]
    again = data_source.resolve_dataset(_data_config("simulate"), tmp_path)
    assert again.path == ds.path


def test_auto_uses_simulation_when_reference_is_missing(tmp_path, monkeypatch):
    monkeypatch.setattr(data_source, "REFERENCE_CANDIDATES", (tmp_path / "nowhere",))
    ds = data_source.resolve_dataset(_data_config("auto"), tmp_path / "run")
    assert (tmp_path / "run" / data_source.SIMULATED_DIR).is_dir()
    assert ds.num_episodes == 4


def test_missing_dataset_path_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        data_source.resolve_dataset(_data_config(str(tmp_path / "missing")), tmp_path)
