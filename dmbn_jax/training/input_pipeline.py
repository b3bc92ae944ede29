"""The input pipeline: a dataset on disk -> padded trajectories at the model's sizes, checked
against the model, and placed where training reads them.

- `check_dataset` / `validate_dataset`: every model modality is in the dataset with a
  compatible shape and dtype (images may be an integer multiple of the model's size);
- `load_trajectories`: a split as `TrajectoryData` (numpy, stored units, zero padded), images
  block-averaged down by an integer factor when the model's image size is smaller than the
  dataset's (e.g. 128 -> 64 for the quickstart), once, on the host;
- placement (config.data.on_device): the training split is 'replicated' (every device holds
  every episode, so gathers are local), sharded by 'episode' (each device holds N/D episodes;
  XLA turns the gather into a masked local gather plus an all-reduce of the batch, never of the
  dataset), or stays on the 'host' (each process gathers its rows of the batch in numpy).
  `choose_placement` decides, `load_split` loads this process's part, `place_dataset` puts it
  on the devices (sharding.py).

Which dataset to read (a path, the published data, a simulated one) is the entry points'
decision (experiments/datasets.py): training receives a resolved Dataset.
"""

from __future__ import annotations

import math
import os
import pathlib
from collections.abc import Mapping, Sequence

import jax
import numpy as np
from jax.sharding import Mesh

from dmbn_jax.data import Dataset, load_dataset
from dmbn_jax.model.modalities import ModalitySpec
from dmbn_jax.training.config_checks import require
from dmbn_jax.training.sharding import (
    batch_sharding,
    data_devices,
    make_mesh,
    padded_episode_count,
    process_episode_range,
    replicate,
)
from dmbn_jax.training.types import TrajectoryData

# config.data.on_device -> how the training split is held ('replicated' | 'episode' | 'host',
# see the module doc); 'auto' decides from the split's size.
ON_DEVICE_MODES = {"always": "replicated", "sharded": "episode", "never": "host", "auto": None}


def open_dataset(dataset: Dataset | str | os.PathLike) -> Dataset:
    """A loaded Dataset, or the one at a directory (FileNotFoundError naming it if absent)."""
    if isinstance(dataset, Dataset):
        return dataset
    path = pathlib.Path(dataset).expanduser()
    if not path.exists():
        raise FileNotFoundError(f"dataset {path} does not exist")
    return load_dataset(path)


# --- checks against the model ------------------------------------------------------------------


def image_downsample_factor(dataset_shape: tuple[int, ...], model_shape: tuple[int, ...]) -> int:
    """Integer f with dataset (H, W) = f * model (H, W) and equal channels, else ValueError."""
    (dh, dw, dc), (mh, mw, mc) = tuple(dataset_shape), tuple(model_shape)
    require(dc == mc, f"image channels: dataset has {dc}, model expects {mc}")
    ok = dh % mh == 0 and dw % mw == 0 and dh // mh == dw // mw
    require(
        ok,
        f"image size: dataset {dh}x{dw} is not an integer multiple of the model's {mh}x{mw} "
        "(images are block-averaged down by an integer factor only)",
    )
    return dh // mh


def validate_dataset(
    specs: Mapping[str, ModalitySpec],
    dataset_modalities: Mapping[str, Mapping],
    splits: Mapping[str, object] | None = None,
    required_splits: tuple[str, ...] = (),
) -> dict[str, int]:
    """Check the dataset holds every model modality with a compatible shape and dtype.

    dataset_modalities: ``Dataset.modalities`` (name -> {'shape', 'dtype'}).
    Returns name -> image downsample factor (1 for vectors).
    """
    missing = [n for n in specs if n not in dataset_modalities]
    require(
        not missing,
        f"model modalities {missing} are not in the dataset (it has {sorted(dataset_modalities)})",
    )
    factors = {}
    for name, spec in specs.items():
        shape = tuple(int(s) for s in dataset_modalities[name]["shape"])
        dtype = str(dataset_modalities[name]["dtype"])
        if spec.kind == "image":
            require(
                dtype == "uint8", f"modality {name!r}: images must be uint8, dataset has {dtype}"
            )
            require(len(shape) == 3, f"modality {name!r}: dataset shape {shape} is not (H, W, C)")
            factors[name] = image_downsample_factor(shape, spec.shape)
        else:
            require(
                shape == spec.shape,
                f"modality {name!r}: dataset shape {shape} != model shape {spec.shape}",
            )
            factors[name] = 1
    if splits is not None:
        for split in required_splits:
            require(
                split in splits, f"split {split!r} not in the dataset (it has {sorted(splits)})"
            )
    return factors


def check_dataset(
    dataset, specs: Mapping[str, ModalitySpec], splits: Sequence[str]
) -> dict[str, int]:
    """Validate ``dataset`` against the model and require ``splits`` (see `validate_dataset`)."""
    return validate_dataset(specs, dataset.modalities, dataset.splits, tuple(splits))


