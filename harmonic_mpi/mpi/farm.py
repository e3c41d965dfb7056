"""A scenario batch under mpiexec (docs/scenarios.md): the goals farmed out to the
slaves, one field each, rank 0 gathering the rows.

The embarrassingly parallel case, so no decomposition: every rank reads the map
and the scenario file itself (the same verdict everywhere), and rank 0 hands out
goal groups by their index, one at a time, to whichever slave sends its rows (an
empty first send asks for work), so a slow host simply takes fewer goals.  Rank 0
only polls, sleeping between polls, so it leaves the cores to the slaves.  A slave
that holds a goal for longer than ``--mpi-timeout`` is lost, and named."""
from __future__ import annotations

import time
from collections import deque

import numpy as np

from ..scen import ROW, answer_goal
from .guard import LostRank, wait
from .tags import TAG_FARM_RESULT, TAG_FARM_WORK

POLL = 2e-3                  # rank 0 between polls: an idle master gives its core away
DONE = -1


def master(comm, groups: list, timeout: float, progress=None) -> np.ndarray:
    """Rank 0: every group answered; their rows, in the order they came."""
    from mpi4py import MPI
    todo, holding, rows = deque(range(len(groups))), {}, []
    slaves = comm.Get_size() - 1
    status = MPI.Status()
    while slaves:
        if not comm.Iprobe(source=MPI.ANY_SOURCE, tag=TAG_FARM_RESULT, status=status):
            now = time.monotonic()
            late = [(r, k) for r, (k, t) in holding.items() if now - t > timeout]
            if late:
                raise LostRank("lost rank " + ", ".join(f"{r} (goal {groups[k][0]})" for r, k in late)
                               + f": no rows within {timeout:g} s")
            time.sleep(POLL)
            continue
        src = status.Get_source()
        got = np.empty(status.Get_count(MPI.DOUBLE))
        comm.Recv(got, source=src, tag=TAG_FARM_RESULT)
        if got.size:
            rows.append(got.reshape(-1, len(ROW)))
            if progress is not None:
                progress.add(len(rows[-1]))
        holding.pop(src, None)
        k = todo.popleft() if todo else DONE
        comm.Send(np.array([k], dtype=np.int64), dest=src, tag=TAG_FARM_WORK)
        if k == DONE:
            slaves -= 1
        else:
            holding[src] = (k, time.monotonic())
    return np.concatenate(rows) if rows else np.zeros((0, len(ROW)))


def slave(comm, grid, groups: list, options: dict, timeout: float) -> None:
    """A slave: rows for each goal it is handed, until rank 0 says done.  The wait
    for the next goal is rank 0's reply to rows just sent, so its deadline is short
    of nothing but a lost rank 0."""
    rows = np.zeros((0, len(ROW)))
    k = np.zeros(1, dtype=np.int64)
    while True:
        out = np.ascontiguousarray(rows.ravel())      # held until the send completes
        send = comm.Isend(out, dest=0, tag=TAG_FARM_RESULT)
        recv = comm.Irecv(k, source=0, tag=TAG_FARM_WORK)
        wait([send, recv], timeout, "lost rank 0 (the next goal)", sleep=POLL)
        if k[0] == DONE:
            return
        goal, queries = groups[int(k[0])]
        rows = answer_goal(grid, goal, queries, options)
