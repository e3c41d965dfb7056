"""Who does what when a command runs: the one dispatch between one process, the
master (rank 0) and the slaves, for ``harmonic-plan`` and ``harmonic-planner``.

Under mpiexec with more than one rank, every rank runs supervised (``sentinel``),
parses the same arguments (the same verdict everywhere: only rank 0 says it), and
then rank 0 runs the command's master side while the others relax as slaves.  A
lost rank seen by rank 0 ends the job, named.  ``prog`` is the command's name in
every message: the one-line errors, the sentinel's and the lost rank's."""
from __future__ import annotations

import signal
import sys

from ..errors import UserError
from .env import rank, under_mpiexec, world


def dispatch(prog: str, parse, local, master, persistent: bool = False, farm=None) -> int:
    """The command's exit status.  ``parse()`` gives the arguments (they carry
    ``mpi_timeout``); ``local(args)`` runs in one process, ``master(args, Master)``
    on rank 0 under mpiexec.  ``persistent`` (the service): the slaves serve round
    after round and leave SIGTERM/SIGINT to rank 0, which tells them when to go.
    ``farm(args)``, where given, may return a job that every rank runs instead, as
    ``job(comm)`` (a scenario batch: no field is shared, so no master and slaves
    of the relaxation).  A ``UserError`` becomes one line on stderr and status 1."""
    if under_mpiexec():
        from .sentinel import supervised
        return supervised(lambda: _run(prog, parse, local, master, persistent, True, farm), prog)
    return _run(prog, parse, local, master, persistent, False, farm)


def _run(prog, parse, local, master, persistent: bool, distributed: bool, farm=None) -> int:
    try:
        args = parse()                      # every rank parses: the same verdict
        job = farm(args) if farm is not None and distributed else None
        if job is not None:
            return _farmed(prog, job)
        return _distributed(prog, args, master, persistent) if distributed else local(args)
    except UserError as e:
        if not distributed or rank() == 0:  # every rank sees it; one says it
            print(f"{prog}: error: {e}", file=sys.stderr)
        return 1


def _farmed(prog, job) -> int:
    from .guard import LostRank, abort
    comm = world()
    try:
        return job(comm)
    except LostRank as e:
        abort(comm, prog, f"rank {comm.Get_rank()}: {e}")
        return 3


def _distributed(prog, args, master, persistent: bool) -> int:
    from .guard import LostRank, abort
    comm = world()
    if comm.Get_rank() != 0:
        from .slave import slave_main
        if persistent:
            for sig in (signal.SIGTERM, signal.SIGINT):
                signal.signal(sig, signal.SIG_IGN)
        return slave_main(prog, args.mpi_timeout, persistent)
    from .master import Master
    try:
        return master(args, Master(comm, args.mpi_timeout))
    except LostRank as e:
        abort(comm, prog, f"rank 0: {e}")
        return 3
