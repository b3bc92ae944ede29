"""experiments/datasets.py: config.data.source resolved for the commands. 'simulate' collects
with our world, 'auto' falls back to it, and the published data is found through
config.data.reference_src, else $DMBN_REFERENCE_DATA, else ../shared beside the repository."""

import pathlib

import ml_collections
import pytest

from dmbn_jax.data import reference_paths
from experiments import datasets

REPO = pathlib.Path(__file__).resolve().parents[1]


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


@pytest.fixture
def no_reference(tmp_path, monkeypatch):
    """No published data anywhere: no env var, the default location points nowhere."""
    monkeypatch.delenv(reference_paths.REFERENCE_ENV, raising=False)
    monkeypatch.setattr(reference_paths, "DEFAULT_REFERENCE", tmp_path / "nowhere")


def test_simulate_collects_once_and_reuses(tmp_path):
    ds = datasets.resolve_dataset(_data_config("simulate"), tmp_path)
    assert ds.num_episodes == 4
    assert ds.modalities["image"]["shape"] == [64, 64, 3]
    assert sorted(set(ds.actions)) == ["grasp", "push"]
    again = datasets.resolve_dataset(_data_config("simulate"), tmp_path)
    assert again.path == ds.path


def test_auto_uses_simulation_when_reference_is_missing(tmp_path, no_reference):
    ds = datasets.resolve_dataset(_data_config("auto"), tmp_path / "run")
    assert (tmp_path / "run" / datasets.SIMULATED_DIR).is_dir()
    assert ds.num_episodes == 4


def test_missing_dataset_path_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        datasets.resolve_dataset(_data_config(str(tmp_path / "missing")), tmp_path)


def test_default_reference_is_relative_to_the_repository():
    expected = REPO.parent / "shared" / "reference_data" / "data2020"
    assert expected == reference_paths.DEFAULT_REFERENCE


def test_reference_lookup_order(tmp_path, monkeypatch, no_reference):
    given, env = tmp_path / "given", tmp_path / "env"
    given.mkdir()
    env.mkdir()
    with pytest.raises(FileNotFoundError, match="published DMBN data was not found"):
        reference_paths.find_reference_src("")
    monkeypatch.setattr(reference_paths, "DEFAULT_REFERENCE", tmp_path)
    assert reference_paths.find_reference_src("") == tmp_path
    monkeypatch.setenv(reference_paths.REFERENCE_ENV, str(env))
    assert reference_paths.find_reference_src("") == env
    assert reference_paths.find_reference_src(str(given)) == given
    monkeypatch.setenv(reference_paths.REFERENCE_ENV, str(tmp_path / "gone"))
    with pytest.raises(FileNotFoundError, match=r"gone \(\$DMBN_REFERENCE_DATA\) does not exist"):
        reference_paths.find_reference_src("")
    with pytest.raises(FileNotFoundError, match=r"nowhere \(config.data.reference_src\)"):
        reference_paths.find_reference_src(str(tmp_path / "nowhere"))
