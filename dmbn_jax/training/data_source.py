"""Resolve ``config.data`` to a dataset and load splits as padded trajectories.

``config.data.source``:
- a path to an existing dataset (written with DatasetWriter), or
- 'reference': the published DMBN data, imported once into ``<workdir>/data`` and reused.
- 'simulate': a small dataset collected with our MuJoCo world (envs.collect) into
  ``<workdir>/sim`` once (``config.data.simulate_episodes`` at ``simulate_image_size``).
- 'auto': 'reference' when the published data is found, else 'simulate' (fresh machines).
  Its raw folder is ``config.data.reference_src`` or, when empty, the first that exists of
  ``<repo>/../shared/reference_data/data2020``, ``<repo>/shared/reference_data/data2020`` and
  ``/work/shared/reference_data/data2020``.

Images are block-averaged down by an integer factor when the model's image size is smaller
than the dataset's (e.g. 128 -> 64 for the quickstart), once, on the host.
"""

from __future__ import annotations

import os
import pathlib
from collections.abc import Mapping, Sequence

import ml_collections
import numpy as np

from dmbn_jax.data import load_dataset
from dmbn_jax.model.modalities import ModalitySpec
from dmbn_jax.training.evaluate import eval_conditioning_steps
from dmbn_jax.training.sampler import TrajectoryData
from dmbn_jax.training.validation import validate_dataset

REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]
REFERENCE_CANDIDATES = (
    REPO_ROOT.parent / "shared" / "reference_data" / "data2020",
    REPO_ROOT / "shared" / "reference_data" / "data2020",  # a checkout holding shared/
    pathlib.Path("/work/shared/reference_data/data2020"),
)
IMPORTED_DIR = "data"
SIMULATED_DIR = "sim"


def find_reference_src(src: str | os.PathLike = "") -> pathlib.Path:
    """The published data folder (``src`` if given, else the first default that exists)."""
    if src:
        path = pathlib.Path(src).expanduser()
        if not path.is_dir():
            raise FileNotFoundError(f"reference data folder {path} does not exist")
        return path
    for path in REFERENCE_CANDIDATES:
        if path.is_dir():
            return path
    tried = ", ".join(str(p) for p in REFERENCE_CANDIDATES)
    raise FileNotFoundError(
        f"no dataset given and the published DMBN data was not found (tried {tried}). "
        "Pass --config.data.source=<dataset dir> or --config.data.reference_src=<data2020 dir>."
    )


def import_reference_once(src: str | os.PathLike, out: pathlib.Path):
    """The published data imported at ``out``: loaded if a (complete: imports are atomic)
    import is already there, else imported from ``src`` ('' = the default locations)."""
    if out.exists():
        return load_dataset(out)
    from dmbn_jax.data.reference_import import import_reference

    return import_reference(find_reference_src(src), out)


def simulate_once(data_config: ml_collections.ConfigDict, out: pathlib.Path):
    """Collect a small simulated push/grasp dataset into ``out`` unless it is already there."""
    from envs.collect import DATASET_DIR, collect_dataset
    from experiments.configs import collect as collect_config

    if (out / DATASET_DIR).exists():
        return load_dataset(out / DATASET_DIR)
    config = collect_config.get_config()
    config.num_episodes = int(data_config.get("simulate_episodes", 40))
    config.image_size = int(data_config.get("simulate_image_size", 64))
    config.seed = int(data_config.get("simulate_seed", 0))
    collect_dataset(config, out)
    return load_dataset(out / DATASET_DIR)


def _reference_found(src: str) -> bool:
    try:
        find_reference_src(src)
    except FileNotFoundError:
        return False
    return True


def resolve_dataset(data_config: ml_collections.ConfigDict, workdir: str | os.PathLike):
    """The Dataset that ``data_config.source`` names (importing or simulating it if asked)."""
    source = str(data_config.source)
    if source == "auto":
        source = (
            "reference" if _reference_found(data_config.get("reference_src", "")) else "simulate"
        )
    if source == "simulate":
        return simulate_once(data_config, pathlib.Path(workdir) / SIMULATED_DIR)
    if source == "reference":
        out = pathlib.Path(workdir) / IMPORTED_DIR
        return import_reference_once(data_config.get("reference_src", ""), out)
    path = pathlib.Path(source).expanduser()
    if not path.exists():
        raise FileNotFoundError(f"dataset {path} (config.data.source) does not exist")
    return load_dataset(path)


