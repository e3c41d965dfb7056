"""Every blocking wait of the job has a deadline, so a lost rank ends the job
with a message naming it instead of hanging it."""
from __future__ import annotations

import sys
import time

from ..lines import write_line


# Time taken from this process inside waits: a poll that comes back much later than
# asked (preempted by another process, or throttled by a CPU quota) is not waiting for a
# neighbour but being slow, so the balance counts it as this part's own time.
STOLEN_GAP = 5e-4
stolen = [0.0]


class LostRank(Exception):
    def __init__(self, message: str):
        super().__init__(message)


def wait(requests, timeout: float, what, sleep: float = 0.0, spin: float = 0.0):
    """Test the requests until all complete; raise LostRank after ``timeout`` s.
    ``what`` is a string, or a function of the indices of the requests still
    pending that names what is missing.  ``sleep`` > 0 polls gently (the master:
    MPICH's blocking waits spin a core), after ``spin`` seconds of polling at full
    speed (the slaves: a short wait stays fast, a long one gives the core away)."""
    from mpi4py import MPI
    now = time.monotonic()
    deadline, gentle = now + timeout, now + spin
    asked = 0.0
    while not MPI.Request.Testall(requests):
        last, now = now, time.monotonic()
        if now - last - asked > STOLEN_GAP:
            stolen[0] += now - last - asked
        asked = 0.0
        if now > deadline:
            pending = [i for i, r in enumerate(requests) if not r.Test()]
            name = what(pending) if callable(what) else what
            raise LostRank(f"{name}: nothing within {timeout:g} s")
        if sleep and now >= gentle:
            time.sleep(sleep)
            asked = sleep


def say(prog: str, message: str):
    """``prog: error: message`` on stderr in one write: the ranks share mpiexec's
    stream, and a line written in pieces (``print`` writes the text, then the
    newline, each at once when Python runs unbuffered) runs into another rank's."""
    write_line(f"{prog}: error: {message}", sys.stderr)


ABORT_GRACE = 0.5      # seconds for the proxy to forward the message before Abort


def abort(comm, prog: str, message: str, code: int = 3):
    """Say why on stderr (``prog``: the command that runs), then take every rank
    down (mpiexec exits non-zero).  Abort kills the ranks' proxies at once: a rank
    on another host whose line is still in its proxy's pipe would go unheard, so the
    proxy gets a moment to pass it on first."""
    say(prog, message)
    time.sleep(ABORT_GRACE)
    comm.Abort(code)
