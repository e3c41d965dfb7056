"""A rank that dies must be named.  MPICH's mpiexec answers a killed process by
killing every other rank at once (SIGKILL, so no rank can say anything) and reports
only a PID.  So each rank forks: the child does the MPI work, the parent holds no
MPI state, waits, and if the child was killed says which rank it was.  The child dies
with the parent (PR_SET_PDEATHSIG), so nothing is left running."""
from __future__ import annotations

import os
import signal
import socket
import sys

from ..orphans import die_with_parent
from .guard import say


def _rank() -> str:
    for var in ("PMI_RANK", "OMPI_COMM_WORLD_RANK", "PMIX_RANK"):
        if var in os.environ:
            return os.environ[var]
    return "?"


def supervised(work, prog: str) -> int:
    """Run ``work()`` (returns an exit status) in a child process; see the module doc.
    ``prog`` names the command in the message of a killed rank."""
    sys.stdout.flush()
    sys.stderr.flush()
    child = os.fork()
    if child == 0:
        die_with_parent(signal.SIGKILL)            # not Linux: no orphan guard
        # a normal exit, so that atexit runs MPI_Finalize: a rank that leaves
        # without it counts as a crash to mpiexec
        raise SystemExit(work())
    for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, lambda s, _f: os.kill(child, s))
    while True:
        try:
            _, status = os.waitpid(child, 0)
            break
        except InterruptedError:
            continue
    if os.WIFSIGNALED(status):
        sig = os.WTERMSIG(status)
        say(prog, f"lost rank {_rank()} (pid {child} on {socket.gethostname()}): "
                  f"killed by {signal.Signals(sig).name}")
        return 128 + sig
    return os.WEXITSTATUS(status)
