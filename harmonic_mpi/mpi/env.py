"""Where this process stands in the job: the world communicator, its rank, and
whether mpiexec started it.  ``under_mpiexec`` and ``local_ranks`` read the
launcher's environment only, so the commands can decide without importing mpi4py."""
from __future__ import annotations

import os


def world():
    from mpi4py import MPI
    return MPI.COMM_WORLD


def rank() -> int:
    return world().Get_rank()


def local_ranks() -> int:
    """Ranks of this job on this host (the launcher's environment; 1 if unknown)."""
    for var in ("MPI_LOCALNRANKS", "OMPI_COMM_WORLD_LOCAL_SIZE", "PMI_SIZE"):
        try:
            return int(os.environ[var])
        except (KeyError, ValueError):
            continue
    return 1


def under_mpiexec() -> bool:
    """True when started by mpiexec with more than one rank (without touching MPI)."""
    for var in ("PMI_SIZE", "OMPI_COMM_WORLD_SIZE", "MPI_LOCALNRANKS", "PMIX_SIZE"):
        if var in os.environ:
            try:
                return int(os.environ[var]) > 1
            except ValueError:
                return False
    return False
