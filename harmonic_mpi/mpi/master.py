"""Rank 0 of the job: it builds each level's layout, scatters each slave its
blocks (couplings and the initial field), then idles while the slaves relax: it
polls with sleeps (``Round.poll``), so that it costs almost no CPU (MPICH's
blocking calls spin).  Afterwards it may ask the owner of a cell for the
trajectory vector there.  Every wait has a deadline: a lost rank ends the job,
named."""
from __future__ import annotations

import os
import socket
import time

import numpy as np

from .config import JobConfig, LevelConfig, RoundSetup, assign_groups, ghost_depth
from .decomposition import Decomposition
from .env import local_ranks
from .guard import LostRank, wait
from .round import Round
from .balance import CALIBRATE_SECONDS, split_shares
from .tags import TAG_BLOCK, TAG_CMD, TAG_PONG, TAG_REPLY
from .wire import (CMD_GRADIENT, CMD_STOP, HOST_BYTES, PATCH_POLL, POLL, SETUP_POLL, SETUP_TIMEOUT, STATUS_BYTES,
                   Calibrate, Exit, Ping, send_config)

# a slave loads its kernels before it times them: from an empty numba cache that is a
# compile, 40 s and more where several ranks share a host's cores (the compose demo)
KERNEL_LOAD_S = 240.0


def warm_setup(solver: str) -> None:
    """Load (or compile) the kernels of rank 0's side of ``Master.start_levels`` for
    ``solver``, on a tiny grid, so that no round's set-up is a compile."""
    if solver != "multigrid":
        return
    from ..multigrid.distributed import master_parts, scratch_problem
    problem = scratch_problem()
    dec = Decomposition.strips(problem.links_p[1:-1, 1:-1] != 0, 2, even=True)
    master_parts(problem, dec, ghost_depth(solver, dec))


