"""Data parallelism: a mesh over every device of every process, the batch split on its one axis.

Parameters and optimiser state are replicated; each process loads its own shard of the data
(`shard_index = process_index`) and contributes it with `jax.make_array_from_process_local_data`, so a jitted
step sees one global batch. Several hosts join through `jax.distributed.initialize`: the coordinator address,
process count and id come from flags, else from `DCLING_COORDINATOR`, `DCLING_NUM_PROCESSES`,
`DCLING_PROCESS_ID`, else JAX's own cluster detection (SLURM, Open MPI, ...) when the job has several tasks.
"""

from __future__ import annotations

import dataclasses
import logging
import os

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from dcling_jax.errors import UserError

log = logging.getLogger(__name__)

BATCH_AXIS = "batch"
CLUSTER_TASK_VARIABLES = ("SLURM_NTASKS", "OMPI_COMM_WORLD_SIZE")


@dataclasses.dataclass(frozen=True)
class ClusterArgs:
    coordinator: str | None = None
    num_processes: int | None = None
    process_id: int | None = None
    initialization_timeout: int = 300


def initialize(args: ClusterArgs) -> None:
    """Join a multi-process run if one is configured; a single process does nothing."""
    coordinator = args.coordinator or os.environ.get("DCLING_COORDINATOR")
    num = args.num_processes if args.num_processes is not None else _env_int("DCLING_NUM_PROCESSES")
    pid = args.process_id if args.process_id is not None else _env_int("DCLING_PROCESS_ID")
    if coordinator or num:
        if not (coordinator and num and pid is not None):
            raise UserError(
                "a multi-process run needs the coordinator address, the number of processes and this process's id "
                "(--coordinator HOST:PORT --num-processes N --process-id I, or DCLING_* environment variables)"
            )
        jax.distributed.initialize(
            coordinator, num, pid, initialization_timeout=args.initialization_timeout
        )
    elif any(int(os.environ.get(v, "1")) > 1 for v in CLUSTER_TASK_VARIABLES):
        jax.distributed.initialize(initialization_timeout=args.initialization_timeout)
    if jax.process_count() > 1:
        log.info("process %d of %d, %d local devices", jax.process_index(), jax.process_count(), jax.local_device_count())


def wait_for_all_processes(name: str, timeout_s: int = 1800) -> None:
    """Block until every process reaches the barrier `name` (a no-op in a single process).

    A coordination-service barrier, not a collective: CPU collectives (gloo) give up after 30 s, so a process
    that is still compiling while another already waits in its first collective would end the run. Call it
    after long, uneven work (compilation) and before the next collective."""
    if jax.process_count() > 1:
        import orbax.checkpoint as ocp

        ocp.multihost.sync_global_processes(name, timeout=timeout_s, processes=set(range(jax.process_count())))


def _env_int(name: str) -> int | None:
    value = os.environ.get(name)
    return int(value) if value else None


@dataclasses.dataclass(frozen=True)
class DataParallel:
    """The mesh and shardings of a data-parallel run."""

    mesh: Mesh

    @classmethod
    def over_all_devices(cls) -> "DataParallel":
        return cls(Mesh(np.array(jax.devices()), (BATCH_AXIS,)))

    @property
    def replicated(self) -> NamedSharding:
        return NamedSharding(self.mesh, PartitionSpec())

    @property
    def batch_sharded(self) -> NamedSharding:
        return NamedSharding(self.mesh, PartitionSpec(BATCH_AXIS))

    @property
    def num_devices(self) -> int:
        return self.mesh.size

    def check_batch_size(self, global_batch: int) -> int:
        """The per-process batch for a global batch; it must split evenly over processes and devices."""
        if global_batch % self.num_devices:
            raise UserError(
                f"batch_size {global_batch} does not split evenly over {self.num_devices} devices; "
                f"use a multiple of {self.num_devices}"
            )
        return global_batch // jax.process_count()

    def replicate(self, tree):
        """The same value on every process -> arrays replicated over the whole mesh."""
        return jax.tree.map(lambda x: jax.make_array_from_process_local_data(self.replicated, np.asarray(x)), tree)

    def shard_batch(self, local_batch: dict) -> dict:
        """This process's part of the batch (numpy) -> global arrays split over the batch axis."""
        return {
            k: jax.make_array_from_process_local_data(self.batch_sharded, np.asarray(v))
            for k, v in local_batch.items()
        }
