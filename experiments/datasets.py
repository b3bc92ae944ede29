"""Which dataset a run trains on: ``config.data.source`` resolved to a Dataset, for the commands.

``config.data.source``:
- a path to an existing dataset (written with DatasetWriter), or
- 'reference': the published DMBN data, imported once into ``<workdir>/data`` and reused;
- 'simulate': a small dataset collected with our MuJoCo world (envs.collect) into
  ``<workdir>/sim`` once (``config.data.simulate_episodes`` at ``simulate_image_size``);
- 'auto': 'reference' when the published data is found, else 'simulate' (fresh machines).

The published data's raw folder (`dmbn_jax.data.reference_paths.find_reference_src`) is
``config.data.reference_src``, else the environment variable ``DMBN_REFERENCE_DATA``, else
``../shared/reference_data/data2020`` relative to the repository. In a multi-process run
process 0 imports or simulates first and the others then load what it wrote. Training itself
(dmbn_jax/training) only ever receives the resolved Dataset.
"""

import os
import pathlib

import jax
import ml_collections

from dmbn_jax.data import Dataset, load_dataset
from dmbn_jax.data.reader import recorded_dataset
from dmbn_jax.data.reference_import import import_reference
from dmbn_jax.data.reference_paths import find_reference_src, reference_found
from dmbn_jax.training import checkpoint as ckpt_lib
from dmbn_jax.training import sharding
from experiments import entry

IMPORTED_DIR = "data"
SIMULATED_DIR = "sim"
SOURCES = ("auto", "reference", "simulate")


def import_reference_once(src: str | os.PathLike, out: pathlib.Path) -> Dataset:
    """The published data imported at ``out``: loaded if a (complete: imports are atomic)
    import is already there, else imported from ``src`` ('' = the default locations)."""
    if out.exists():
        return load_dataset(out)
    return import_reference(find_reference_src(src), out)


def simulate_once(data_config: ml_collections.ConfigDict, out: pathlib.Path) -> Dataset:
    """Collect a small simulated push/grasp dataset into ``out`` unless it is already there."""
    collect = entry.import_simulator()  # only when a dataset is simulated (mujoco, MJX, GL)
    if (out / collect.DATASET_DIR).exists():
        return load_dataset(out / collect.DATASET_DIR)
    collect.collect_dataset(simulate_config(data_config), out)
    return load_dataset(out / collect.DATASET_DIR)


def simulate_config(data_config: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
    """The collection config (experiments/configs/collect.py) of a 'simulate' source."""
    # lazy: the collect config reads the scene's types (envs, mujoco); only a simulated source
    from experiments.configs import collect as collect_config

    config = collect_config.get_config()
    config.num_episodes = int(data_config.get("simulate_episodes", 40))
    config.image_size = int(data_config.get("simulate_image_size", 64))
    config.seed = int(data_config.get("simulate_seed", 0))
    return config


def source_kind(data_config: ml_collections.ConfigDict) -> str:
    """'reference' | 'simulate' | 'path': what ``data_config.source`` asks for ('auto' decided)."""
    source = str(data_config.source)
    if source == "auto":
        return "reference" if reference_found(data_config.get("reference_src", "")) else "simulate"
    return source if source in SOURCES else "path"


def _resolve_here(data_config: ml_collections.ConfigDict, workdir: pathlib.Path) -> Dataset:
    kind = source_kind(data_config)
    if kind == "simulate":
        return simulate_once(data_config, workdir / SIMULATED_DIR)
    if kind == "reference":
        return import_reference_once(data_config.get("reference_src", ""), workdir / IMPORTED_DIR)
    path = pathlib.Path(str(data_config.source)).expanduser()
    if not path.exists():
        raise FileNotFoundError(f"dataset {path} (config.data.source) does not exist")
    return load_dataset(path)


def run_dataset(workdir: str | os.PathLike) -> Dataset:
    """The dataset a training run trained on: the one its dataset.json records, else (a run of
    a version without it) its config's ``data.source`` resolved again."""
    if recorded_dataset(workdir) is not None:
        return load_dataset(workdir)
    return resolve_dataset(ckpt_lib.load_config(workdir).data, workdir)


def resolve_dataset(data_config: ml_collections.ConfigDict, workdir: str | os.PathLike) -> Dataset:
    """The Dataset that ``data_config.source`` names (importing or simulating it into
    ``workdir`` if asked; process 0 first when several processes run)."""
    workdir = pathlib.Path(workdir)
    if source_kind(data_config) == "path" or jax.process_count() == 1:
        return _resolve_here(data_config, workdir)
    main = sharding.is_main_process()
    dataset = _resolve_here(data_config, workdir) if main else None
    sharding.sync("dataset_written")
    return dataset if main else _resolve_here(data_config, workdir)
