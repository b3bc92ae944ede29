"""Data parallelism over a device mesh, and multi-process (multi-host) runs.

One code path serves one device and many:

- a Mesh over all devices of all processes, axes ('seed', 'data'); training uses a 'seed' axis
  of size 1, the seed study (seed_study.py) may spread seeds over it;
- the training state is replicated; the batch is sharded along 'data' on its leading axis;
- the dataset is 'replicated' (every device holds every episode, so gathers are local),
  sharded by 'episode' (each device holds N/D episodes; XLA turns the gather into a masked local
  gather plus an all-reduce of the batch, never of the dataset), or stays on the 'host' (each
  process gathers its rows of the batch in numpy).

The global batch (config.train.batch_size) does not depend on the device count, and it is drawn
from the step's key before it is split over devices (threefry is partitionable: the same numbers
for any sharding), so D devices train the same model as one, up to float summation order.

Multi-process: `initialize_distributed` must run before any other JAX call. It reads its
arguments, else the env vars JAX_COORDINATOR_ADDRESS / JAX_NUM_PROCESSES / JAX_PROCESS_ID, else
detects an `srun` (SLURM) or `mpirun` (Open MPI) launch of several tasks; a single-process run
never calls jax.distributed.initialize. Every process runs the same program on its own devices;
only process 0 writes logs, configs and figures (`is_main_process`); orbax checkpoints are written
and read by all processes together, so the workdir must be on a filesystem they share.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable, Mapping, Sequence

import jax
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import AxisType, Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from dmbn_jax.model.modalities import ModalitySpec
from dmbn_jax.training import data_source
from dmbn_jax.training.sampler import TrajectoryData
from dmbn_jax.training.validation import validate_dataset

DATA_AXIS = "data"
SEED_AXIS = "seed"
# config.data.on_device -> how the training split is held ('replicated' | 'episode' | 'host',
# see the module doc); 'auto' decides from the split's size.
ON_DEVICE_MODES = {"always": "replicated", "sharded": "episode", "never": "host", "auto": None}

ENV_COORDINATOR = "JAX_COORDINATOR_ADDRESS"
ENV_NUM_PROCESSES = "JAX_NUM_PROCESSES"
ENV_PROCESS_ID = "JAX_PROCESS_ID"
# Launchers whose multi-task runs jax.distributed.initialize() detects by itself.
CLUSTER_TASK_VARS = ("SLURM_STEP_NUM_TASKS", "OMPI_COMM_WORLD_SIZE")


# --- processes ---------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class DistributedSpec:
    """Arguments for jax.distributed.initialize; all None = let JAX detect the cluster."""

    coordinator_address: str | None = None
    num_processes: int | None = None
    process_id: int | None = None


def _int_or_none(value, name: str) -> int | None:
    if value is None or value == "":
        return None
    try:
        return int(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an integer, got {value!r}") from None


def distributed_spec(
    coordinator_address: str | None = None,
    num_processes: int | None = None,
    process_id: int | None = None,
    environ: Mapping[str, str] | None = None,
) -> DistributedSpec | None:
    """How to start a multi-process run, or None for a single process.

    Arguments win over JAX_COORDINATOR_ADDRESS / JAX_NUM_PROCESSES / JAX_PROCESS_ID; without
    any, a SLURM step or Open MPI job of more than one task is auto-detected. ValueError when
    the settings are incomplete or inconsistent.
    """
    env = os.environ if environ is None else environ
    address = coordinator_address or env.get(ENV_COORDINATOR) or None
    count = _int_or_none(num_processes, "num_processes")
    if count is None:
        count = _int_or_none(env.get(ENV_NUM_PROCESSES), ENV_NUM_PROCESSES)
    pid = _int_or_none(process_id, "process_id")
    if pid is None:
        pid = _int_or_none(env.get(ENV_PROCESS_ID), ENV_PROCESS_ID)
    if address is None and count is None and pid is None:
        tasks = [_int_or_none(env.get(v), v) for v in CLUSTER_TASK_VARS]
        return DistributedSpec() if any(t is not None and t > 1 for t in tasks) else None
    if count is not None and count < 1:
        raise ValueError(f"num_processes must be >= 1, got {count}")
    if count == 1:
        return None
    if address is None or count is None or pid is None:
        raise ValueError(
            "a multi-process run needs all of the coordinator address, the number of processes "
            f"and this process's id (flags, or {ENV_COORDINATOR} / {ENV_NUM_PROCESSES} / "
            f"{ENV_PROCESS_ID}); got address={address!r}, num_processes={count}, "
            f"process_id={pid}"
        )
    if not 0 <= pid < count:
        raise ValueError(f"process_id must be in [0, {count}), got {pid}")
    return DistributedSpec(address, count, pid)


def initialize_distributed(
    coordinator_address: str | None = None,
    num_processes: int | None = None,
    process_id: int | None = None,
    local_device_ids: Sequence[int] | None = None,
) -> bool:
    """Join a multi-process run if one is configured (see `distributed_spec`); True if joined.

    Call it first thing in a program's main: JAX refuses to initialise the distributed runtime
    once a backend is up. Calling it again after a successful join is a no-op.
    """
    spec = distributed_spec(coordinator_address, num_processes, process_id)
    if spec is None:
        return False
    if jax.distributed.is_initialized():
        return True
    if _backends_initialized():
        raise RuntimeError(
            "initialize_distributed must run before any other JAX call (a backend is already "
            "initialised); call it at the top of main"
        )
    jax.distributed.initialize(
        coordinator_address=spec.coordinator_address,
        num_processes=spec.num_processes,
        process_id=spec.process_id,
        local_device_ids=local_device_ids,
    )
    return True


def _backends_initialized() -> bool:
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):  # private API: let jax.distributed say it instead
        return False


def is_main_process() -> bool:
    """True on process 0, the one that writes logs, configs and figures."""
    return jax.process_index() == 0


def sync(tag: str) -> None:
    """Barrier across processes (no-op for one process); e.g. after process 0 wrote a file."""
    if jax.process_count() > 1:
        multihost_utils.sync_global_devices(tag)


def broadcast_from_main(tree):
    """Process 0's value of ``tree`` on every process (so all take the same decision)."""
    if jax.process_count() == 1:
        return tree
    return multihost_utils.broadcast_one_to_all(tree)


