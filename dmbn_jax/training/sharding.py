"""Data parallelism over a device mesh: the mesh, shardings, replication, global batches and
the per-process helpers of multi-process runs. The bottom layer of training: it knows devices,
not datasets or models.

- a Mesh over all devices of all processes, axes ('seed', 'data'); training uses a 'seed' axis
  of size 1, the seed study may spread seeds over it;
- the training state is replicated; the batch is sharded along 'data' on its leading axis;
  where the dataset lives (replicated, sharded by episode, on the host) is the input
  pipeline's choice (input_pipeline.py), made with the process ranges here.

The global batch (config.train.batch_size) does not depend on the device count, and it is drawn
from the step's key before it is split over devices (threefry is partitionable: the same numbers
for any sharding), so D devices train the same model as one, up to float summation order.

Multi-process (start-up: distributed.py): every process runs the same program on its own
devices; only process 0 writes logs, configs and figures (`is_main_process`); orbax checkpoints
are written and read by all processes together, so the workdir must be on a filesystem they
share.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import jax
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import AxisType, Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

DATA_AXIS = "data"
SEED_AXIS = "seed"


# --- processes ---------------------------------------------------------------------------------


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
    """What a run trains on, e.g. '4 devices (cpu), mesh data=4'; a 'seed' axis longer than 1
    and several processes are named too ('8 devices (gpu) in 2 processes, mesh seed=2 x data=4').
    """
    n = mesh.devices.size
    where = f"{n} device{'s' if n != 1 else ''} ({mesh.devices.flat[0].platform})"
    if jax.process_count() > 1:
        where += f" in {jax.process_count()} processes"
    axes = f"{DATA_AXIS}={mesh.shape[DATA_AXIS]}"
    if mesh.shape[SEED_AXIS] > 1:
        axes = f"{SEED_AXIS}={mesh.shape[SEED_AXIS]} x {axes}"
    return f"{where}, mesh {axes}"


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


# --- which rows live on this process ----------------------------------------------------------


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