# --- loading -----------------------------------------------------------------------------------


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
    split (one process's block, see `load_split`); tmax: pad the steps at least to it.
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


# --- placement ---------------------------------------------------------------------------------


def split_nbytes(dataset, split: str, specs: Mapping[str, ModalitySpec]) -> int:
    """Bytes a split's padded training arrays take (model-size images, stored dtypes, t and
    lengths), from the dataset's metadata alone."""
    lengths = np.asarray(dataset.lengths)[np.asarray(dataset.split_indices(split))]
    step = sum(
        math.prod(spec.shape) * np.dtype(dataset.modalities[n]["dtype"]).itemsize
        for n, spec in specs.items()
    )
    return int(lengths.size * lengths.max(initial=0) * (step + 4) + lengths.size * 4)


def device_bytes_limit(mesh: Mesh) -> int | None:
    """Memory of one of this process's devices of ``mesh`` (None on CPU: host memory)."""
    local = [d for d in mesh.devices.flat if d.process_index == jax.process_index()]
    stats = local[0].memory_stats() or {}
    return stats.get("bytes_limit")


def choose_placement(
    on_device: str, nbytes: int, mesh: Mesh, bytes_limit: int | None, fraction: float = 0.5
) -> str:
    """'replicated' | 'episode' | 'host' for config.data.on_device ('auto' | 'always' |
    'sharded' | 'never'). 'auto': replicated if it takes <= fraction of one device's memory
    (always on CPU, where bytes_limit is None), else sharded by episode if a 1/D share fits,
    else host."""
    if on_device not in ON_DEVICE_MODES:
        raise ValueError(
            f"config.data.on_device must be one of {sorted(ON_DEVICE_MODES)}, got {on_device!r}"
        )
    if ON_DEVICE_MODES[on_device] is not None:
        return ON_DEVICE_MODES[on_device]
    if bytes_limit is None or nbytes <= fraction * bytes_limit:
        return "replicated"
    d = data_devices(mesh)
    if d > 1 and math.ceil(nbytes / d) <= fraction * bytes_limit:
        return "episode"
    return "host"


def fits_on_device(data: TrajectoryData, on_device: str = "auto", fraction: float = 0.5) -> bool:
    """Whether loaded ``data`` goes on this process's first device (single-device trainers such
    as the MVAE baseline), per config.data.on_device / device_fraction."""
    size = sum(np.asarray(a).nbytes for a in jax.tree.leaves(data))
    mesh = make_mesh(devices=jax.devices()[:1])
    return choose_placement(on_device, size, mesh, device_bytes_limit(mesh), fraction) != "host"


def load_split(
    dataset, split: str, specs: Mapping[str, ModalitySpec], mesh: Mesh, placement: str
) -> tuple[TrajectoryData, np.ndarray]:
    """This process's episodes of a split (numpy, for `place_dataset` or host gathering) and the
    lengths [N] of the whole split. 'episode' loads only the block of `process_episode_range`,
    padded to the split's longest episode; the others load the whole split."""
    ids = np.asarray(dataset.split_indices(split))
    lengths = np.asarray(dataset.lengths)[ids].astype(np.int32)
    if placement != "episode":
        data, _ = load_trajectories(dataset, split, specs)
        return data, lengths
    start, stop = process_episode_range(ids.size, mesh, placement)
    stop, tmax = min(stop, ids.size), int(lengths.max())
    if start >= stop:  # this process holds padding only
        validate_dataset(specs, dataset.modalities)
        arrays = {
            n: np.zeros((0, tmax, *s.shape), dataset.modalities[n]["dtype"])
            for n, s in specs.items()
        }
        return TrajectoryData(arrays, np.zeros((0, tmax), np.float32), lengths[:0]), lengths
    data, _ = load_trajectories(dataset, split, specs, episodes=slice(start, stop), tmax=tmax)
    return data, lengths


def _pad_rows(x: np.ndarray, rows: int) -> np.ndarray:
    if x.shape[0] >= rows:
        return x
    return np.concatenate([x, np.zeros((rows - x.shape[0], *x.shape[1:]), x.dtype)])


def place_dataset(
    local: TrajectoryData, lengths: np.ndarray, mesh: Mesh, placement: str
) -> TrajectoryData:
    """Global device arrays of the training split.

    local: this process's episodes (numpy; all N for 'replicated', the block of
    `process_episode_range` for 'episode', padded rows allowed to be missing); lengths: [N] of
    the whole split (replicated: the sampler draws from all N). 'episode' pads arrays and t to a
    multiple of the devices with zero rows the sampler never draws.
    """
    lengths = np.asarray(lengths, np.int32)
    n = int(lengths.shape[0])
    if placement == "replicated":
        return replicate(TrajectoryData(arrays=local.arrays, t=local.t, lengths=lengths), mesh)
    if placement != "episode":
        raise ValueError(f"place_dataset: placement must be 'replicated' or 'episode': {placement}")
    start, stop = process_episode_range(n, mesh, placement)
    sharding, total = batch_sharding(mesh), padded_episode_count(n, mesh)

    def put(x: np.ndarray) -> jax.Array:
        x = _pad_rows(np.asarray(x), stop - start)
        return jax.make_array_from_process_local_data(sharding, x, (total, *x.shape[1:]))

    return TrajectoryData(
        arrays={k: put(v) for k, v in local.arrays.items()},
        t=put(local.t),
        lengths=replicate(lengths, mesh),
    )