def check_dataset(
    dataset, specs: Mapping[str, ModalitySpec], splits: Sequence[str]
) -> dict[str, int]:
    """Validate the dataset against the model (see validation.validate_dataset)."""
    return validate_dataset(specs, dataset.modalities, dataset.splits, tuple(splits))


def downsample_images(images: np.ndarray, factor: int) -> np.ndarray:
    """Block mean over factor x factor pixels. uint8 [..., H, W, C] -> uint8 [..., H/f, W/f, C]."""
    if factor == 1:
        return images
    *lead, h, w, c = images.shape
    if h % factor or w % factor:
        raise ValueError(f"image size {h}x{w} is not divisible by {factor}")
    out = np.empty((*lead, h // factor, w // factor, c), np.uint8)
    flat_in = images.reshape(-1, h, w, c)
    flat_out = out.reshape(-1, h // factor, w // factor, c)
    for i in range(0, flat_in.shape[0], 256):  # bounded float32 temporaries
        block = flat_in[i : i + 256].astype(np.float32)
        block = block.reshape(-1, h // factor, factor, w // factor, factor, c).mean(axis=(2, 4))
        flat_out[i : i + 256] = np.round(block).astype(np.uint8)
    return out


def pad_steps(x: np.ndarray, tmax: int) -> np.ndarray:
    """Zero-pad axis 1 (time) of [N, T, ...] up to tmax (no-op if T >= tmax)."""
    if x.shape[1] >= tmax:
        return x
    pad = np.zeros((x.shape[0], tmax - x.shape[1], *x.shape[2:]), x.dtype)
    return np.concatenate([x, pad], axis=1)


def load_trajectories(
    dataset,
    split: str,
    specs: Mapping[str, ModalitySpec],
    extras: Sequence[str] = (),
    max_episodes: int = 0,
    episodes: slice | None = None,
    tmax: int = 0,
) -> tuple[TrajectoryData, dict[str, np.ndarray]]:
    """Padded trajectories of one split, in stored units, images resized to the model's size.

    Returns (TrajectoryData with the model's modalities, extras present in the dataset
    name -> [N, Tmax, ...], e.g. 'object_pos' for the conditioning rule). max_episodes > 0
    keeps the first that many episodes of the split; episodes: only these positions of the
    split (one process's block, see parallel.load_split); tmax: pad the steps at least to it.
    """
    factors = validate_dataset(specs, dataset.modalities)
    indices = np.asarray(dataset.split_indices(split))
    if max_episodes > 0:
        indices = indices[:max_episodes]
    if episodes is not None:
        indices = indices[episodes]
    if indices.size == 0:
        raise ValueError(f"split {split!r} of {dataset.path} has no episodes")
    extra_names = [e for e in extras if e in dataset.modalities and e not in specs]
    padded = dataset.padded(indices=indices, names=[*specs, *extra_names])
    arrays = {n: pad_steps(downsample_images(padded.arrays[n], factors[n]), tmax) for n in specs}
    data = TrajectoryData(
        arrays=arrays,
        t=pad_steps(np.asarray(padded.t, np.float32), tmax),
        lengths=padded.lengths.astype(np.int32),
    )
    return data, {e: pad_steps(padded.arrays[e], tmax) for e in extra_names}


def load_eval_split(
    dataset,
    split: str,
    specs: Mapping[str, ModalitySpec],
    eval_config: ml_collections.ConfigDict,
    max_episodes: int = 0,
) -> tuple[TrajectoryData, np.ndarray]:
    """Trajectories of `split` and their conditioning steps [N] (rule from `eval_config`)."""
    data, extras = load_trajectories(
        dataset, split, specs, extras=("object_pos",), max_episodes=max_episodes
    )
    return data, eval_conditioning_steps(eval_config, data, extras)
