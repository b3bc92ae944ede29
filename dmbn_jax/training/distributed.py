"""Multi-process (multi-host) start-up: join a ``jax.distributed`` run when one is configured.

`initialize_distributed` must run before any other JAX call. It reads its arguments, else the
env vars JAX_COORDINATOR_ADDRESS / JAX_NUM_PROCESSES / JAX_PROCESS_ID, else detects an `srun`
(SLURM) or `mpirun` (Open MPI) launch of several tasks; a single-process run never calls
jax.distributed.initialize. Every process then runs the same program on its own devices (see
sharding.py). The command-line flags for it are defined by the entry points
(experiments/flags.py).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping, Sequence

import jax

ENV_COORDINATOR = "JAX_COORDINATOR_ADDRESS"
ENV_NUM_PROCESSES = "JAX_NUM_PROCESSES"
ENV_PROCESS_ID = "JAX_PROCESS_ID"
# Launchers whose multi-task runs jax.distributed.initialize() detects by itself.
CLUSTER_TASK_VARS = ("SLURM_STEP_NUM_TASKS", "OMPI_COMM_WORLD_SIZE")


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