def local_copy(tree):
    """Each array's first local shard: single-device arrays this process can use on its own
    (e.g. process 0 drawing a figure from replicated parameters)."""
    return jax.tree.map(lambda x: x.addressable_data(0) if isinstance(x, jax.Array) else x, tree)


# --- mesh and shardings ------------------------------------------------------------------------


def make_mesh(seed_devices: int = 1, devices: Sequence[jax.Device] | None = None) -> Mesh:
    """Mesh ('seed' = seed_devices, 'data' = the rest) over ``devices`` (default: all)."""
    devices = list(jax.devices() if devices is None else devices)
    if seed_devices < 1 or len(devices) % seed_devices:
        raise ValueError(
            f"seed_devices={seed_devices} must be >= 1 and divide the {len(devices)} devices"
        )
    shape = (seed_devices, len(devices) // seed_devices)
    auto = (AxisType.Auto, AxisType.Auto)  # shardings propagate (jax.make_mesh's default: Explicit)
    return jax.make_mesh(shape, (SEED_AXIS, DATA_AXIS), axis_types=auto, devices=devices)


def data_devices(mesh: Mesh) -> int:
    return int(mesh.shape[DATA_AXIS])


def describe(mesh: Mesh) -> str:
    """e.g. '4 cpu devices in 1 process(es), mesh seed=1 x data=4'."""
    platform = mesh.devices.flat[0].platform
    return (
        f"{mesh.devices.size} {platform} devices in {jax.process_count()} process(es), "
        f"mesh {SEED_AXIS}={mesh.shape[SEED_AXIS]} x {DATA_AXIS}={mesh.shape[DATA_AXIS]}"
    )


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, P())


def batch_sharding(mesh: Mesh) -> NamedSharding:
    """Leading (batch or episode) axis split over 'data'."""
    return NamedSharding(mesh, P(DATA_AXIS))


def seed_sharding(mesh: Mesh) -> NamedSharding:
    """Leading (seed) axis split over 'seed'."""
    return NamedSharding(mesh, P(SEED_AXIS))


def check_batch_size(batch_size: int, mesh: Mesh, name: str = "config.train.batch_size") -> None:
    """ValueError unless the global batch splits evenly over the 'data' axis."""
    d = data_devices(mesh)
    if batch_size % d:
        raise ValueError(
            f"{name}={batch_size} (the global batch) is not divisible by the {d} devices of the "
            f"mesh's '{DATA_AXIS}' axis; use a multiple of {d}, or fewer devices "
            "(e.g. CUDA_VISIBLE_DEVICES)"
        )