class Master:
    def __init__(self, comm, timeout: float):
        self.comm = comm
        self.timeout = timeout
        self.slaves = comm.Get_size() - 1
        self.levels: list[LevelConfig] = []
        self.hosts: list | None = None       # rank 0's, then each slave's (from the first round)
        self.rates: list | None = None       # each slave's cells per second (balance), latest first
        self.calibrated: list | None = None  # the calibration's rates, as measured
        self.balance_mode = "none"
        self.replanner = None                # multigrid's moving cuts (multigrid.replan)
        self._pongs = None                   # the last ping's answers: (deadline, requests)
        # Waiting for a slave's answer: spin where every rank of this host has a core
        # of its own (measured at 512^2: p50 0.48 ms against 1.0 ms sleeping); sleep
        # where they share cores, or the spin takes the slaves' time (p50 7.4 ms).
        self.answer_sleep = 0.0 if local_ranks() <= len(os.sched_getaffinity(0)) else PATCH_POLL

    def fail(self, message, exit_code: int):
        """Nothing to relax (bad input, or no path): every rank is told and exits."""
        self._drop_pings()
        send_config(self.comm, Exit(exit_code, message), self.timeout)

    def solve_levels(self, problems, initials, job: JobConfig):
        """Relax the fields (one per level) to the end; returns (``RoundResult``,
        None) or (None, error message)."""
        rnd, error = self.start_levels(problems, initials, job)
        if error:
            return None, error
        while not rnd.poll():
            time.sleep(POLL)
        return rnd.result(), None

    def calibrate(self, seconds: float = CALIBRATE_SECONDS) -> list:
        """Every slave times the strip kernel for ``seconds`` (all at once, so a
        shared host's contention counts); their rates, cells per second."""
        self.finish_pings()
        send_config(self.comm, Calibrate(seconds), self.timeout)
        rates = np.zeros(self.slaves + 1)
        wait([self.comm.Igather(np.zeros(1), rates, root=0)],
             self.timeout + 10 * seconds + KERNEL_LOAD_S,
             "calibration of the slaves", sleep=POLL)
        self.calibrated = [float(r) for r in rates[1:]]
        return self.calibrated

    def shares(self, job: JobConfig, group) -> list | None:
        """The speeds a level's strips or blocks follow (None: equal)."""
        if job.balance == "none":
            return None
        if self.rates is None:
            self.rates = self.calibrate()
        if job.solver == "multigrid" and job.balance == "dynamic" and self.rates is self.calibrated:
            # the calibration's 0.3 s timed two equal slaves 56% apart here, and its split
            # then held the whole solve back (bench_scaling: 1024^2 cut at 384 of 1024,
            # 2048^2 at 1312 of 2048, in one run); multigrid's cuts move when two cycles
            # show a slow host, so its first split is even.  A round's own rates (the
            # service's next round) are whole loops, and are followed
            return None
        return split_shares([self.rates[s] for s in group], job.solver)

    def _decompose(self, job, p, active, group):
        """A level's decomposition; for multigrid also its hierarchy and how many of
        its coarse levels the parts relax (the cuts then lie on their blocks)."""
        shares = self.shares(job, group)

        def make(align):
            if job.decomposition == "blocks":
                dims = job.blocks if len(group) == self.slaves else None
                return Decomposition.blocks(active, len(group), dims, shares=shares, align=align)
            return Decomposition.strips(active, len(group), shares=shares, align=align)
        if job.solver != "multigrid":
            return make(1), None, 0
        from ..multigrid.distributed import decompose
        from ..multigrid.hierarchy import build
        levels = build(p.links_p)
        dec, relaxed = decompose(make, levels)
        return dec, levels, relaxed

    def start_levels(self, problems, initials, job: JobConfig):
        """Set the slaves relaxing the levels; returns (``Round``, None) or (None,
        error message).  In a persistent job a level that cannot be decomposed is
        reported without ending the job."""
        comm = self.comm
        self.finish_pings()
        self.balance_mode = job.balance
        actives = [p.links_p[1:-1, 1:-1] != 0 for p in problems]
        groups = assign_groups([a.sum() for a in actives], self.slaves, job.sharing)
        self.levels = []
        from ..multigrid.hierarchy import HierarchyError
        if job.balance != "none" and self.rates is None:
            self.rates = self.calibrate()        # once a job, and not part of the solve
        t0 = time.perf_counter()                 # multigrid's hierarchy is part of its solve
        hierarchies = []
        for k, (p, active, group) in enumerate(zip(problems, actives, groups)):
            try:
                dec, levels, d = self._decompose(job, p, active, group)
            except ValueError as e:
                msg = str(e) if len(problems) == 1 else \
                    f"level {k} ({p.shape[1]}x{p.shape[0]} cells): {e}; use fewer levels or ranks"
            except HierarchyError as e:
                msg = f"multigrid: {e}; choose another --solver"
            else:
                msg = None
            if msg is not None:
                if not job.persistent:
                    self.fail(msg, exit_code=1)
                return None, msg
            hierarchies.append(levels)
            moving = (job.balance == "dynamic" and not job.persistent
                      and job.decomposition == "strips" and len(group) > 1)
            line_cells = tuple(int(c) for c in active.sum(axis=1)) if moving else ()
            self.levels.append(LevelConfig(dec, ghost_depth(job.solver, dec), group, p.weights,
                                           line_cells, d))
        parts, plans = [], {}
        if job.solver == "multigrid":            # each part's levels (see multigrid.distributed)
            from ..multigrid.distributed import master_parts, narrow_links
            for k, (lv, p, h) in enumerate(zip(self.levels, problems, hierarchies)):
                narrow = narrow_links(p)
                if lv.line_cells and h:          # its cuts may move: rank 0 keeps what it rebuilds from
                    plans[k] = (p, h, narrow)
                parts.append(master_parts(p, lv.decomposition, lv.depth, h, lv.relaxed, narrow))
            del narrow
        self.replanner = None
        if plans:
            from ..multigrid.replan import Replanner
            self.replanner = Replanner(comm, self.levels, plans, self.timeout)
        send_config(comm, RoundSetup(job, tuple(self.levels), self.timeout), self.timeout)
        sends = []
        for lv, p, init in zip(self.levels, problems, initials):
            for s, slave in enumerate(lv.group):
                for arr in (p.links_p, init.m, init.lev):
                    sends.append(comm.Isend(lv.decomposition.block(arr, s, lv.depth),
                                            dest=slave + 1, tag=TAG_BLOCK))
        if parts:
            from ..multigrid.distributed import master_sends
            for lv, part in zip(self.levels, parts):
                sends += master_sends(comm, part, lv.group)
        wait(sends, self.timeout, "sending the blocks", sleep=SETUP_POLL)
        del parts
        status = np.zeros((self.slaves + 1, STATUS_BYTES), dtype=np.uint8)
        # the slaves load (or, in a fresh tree, compile) their kernels first: set-up time
        wait([comm.Igather(np.zeros(STATUS_BYTES, np.uint8), status, root=0)],
             max(self.timeout, SETUP_TIMEOUT), "set-up status of the slaves", sleep=SETUP_POLL)
        self.hosts = [socket.gethostname()] + [bytes(row[:HOST_BYTES]).rstrip(b"\0").decode(errors="replace")
                                               for row in status[1:]]
        bad = [(r, bytes(status[r, HOST_BYTES:]).rstrip(b"\0").decode(errors="replace"))
               for r in range(1, self.slaves + 1) if status[r, HOST_BYTES:].any()]
        go = np.array([0 if bad else 1], dtype=np.int64)
        wait([comm.Ibcast(go, root=0)], self.timeout, "go signal", sleep=SETUP_POLL)
        if bad:
            if self.replanner is not None:
                self.replanner.close()
            rank, msg = bad[0]
            return None, f"rank {rank} on {self.hosts[rank]}: {msg}"
        return Round(self, t0, job.persistent), None

    def ping(self):
        """Between rounds of the service: tell the waiting slaves rank 0 is alive, and
        have each answer (``check_pings``).  A slave whose host is lost whole leaves no
        sentinel to say so and its connection no reset, so only a missing answer shows
        it; without one, an idle job kept serving on a host that was gone.  While the
        last ping's answers are due, no other is sent: the service never waits here."""
        if self._pongs is not None:
            return
        send_config(self.comm, Ping(), self.timeout)
        self._pongs = (time.monotonic() + self.timeout,
                       [self.comm.Irecv(np.zeros(1), source=r, tag=TAG_PONG)
                        for r in range(1, self.slaves + 1)])

    def check_pings(self) -> None:
        """LostRank for a slave that has not answered the last ping within the timeout."""
        if self._pongs is None:
            return
        from mpi4py import MPI
        deadline, reqs = self._pongs
        if MPI.Request.Testall(reqs):
            self._pongs = None
        elif time.monotonic() > deadline:
            silent = [r for r, q in enumerate(reqs, start=1) if not q.Test()]
            raise LostRank(f"lost rank {', '.join(map(self._named, silent))} "
                           f"(no answer to a ping within {self.timeout:g} s)")

    def finish_pings(self) -> None:
        """Before the next message to the slaves: the last ping answered, or LostRank."""
        if self._pongs is None:
            return
        deadline, reqs = self._pongs
        wait(reqs, max(0.0, deadline - time.monotonic()),
             lambda pending: f"lost rank {', '.join(self._named(i + 1) for i in pending)} "
                             f"(no answer to a ping)", sleep=POLL)
        self._pongs = None

    def _drop_pings(self) -> None:
        """Ending anyway: the answers still due are not waited for (cancelled)."""
        if self._pongs is None:
            return
        for q in self._pongs[1]:
            if not q.Test():
                q.Cancel()
                q.Wait()
        self._pongs = None

    def _named(self, rank: int) -> str:
        return f"{rank}" if not self.hosts else f"{rank} on {self.hosts[rank]}"

    def owner(self, level: int, x: int, y: int) -> int:
        """The world rank of the slave that owns cell (x, y) of ``level``."""
        return self.levels[level].owner(x, y)

    def gradient(self, level: int, x: int, y: int) -> dict:
        """Ask the slave owning cell (x, y) of ``level`` for log V and the
        steepest-descent step there (the JSON shape of ``start_vector``)."""
        owner = self.owner(level, x, y)
        self.comm.Send(np.array([CMD_GRADIENT, x, y, level], dtype=np.int64), dest=owner, tag=TAG_CMD)
        reply = np.zeros(3)
        wait([self.comm.Irecv(reply, source=owner, tag=TAG_REPLY)], self.timeout,
             f"lost rank {owner} (gradient request)", sleep=POLL)
        return {"rank": owner, "log_v": float(reply[0]), "direction": [float(reply[1]), float(reply[2])]}

    def stop(self):
        reqs = [self.comm.Isend(np.array([CMD_STOP, 0, 0, 0], dtype=np.int64), dest=r, tag=TAG_CMD)
                for r in range(1, self.slaves + 1)]
        wait(reqs, self.timeout, "stopping the slaves", sleep=POLL)