def constrain_batch(tree, mesh: Mesh):
    """Inside jit: shard every leaf's leading axis over 'data' (under vmap with
    spmd_axis_name='seed' the vmapped axis goes over 'seed')."""
    return jax.lax.with_sharding_constraint(tree, batch_sharding(mesh))


def replicate(tree, mesh: Mesh):
    """Copies of ``tree`` on every device of ``mesh`` (the same host value on every process)."""
    return jax.device_put(jax.device_get(tree), replicated(mesh))


def jit_step(step: Callable, mesh: Mesh, seeds: bool = False) -> Callable:
    """jit a pure (state, data_or_batch) -> (state, metrics) with the state (donated) and the
    metrics replicated (``seeds``: split over 'seed'); the second argument keeps the sharding
    it was placed with (`place_dataset` / `global_batch`)."""
    out = seed_sharding(mesh) if seeds else replicated(mesh)
    return jax.jit(step, in_shardings=(out, None), out_shardings=(out, out), donate_argnums=0)


# --- the dataset -------------------------------------------------------------------------------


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


def padded_episode_count(num_episodes: int, mesh: Mesh) -> int:
    """N rounded up to a multiple of the 'data' devices (episode-sharded arrays)."""
    d = data_devices(mesh)
    return -(-num_episodes // d) * d


def _process_range(sharding: NamedSharding, size: int) -> tuple[int, int]:
    """[start, stop) of a leading axis of ``size`` held by this process's devices."""
    slices = [idx[0] for idx in sharding.addressable_devices_indices_map((size,)).values()]
    starts = sorted({s.start or 0 for s in slices})
    stops = sorted({size if s.stop is None else s.stop for s in slices})
    if any(b != a for a, b in zip(stops[:-1], starts[1:], strict=True)):
        raise ValueError(f"this process's devices hold a non-contiguous part of the axis: {slices}")
    return starts[0], stops[-1]


def process_episode_range(num_episodes: int, mesh: Mesh, placement: str) -> tuple[int, int]:
    """Which episodes (positions in the split) this process loads: all for 'replicated' and
    'host', its devices' block of the padded range for 'episode' (stop may pass N: padding)."""
    if placement != "episode":
        return 0, num_episodes
    return _process_range(batch_sharding(mesh), padded_episode_count(num_episodes, mesh))


def process_batch_rows(batch_size: int, mesh: Mesh) -> slice:
    """Rows of the global batch that live on this process's devices (host gathering)."""
    check_batch_size(batch_size, mesh)
    return slice(*_process_range(batch_sharding(mesh), batch_size))


def load_split(
    dataset, split: str, specs: Mapping[str, ModalitySpec], mesh: Mesh, placement: str
) -> tuple[TrajectoryData, np.ndarray]:
    """This process's episodes of a split (numpy, for `place_dataset` or host gathering) and the
    lengths [N] of the whole split. 'episode' loads only the block of `process_episode_range`,
    padded to the split's longest episode; the others load the whole split."""
    ids = np.asarray(dataset.split_indices(split))
    lengths = np.asarray(dataset.lengths)[ids].astype(np.int32)
    if placement != "episode":
        data, _ = data_source.load_trajectories(dataset, split, specs)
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
    data, _ = data_source.load_trajectories(
        dataset, split, specs, episodes=slice(start, stop), tmax=tmax
    )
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


def global_batch(local_rows, batch_size: int, mesh: Mesh):
    """A batch tree of global arrays [B, ...] split over 'data' from this process's rows
    (``process_batch_rows``) of every leaf."""
    sharding = batch_sharding(mesh)
    return jax.tree.map(
        lambda x: jax.make_array_from_process_local_data(
            sharding, np.asarray(x), (batch_size, *np.shape(x)[1:])
        ),
        local_rows,
    )


# --- entry points ------------------------------------------------------------------------------


def define_distributed_flags() -> Callable[[], bool]:
    """Define absl flags --coordinator_address / --num_processes / --process_id (defaults: the
    JAX_* env vars, or cluster detection) and return a function for main that joins the run."""
    from absl import flags

    address = flags.DEFINE_string(
        "coordinator_address", None, f"host:port of process 0 (default ${ENV_COORDINATOR})."
    )
    count = flags.DEFINE_integer(
        "num_processes", None, f"Processes in the run (default ${ENV_NUM_PROCESSES})."
    )
    pid = flags.DEFINE_integer(
        "process_id", None, f"This process's index (default ${ENV_PROCESS_ID})."
    )
    return lambda: initialize_distributed(address.value, count.value, pid.value)
