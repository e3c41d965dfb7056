"""The distributed job: rank 0 is the master, ranks 1..P-1 are slaves.

The master builds the problem, scatters each slave its block (couplings and the
initial field), then idles: it polls with sleeps, so that it costs almost no CPU
while the slaves relax (MPICH's blocking calls spin).  Slaves relax their blocks
with the core kernels, swap ghost cells with their neighbours every sweep (after
each half-sweep or colour for Gauss-Seidel and SOR), reduce the residual among themselves every
``check_every`` sweeps and report a heartbeat to the master.  At the end the master
gathers the field (Igatherv) and may ask the owner of a cell for its trajectory
vector.  Every wait has a deadline: a lost rank ends the job, named.

Several fields (the anytime levels) can be relaxed at once.  Each level has its own
communicator among the slaves that hold it, so levels never mix messages: with
``shared`` every slave holds a part of every level and sweeps them in turn, coarsest
first; with ``split`` each level has its own group of slaves (``assign_groups``).
"""
from __future__ import annotations

import math
import os
import pickle
import signal
import socket
import time
import traceback

import numpy as np

from ..field import ExtField
from ..kernels import backend as get_backend
from ..kernels.layout import DI, DJ, LEVEL_BITS, LN2, STEP
from .decomposition import Decomposition
from .guard import LostRank, abort, wait
from .halo import Halo

DISTRIBUTED_SOLVERS = ("jacobi", "rbgs", "sor")
DEFAULT_MPI_SOLVER = "sor"
TAG_BLOCK, TAG_HEART, TAG_FINAL, TAG_CMD, TAG_REPLY, TAG_SNAP = 11, 12, 13, 14, 15, 16
TAG_EARLY = 20                  # + 3 * level + (0: m, 1: lev, 2: statistics)
CMD_GRADIENT, CMD_STOP, CMD_END, CMD_PATCH, CMD_SNAPSHOT = 1, 2, 3, 4, 5
PATCH_DOUBLES = 20              # a 3x3 patch of m and of lev, then sweeps and residual
PATCH_POLL = 1e-4              # rank 0's sleep while a patch is on its way, if oversubscribed
STATUS_BYTES = 256              # a slave's set-up report: host name, then error text
HOST_BYTES = 64
# a slave's last word: heartbeats sent and seconds in the sweep loop, then for each
# level: sweeps, residual, converged, omega, seconds until done, seconds in the halo
# exchange (zeros for the levels it does not hold)
FINAL_HEAD, FINAL_LEVEL = 2, 6
LEVEL_RANKS = ("shared", "split")
POLL = 0.002                    # the master's polling sleep (s)
HEART_SLOTS = 4                 # heartbeats a slave may have in flight
HEART_INTERVAL = 0.25           # s between a slave's heartbeats (and a tenth of the timeout)
SETUP_TIMEOUT = 300.0           # slaves wait this long for the master's first word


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


# ------------------------------------------------------------------ setup messages

def _send_config(comm, cfg: dict, timeout: float):
    """Pickled broadcast of the job's configuration (set-up only, never in the loop),
    non-blocking so that a rank waiting for it can give up."""
    data = np.frombuffer(pickle.dumps(cfg), dtype=np.uint8)
    size = np.array([data.size], dtype=np.int64)
    wait([comm.Ibcast(size, root=0)], timeout, "configuration size", sleep=POLL)
    wait([comm.Ibcast(data.copy(), root=0)], timeout, "configuration", sleep=POLL)


def _recv_config(comm, timeout: float) -> dict:
    size = np.zeros(1, dtype=np.int64)
    wait([comm.Ibcast(size, root=0)], timeout, "lost rank 0 (no configuration)", sleep=POLL)
    data = np.empty(int(size[0]), dtype=np.uint8)
    wait([comm.Ibcast(data, root=0)], timeout, "lost rank 0 (no configuration)", sleep=POLL)
    return pickle.loads(data.tobytes())


def _fault(rank: int, when: str, sweep: int = -1):
    """Fault injection for the fault tests: HARMONIC_MPI_FAULT=kind:rank[:sweep], kind
    one of setup (a bad input seen on that rank), die (SIGKILL), hang (stops answering)."""
    parts = os.environ.get("HARMONIC_MPI_FAULT", "").split(":")
    if len(parts) < 2 or not all(p.isdigit() for p in parts[1:]):
        return                                         # unset or malformed: no fault
    kind, r, *at = parts
    if int(r) != rank:
        return
    if kind == "setup" and when == "setup":
        raise ValueError(f"cannot use the map on this host (injected fault on rank {rank})")
    if when == "sweep" and at and int(at[0]) == sweep:
        if kind == "die":
            os.kill(os.getpid(), signal.SIGKILL)
        if kind == "hang":
            time.sleep(3600)


def ghost_depth(solver: str, dec) -> int:
    """Two ghost rows let strip Gauss-Seidel/SOR swap halos once a sweep (see
    ``Slave._strip_sweep``); that needs strips of at least four rows."""
    if solver != "jacobi" and dec.dims[1] == 1 and dec.parts > 1 and dec.min_rows() >= 4:
        return 2
    return 1


# ------------------------------------------------------------------ levels and ranks

def assign_groups(work, slaves: int, sharing: str) -> list:
    """The slaves (0-based) that hold each level.  ``shared``: every slave holds a
    part of every level.  ``split``: disjoint groups, one level each, sized by the
    level's relaxing cells; with fewer slaves than levels the coarsest levels share
    the last slave."""
    n = len(work)
    if sharing not in LEVEL_RANKS:
        raise ValueError(f"unknown level sharing {sharing!r}: choose {', '.join(LEVEL_RANKS)}")
    if sharing == "shared" or n == 1:
        return [list(range(slaves)) for _ in range(n)]
    if slaves <= n:
        return [[min(k, slaves - 1)] for k in range(n)]
    counts = [1] * n
    for _ in range(slaves - n):
        k = max(range(n), key=lambda k: work[k] / counts[k])
        counts[k] += 1
    groups, s = [], 0
    for c in counts:
        groups.append(list(range(s, s + c)))
        s += c
    return groups


# ------------------------------------------------------------------ master

class Master:
    def __init__(self, comm, timeout: float):
        self.comm = comm
        self.timeout = timeout
        self.slaves = comm.Get_size() - 1
        self.levels = []
        # Waiting for a slave's answer: spin where every rank of this host has a core
        # of its own (measured at 512^2: p50 0.48 ms against 1.0 ms sleeping); sleep
        # where they share cores, or the spin takes the slaves' time (p50 7.4 ms).
        self.answer_sleep = 0.0 if local_ranks() <= len(os.sched_getaffinity(0)) else PATCH_POLL

    def fail(self, message, exit_code: int):
        """Nothing to relax (bad input, or no path): every rank is told and exits."""
        _send_config(self.comm, {"exit": exit_code, "error": message}, self.timeout)

    def solve(self, problem, initial: ExtField, solver: str, tol: float, max_sweeps: int,
              decomposition: str = "strips", check_every: int = 8, omega=None, blocks=None):
        """One field over every slave: ``solve_levels`` with one level, its result flat."""
        result, error = self.solve_levels([problem], [initial], solver, tol, max_sweeps,
                                          decomposition, check_every, omega, blocks)
        if error:
            return None, error
        result.update({k: v for k, v in result["levels"][0].items() if k != "ranks"})
        return result, None

    def solve_levels(self, problems, initials, solver: str, tol: float, max_sweeps: int,
                     decomposition: str = "strips", check_every: int = 8, omega=None,
                     blocks=None, sharing: str = "shared"):
        """Several fields (the anytime levels) relaxed at once; the slaves share them
        as ``sharing`` says (see ``assign_groups``).  Returns (result, None) or
        (None, error message)."""
        rnd, error = self.start_levels(problems, initials, solver, tol, max_sweeps, decomposition,
                                       check_every, omega, blocks, sharing)
        if error:
            return None, error
        while not rnd.poll():
            time.sleep(POLL)
        return rnd.result(), None

    def start_levels(self, problems, initials, solver: str, tol: float, max_sweeps: int,
                     decomposition: str = "strips", check_every: int = 8, omega=None,
                     blocks=None, sharing: str = "shared", persistent: bool = False):
        """Set the slaves relaxing the levels; returns (``Round``, None) or (None, error
        message).  ``persistent`` (the planner service): the slaves send each level as
        it finishes, stop early when told, and wait for another round afterwards; a
        level that cannot be decomposed is reported without ending the job."""
        comm = self.comm
        actives = [p.links_p[1:-1, 1:-1] != 0 for p in problems]
        groups = assign_groups([a.sum() for a in actives], self.slaves, sharing)
        self.levels = []
        for k, (p, active, group) in enumerate(zip(problems, actives, groups)):
            try:
                if decomposition == "blocks":
                    dims = blocks if len(group) == self.slaves else None
                    dec = Decomposition.blocks(active, len(group), dims)
                else:
                    dec = Decomposition.strips(active, len(group))
            except ValueError as e:
                msg = str(e) if len(problems) == 1 else \
                    f"level {k} ({p.shape[1]}x{p.shape[0]} cells): {e}; use fewer levels or ranks"
                if not persistent:
                    self.fail(msg, exit_code=1)
                return None, msg
            self.levels.append({"decomposition": dec, "depth": ghost_depth(solver, dec),
                                "group": group, "weights": p.weights})
        cfg = {"solver": solver, "tol": tol, "max_sweeps": max_sweeps, "check_every": check_every,
               "omega": omega, "timeout": self.timeout, "levels": self.levels, "exit": None,
               "persistent": persistent}
        t0 = time.perf_counter()
        _send_config(comm, cfg, self.timeout)
        from mpi4py import MPI
        comm.Split(MPI.UNDEFINED, 0)                     # the slaves' communicator: not ours
        sends = []
        for lv, p, init in zip(self.levels, problems, initials):
            dec, depth = lv["decomposition"], lv["depth"]
            for s, slave in enumerate(lv["group"]):
                for arr in (p.links_p, init.m, init.lev):
                    sends.append(comm.Isend(dec.block(arr, s, depth), dest=slave + 1, tag=TAG_BLOCK))
        wait(sends, self.timeout, "sending the blocks", sleep=POLL)
        status = np.zeros((self.slaves + 1, STATUS_BYTES), dtype=np.uint8)
        wait([comm.Igather(np.zeros(STATUS_BYTES, np.uint8), status, root=0)], self.timeout,
             "set-up status of the slaves", sleep=POLL)
        self.hosts = [socket.gethostname()] + [bytes(row[:HOST_BYTES]).rstrip(b"\0").decode(errors="replace")
                                               for row in status[1:]]
        bad = [(r, bytes(status[r, HOST_BYTES:]).rstrip(b"\0").decode(errors="replace"))
               for r in range(1, self.slaves + 1) if status[r, HOST_BYTES:].any()]
        go = np.array([0 if bad else 1], dtype=np.int64)
        wait([comm.Ibcast(go, root=0)], self.timeout, "go signal", sleep=POLL)
        if bad:
            rank, msg = bad[0]
            return None, f"rank {rank} on {self.hosts[rank]}: {msg}"
        return Round(self, t0, persistent), None

    def ping(self):
        """Between rounds of the service: tell the waiting slaves rank 0 is alive."""
        _send_config(self.comm, {"exit": None, "ping": True}, self.timeout)

    def owner(self, level: int, x: int, y: int) -> int:
        """The world rank of the slave that owns cell (x, y) of ``level``."""
        lv = self.levels[level]
        return lv["group"][lv["decomposition"].owner(x, y)] + 1

    def gradient(self, level: int, x: int, y: int):
        """Ask the slave owning cell (x, y) of ``level`` for log V and the
        steepest-descent step there."""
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



class Round:
    """The master's side of one relaxation of the levels, advanced by ``poll``
    without blocking (the planner service answers requests between polls):
    heartbeats, then the gathered fields, then the slaves' statistics.  In a
    persistent round each level also arrives on its own as soon as its slaves
    finish it (``arrived``), and the master may ask for the field around a cell
    (``patches``) or a whole level (``snapshot``) while the slaves relax."""

    def __init__(self, master, t0: float, persistent: bool = False):
        from mpi4py import MPI
        self.master, self.comm, self.t0 = master, master.comm, t0
        self.levels, self.slaves, self.timeout = master.levels, master.slaves, master.timeout
        self.persistent, self.ending, self.finished = persistent, False, False
        comm = self.comm
        self.gather, self.bufs = self._gathers()
        self.finals = np.zeros((self.slaves, FINAL_HEAD + FINAL_LEVEL * len(self.levels)))
        self.final_reqs = [comm.Irecv(self.finals[s], source=s + 1, tag=TAG_FINAL)
                           for s in range(self.slaves)]
        self.beats = dict.fromkeys(range(1, self.slaves + 1), 0)
        # one receive per slave: MPICH's ANY_SOURCE receives stalled across hosts
        self.heart = np.zeros((self.slaves + 1, 3))
        self.heart_reqs = {r: comm.Irecv(self.heart[r], source=r, tag=TAG_HEART) for r in self.beats}
        self.steps = 0                                  # the most steps any slave reported
        self.seen = {r: time.monotonic() for r in self.beats}
        self.done_gather = False
        self.cpu0, self.wall0 = time.process_time(), time.perf_counter()
        self.cpu = self.wall = None                     # rank 0's CPU while the slaves iterate
        self.stopped = set()
        self.early, self.arrived = {}, []              # level -> [(part, reqs, bufs)]; [(k, field, stats)]
        if persistent:
            for k, lv in enumerate(self.levels):
                parts = []
                for s, slave in enumerate(lv["group"]):
                    bufs = _part_buffers(lv["decomposition"], s)
                    reqs = [comm.Irecv(b, source=slave + 1, tag=TAG_EARLY + 3 * k + i)
                            for i, b in enumerate(bufs)]
                    parts.append((s, reqs, bufs))
                self.early[k] = parts
        self._MPI = MPI

    def _gathers(self):
        """One Igatherv pair per level (every rank takes part; non-holders send nothing)."""
        from mpi4py import MPI
        comm, reqs, bufs = self.comm, [], []
        for lv in self.levels:
            dec = lv["decomposition"]
            counts = [0] * (self.slaves + 1)
            for s, slave in enumerate(lv["group"]):
                r0, r1, c0, c1 = dec.extent(s)
                counts[slave + 1] = (r1 - r0) * (c1 - c0)
            displs = np.concatenate([[0], np.cumsum(counts)[:-1]]).tolist()
            m_flat = np.empty(sum(counts))
            lev_flat = np.empty(sum(counts), dtype=np.int16)
            reqs += [comm.Igatherv([np.empty(0), MPI.DOUBLE], [m_flat, counts, displs, MPI.DOUBLE], root=0),
                     comm.Igatherv([np.empty(0, np.int16), MPI.SHORT],
                                   [lev_flat, counts, displs, MPI.SHORT], root=0)]
            bufs.append((m_flat, lev_flat, counts, displs))
        return reqs, bufs

    def poll(self) -> bool:
        """Take what has arrived; True once the round is over (fields and statistics
        in).  Raises LostRank when a slave falls silent."""
        if self.finished:
            return True
        MPI, comm, now = self._MPI, self.comm, time.monotonic()
        for r, req in self.heart_reqs.items():
            while req.Test():
                self.seen[r] = now
                self.beats[r] += 1
                self.steps = max(self.steps, int(self.heart[r, 0]))
                if self.heart[r, 2]:
                    self.stopped.add(r)
                    if self.cpu is None and len(self.stopped) == self.slaves:   # all stop iterating
                        self.cpu = time.process_time() - self.cpu0
                        self.wall = time.perf_counter() - self.wall0
                req = self.heart_reqs[r] = comm.Irecv(self.heart[r], source=r, tag=TAG_HEART)
        for k in list(self.early):
            parts = self.early[k]
            if all(MPI.Request.Testall(reqs) for _, reqs, _ in parts):
                del self.early[k]
                dec = self.levels[k]["decomposition"]
                fld = _empty_field(dec.shape)
                for s, _, (m, lev, _) in parts:
                    _place(fld, dec, s, m, lev)
                stats = parts[0][2][2]
                self.arrived.append((k, fld, {"sweeps": int(stats[0]), "residual": float(stats[1]),
                                              "converged": bool(stats[2])}))
        if not self.done_gather and MPI.Request.Testall(self.gather):
            self.done_gather = True
            for r in self.seen:
                self.seen[r] = now
        if self.done_gather and not self.early and MPI.Request.Testall(self.final_reqs) \
                and all(self.beats[r] == int(self.finals[r - 1, 0]) for r in self.beats):
            self._close()                     # every heartbeat taken: none left queued
            return True
        silent = [r for r, t in self.seen.items() if now - t > 1.5 * self.timeout]
        if silent:
            raise LostRank(f"lost rank {', '.join(map(str, silent))} (no heartbeat)")
        return False

    def _close(self):
        self.finished = True
        if self.cpu is None:
            self.cpu = time.process_time() - self.cpu0
            self.wall = time.perf_counter() - self.wall0
        for req in self.heart_reqs.values():
            req.Cancel()
            req.Wait()

    def result(self) -> dict:
        loop = self.finals[:, 1]
        halo = np.zeros(self.slaves)
        levels = []
        for k, (lv, (m_flat, lev_flat, counts, displs)) in enumerate(zip(self.levels, self.bufs)):
            dec = lv["decomposition"]
            fld = _empty_field(dec.shape)
            for s, slave in enumerate(lv["group"]):
                r0, r1, c0, c1 = dec.extent(s)
                a, n = displs[slave + 1], counts[slave + 1]
                _place(fld, dec, s, m_flat[a:a + n].reshape(r1 - r0, c1 - c0),
                       lev_flat[a:a + n].reshape(r1 - r0, c1 - c0))
            rows = self.finals[lv["group"], FINAL_HEAD + FINAL_LEVEL * k:FINAL_HEAD + FINAL_LEVEL * (k + 1)]
            sweeps, residual, converged, omega = rows[0, :4]
            halo[lv["group"]] += rows[:, 5]
            levels.append({"field": fld, "sweeps": int(sweeps), "residual": float(residual),
                           "converged": bool(converged), "omega": float(omega),
                           "done_seconds": float(rows[:, 4].max()), "decomposition": dec,
                           "ranks": [s + 1 for s in lv["group"]]})
        steps = max(lv["sweeps"] for lv in levels)
        timing = {"sweep_seconds": float(loop.max() / max(steps, 1)),
                  "halo_fraction": float((halo / np.maximum(loop, 1e-12)).max()),
                  "master_cpu_fraction": self.cpu / max(self.wall, 1e-12),
                  "master_wall_seconds": self.wall}
        return {"levels": levels, "seconds": time.perf_counter() - self.t0, "timing": timing,
                "hosts": self.master.hosts}

    # -- the persistent round's commands ----------------------------------------------

    def _command(self, rank: int, cmd: int, x: int = 0, y: int = 0, level: int = 0):
        self.comm.Send(np.array([cmd, x, y, level], dtype=np.int64), dest=rank, tag=TAG_CMD)

    def patches(self, cells) -> list:
        """For each (level, x, y): the 3x3 cells of the padded field centred on the
        cell's padded position, as (m, lev), and the level's (sweeps, residual), from
        the slave that owns it, answered after the sweep it is in."""
        replies, reqs = [], []
        for k, x, y in cells:          # receives first: a slave's blocking Send must find them
            rank = self.master.owner(k, x, y)
            buf = np.zeros(PATCH_DOUBLES)
            reqs.append(self.comm.Irecv(buf, source=rank, tag=TAG_REPLY))
            replies.append(buf)
            self._command(rank, CMD_PATCH, x, y, k)
        wait(reqs, self.timeout, "lost rank (field patch request)", sleep=self.master.answer_sleep)
        return [(b[:9].reshape(3, 3).copy(), b[9:18].reshape(3, 3).astype(np.int16),
                 int(b[18]), float(b[19])) for b in replies]

    def snapshot(self, level: int) -> ExtField:
        """The whole level as its slaves hold it now (each part after its own sweep)."""
        lv = self.levels[level]
        dec, parts, reqs = lv["decomposition"], [], []
        for s, slave in enumerate(lv["group"]):
            m, lev, _ = _part_buffers(dec, s)
            reqs += [self.comm.Irecv(m, source=slave + 1, tag=TAG_SNAP),
                     self.comm.Irecv(lev, source=slave + 1, tag=TAG_SNAP)]
            parts.append((s, m, lev))
            self._command(slave + 1, CMD_SNAPSHOT, 0, 0, level)
        wait(reqs, self.timeout, "lost rank (field snapshot)", sleep=self.master.answer_sleep)
        fld = _empty_field(dec.shape)
        for s, m, lev in parts:
            _place(fld, dec, s, m, lev)
        return fld

    def end(self):
        """Ask every slave to stop relaxing: each level ends at its next check."""
        if not self.ending and not self.finished:
            self.ending = True
            for r in range(1, self.slaves + 1):
                self._command(r, CMD_END)

    def release(self):
        """After the round: the slaves go back to wait for the next configuration."""
        for r in range(1, self.slaves + 1):
            self._command(r, CMD_STOP)


def _part_buffers(dec, s):
    """Receive buffers for part s of a level: m, lev and (sweeps, residual, converged)."""
    r0, r1, c0, c1 = dec.extent(s)
    return np.empty((r1 - r0, c1 - c0)), np.empty((r1 - r0, c1 - c0), dtype=np.int16), np.zeros(3)


def _empty_field(shape) -> ExtField:
    h, w = shape
    return ExtField(np.zeros((h + 2, w + 2)), np.zeros((h + 2, w + 2), dtype=np.int16))


def _place(fld: ExtField, dec, s: int, m, lev):
    r0, r1, c0, c1 = dec.extent(s)
    fld.m[r0 + 1:r1 + 1, c0 + 1:c1 + 1] = m
    fld.lev[r0 + 1:r1 + 1, c0 + 1:c1 + 1] = lev


# ------------------------------------------------------------------ slave

def _nothing():
    pass


class LevelBlock:
    """A slave's strip or block of one level: the local arrays, their halos, one sweep."""

    def __init__(self, world, comm, lv: dict, part: int, timeout: float):
        self.world, self.comm, self.part, self.timeout = world, comm, part, timeout
        self.dec = lv["decomposition"]
        self.depth = lv["depth"]
        self.weights = lv["weights"]
        self.group = lv["group"]
        r0, r1, c0, c1 = self.dec.extent(part)
        self.origin = (r0 + 1 - self.depth, c0)   # padded coordinates of the block's [0, 0]
        shape = (r1 - r0 + 2 * self.depth, c1 - c0 + 2)
        self.links = np.empty(shape, dtype=np.uint8)
        m = np.empty(shape)
        lev = np.empty(shape, dtype=np.int16)
        reqs = [world.Irecv(a, source=0, tag=TAG_BLOCK) for a in (self.links, m, lev)]
        wait(reqs, timeout, "lost rank 0 (no block)")
        self.fld = ExtField(m, lev)
        self.regions = self._strip_regions() if self.depth == 2 else self._regions()
        self.sweeps, self.converged, self.residual = 0, False, math.inf
        self.done, self.done_seconds, self.gap = False, 0.0, 0.0

    def _rank(self, part):
        """The world rank of a part of this level (for messages naming a lost rank)."""
        return self.group[part] + 1

    def _strip_regions(self):
        """Views for ``_strip_sweep`` (two ghost rows; own rows 2..h+1): the edge
        views for the first half-sweep reach one ghost row in, those for the second
        cover the two own rows on each side that the exchange sends."""
        h, w = self.links.shape[0] - 4, self.links.shape[1] - 2
        north = self.dec.neighbour(self.part, -1, 0) is not None
        south = self.dec.neighbour(self.part, 1, 0) is not None
        cols = slice(0, w + 2)
        lo, hi = (4 if north else 2), (h - 1 if south else h + 1)
        first = ([(slice(0, 5), cols)] if north else []) + ([(slice(h - 1, h + 4), cols)] if south else [])
        second = ([(slice(1, 5), cols)] if north else []) + ([(slice(h - 1, h + 3), cols)] if south else [])
        inner = [(slice(lo - 1, hi + 2), cols)]
        return first, second, inner

    def _regions(self):
        """Views of the block: the cells next to a neighbour (they need fresh ghosts)
        and the inner rest (relaxed while the halo is in flight).  Each view is a
        block with a one-cell rim, as the kernels expect."""
        h, w = self.links.shape[0] - 2, self.links.shape[1] - 2
        nb = lambda di, dj: self.dec.neighbour(self.part, di, dj) is not None  # noqa: E731
        north = nb(-1, 0) or nb(-1, -1) or nb(-1, 1)
        south = nb(1, 0) or nb(1, -1) or nb(1, 1)
        west, east = nb(0, -1), nb(0, 1)
        i_lo, i_hi = (2 if north else 1), (h - 1 if south else h)
        j_lo, j_hi = (2 if west else 1), (w - 1 if east else w)
        edge = []
        if north:
            edge.append((slice(0, 3), slice(0, w + 2)))
        if south and (h >= 2 or not north):
            edge.append((slice(h - 1, h + 2), slice(0, w + 2)))
        if west and i_lo <= i_hi:
            edge.append((slice(i_lo - 1, i_hi + 2), slice(0, 3)))
        if east and i_lo <= i_hi and (w >= 2 or not west):
            edge.append((slice(i_lo - 1, i_hi + 2), slice(w - 1, w + 2)))
        inner = [(slice(i_lo - 1, i_hi + 2), slice(j_lo - 1, j_hi + 2))]
        return edge, inner

    def _offset(self, view):
        return self.origin[0] + view[0].start, self.origin[1] + view[1].start

    # -- one sweep of each solver --------------------------------------------------

    def begin(self, kb, solver: str, omega):
        from ..convergence import AdaptiveOmega
        self.kb, self.solver = kb, solver
        if solver == "jacobi":
            self.spare = self.fld.copy()
            self.halos = {id(self.fld): Halo(self.comm, self.dec, self.part,
                                             [self.fld.m, self.fld.lev], self.timeout),
                          id(self.spare): Halo(self.comm, self.dec, self.part,
                                               [self.spare.m, self.spare.lev], self.timeout)}
        else:
            self.halos = {0: Halo(self.comm, self.dec, self.part, [self.fld.m, self.fld.lev],
                                  self.timeout, self.depth)}
        self.adapt = AdaptiveOmega(fixed=1.0 if solver == "rbgs" else omega)

    def halo(self) -> Halo:
        return self.halos[id(self.fld)] if self.solver == "jacobi" else self.halos[0]

    def sweep(self, between=_nothing) -> float:
        """One sweep; ``between()`` runs between its Gauss-Seidel passes (the slave
        answers the master there, so a request waits for a pass, not a sweep)."""
        if self.solver == "jacobi":
            src, dst = self.fld, self.spare
            gap = self._jacobi_sweep(src, dst, self.halos[id(src)])
            self.fld, self.spare = dst, src
        elif self.depth == 2:
            gap = self._strip_sweep(self.halos[0], self.adapt.omega, between)
        else:
            gap = self._colour_sweep(self.halos[0], self.adapt.omega, between)
        self.sweeps += 1
        return gap

    def _colour_sweep(self, halo, omega, between):
        """Gauss-Seidel/SOR in colour order.  Strips swap ghost rows after each
        half-sweep (a row parity: two colours, see ``half_sweep``); blocks after each
        of the four colours, since a block's side neighbours hold same-row cells."""
        edge, inner = self.regions
        m, lev, links = self.fld.m, self.fld.lev, self.links
        we, wd = self.weights
        if self.dec.dims[1] == 1:
            steps = [(self.kb.half_sweep, parity) for parity in (0, 1)]
        else:
            steps = [(self.kb.colour_pass, colour) for colour in range(4)]
        gap = 0.0
        for kernel, which in steps:
            for v in edge:
                gap = max(gap, kernel(m[v], lev[v], links[v], which, we, wd, omega, *self._offset(v)))
            halo.start()
            for v in inner:
                gap = max(gap, kernel(m[v], lev[v], links[v], which, we, wd, omega, *self._offset(v)))
            halo.finish(self._rank)
            between()
        return gap

    def _strip_sweep(self, halo, omega, between):
        """Strip Gauss-Seidel/SOR with one exchange a sweep.  The first half-sweep also
        relaxes the first ghost row on each side: it has the same inputs there as on
        the neighbour that owns it, so it gets the same bits, and the second
        half-sweep then needs no fresh ghosts.  The exchange of the two edge rows runs
        while the inner rows finish this sweep and start the next one."""
        first, second, inner = self.regions
        m, lev, links = self.fld.m, self.fld.lev, self.links
        we, wd = self.weights
        hs = self.kb.half_sweep

        def run(views, parity):
            g = 0.0
            for v in views:
                g = max(g, hs(m[v], lev[v], links[v], parity, we, wd, omega, *self._offset(v)))
            return g

        gap = run(inner, 0)
        between()
        if halo.pending:
            halo.finish(self._rank)
        gap = max(gap, run(first, 0), run(second, 1))
        halo.start()
        between()
        return max(gap, run(inner, 1))

    def _jacobi_sweep(self, src, dst, halo):
        edge, inner = self.regions
        we, wd = self.weights
        halo.start()
        gap = 0.0
        for v in inner:
            gap = max(gap, self.kb.jacobi(src.m[v], src.lev[v], dst.m[v], dst.lev[v],
                                          self.links[v], we, wd))
        halo.finish(self._rank)
        for v in edge:
            gap = max(gap, self.kb.jacobi(src.m[v], src.lev[v], dst.m[v], dst.lev[v],
                                          self.links[v], we, wd))
        return gap

    # -- convergence ---------------------------------------------------------------

    def _allmax(self, *values: float) -> np.ndarray:
        from mpi4py import MPI
        out = np.zeros(len(values))
        req = self.comm.Iallreduce(np.array(values, dtype=float), out, op=MPI.MAX)
        wait([req], self.timeout, "lost rank (residual reduction)")
        return out

    def check(self, gap: float, cfg: dict, since: float, every: int, stop: bool = False):
        """The reduced gap of the last sweep; the true residual once it is under tol.
        Every part of the level takes the same decision (the values are reduced); a
        stop asked of any part (the service's new round) ends the level on all."""
        from ..convergence import log_gap
        raw, stop_any = self._allmax(gap, float(stop))
        g = log_gap(float(raw))
        self.adapt.observe(math.expm1(g) if math.isfinite(g) else math.inf, sweeps=every)
        self.residual = g
        if g < cfg["tol"]:
            self.residual = self.true_residual()
            self.converged = self.residual < cfg["tol"]
        if self.converged or self.sweeps >= cfg["max_sweeps"] or stop_any:
            self.done, self.done_seconds = True, time.perf_counter() - since
        return g

    def true_residual(self) -> float:
        from ..convergence import log_gap
        halo = self.halo()
        if halo.pending:
            halo.finish(self._rank)
        halo.exchange(self._rank)
        we, wd = self.weights
        local = self.kb.residual(self.fld.m, self.fld.lev, self.links, we, wd)
        return log_gap(float(self._allmax(local)[0]))

    def end(self):
        for h in self.halos.values():
            if h.pending:
                h.finish(self._rank)
            h.free()

    def halo_seconds(self) -> float:
        return sum(h.seconds for h in self.halos.values())

    def own(self):
        """The owned cells (no ghosts), contiguous, for the gather."""
        own = (slice(self.depth, -self.depth), slice(1, -1))
        return np.ascontiguousarray(self.fld.m[own]), np.ascontiguousarray(self.fld.lev[own])

    def patch(self, x, y) -> np.ndarray:
        """m and lev of the 3x3 padded cells around cell (x, y), then sweeps and
        residual: what the master needs for the vector there (``Level.vector``)."""
        i, j = y + 1 - self.origin[0], x + 1 - self.origin[1]
        out = np.empty(PATCH_DOUBLES)
        out[:9] = self.fld.m[i - 1:i + 2, j - 1:j + 2].ravel()
        out[9:18] = self.fld.lev[i - 1:i + 2, j - 1:j + 2].ravel()
        out[18:] = (self.sweeps, self.residual)
        return out

    def gradient(self, x, y):
        i, j = y + 1 - self.origin[0], x + 1 - self.origin[1]
        m, lev = self.fld.m, self.fld.lev

        def logv(a, b):
            return math.log(m[a, b]) + lev[a, b] * LEVEL_BITS * LN2 if m[a, b] > 0 else -math.inf

        here = logv(i, j)
        best, step = 0.0, (0.0, 0.0)
        for k in range(8):
            if (self.links[i, j] >> k) & 1:
                slope = (logv(i + DI[k], j + DJ[k]) - here) / STEP[k]
                if slope > best:
                    best, step = slope, (DJ[k] / STEP[k], DI[k] / STEP[k])
        return np.array([here, step[0], step[1]])


class Slave:
    """A slave rank: its blocks of the levels it holds, heartbeats, the master's commands."""

    def __init__(self, comm, slaves, cfg):
        from mpi4py import MPI
        self.world, self.cfg = comm, cfg
        self.timeout = cfg["timeout"]
        me = comm.Get_rank() - 1
        self.blocks = {}                                # level index -> LevelBlock
        for k, lv in enumerate(cfg["levels"]):
            inside = me in lv["group"]
            sub = slaves.Split(0 if inside else MPI.UNDEFINED, me)
            if not inside:
                continue
            # the level's slaves as a Cartesian grid (strips: n x 1); no reordering, so
            # a slave's grid rank is its part number and Decomposition.neighbour holds
            cart = sub.Create_cart(list(lv["decomposition"].dims), periods=[False, False],
                                   reorder=False)
            sub.Free()
            self.blocks[k] = LevelBlock(comm, cart, lv, lv["group"].index(me), self.timeout)
        slaves.Free()
        self.heart = np.zeros((HEART_SLOTS, 3))        # steps, gap, done
        self.heart_reqs = [None] * HEART_SLOTS
        self.beats = 0
        self.last_beat = -math.inf
        self.cmd = np.zeros(4, dtype=np.int64)
        self.cmd_req = None
        self.persistent = cfg.get("persistent", False)
        self.ending = False                             # the master asked to end the round
        self.early = []                                 # (requests, buffers) of finished levels

    def prepare(self):
        """The set-up that may fail on this host; reported to the master before any sweep."""
        self.kb = warm_kernels(*self.cfg["levels"][0]["weights"])
        self.cmd_req = self.world.Irecv(self.cmd, source=0, tag=TAG_CMD)

    def free(self):
        for b in self.blocks.values():
            b.comm.Free()

    # -- the loop ------------------------------------------------------------------

    def _beat(self, steps, gap, done):
        """Tell rank 0 we are alive, at most every HEART_INTERVAL s, without waiting
        for it.  Rank 0 takes messages only when it wakes from its polling sleep, and
        while a message to it is pending MPICH holds back this rank's halo messages
        too (measured: ~1 ms per heartbeat), so heartbeats must be rare.  With every
        slot in flight a beat is skipped; the last one (done) always goes."""
        now = time.monotonic()
        if not done and now - self.last_beat < min(HEART_INTERVAL, self.timeout / 10):
            return
        self.last_beat = now
        free = next((k for k, r in enumerate(self.heart_reqs) if r is None or r.Test()), None)
        if free is None:
            if not done:
                return
            wait(self.heart_reqs[:1], self.timeout, "lost rank 0 (heartbeat)")
            free = 0
        self.heart[free] = (steps, gap, float(done))
        self.heart_reqs[free] = self.world.Isend(self.heart[free], dest=0, tag=TAG_HEART)
        self.beats += 1

    def _answer(self):
        self._serve(block=False)

    def _serve(self, block: bool):
        """Answer the master's commands; returns False on STOP."""
        deadline = time.monotonic() + self.timeout
        while True:
            if self.cmd_req.Test():
                cmd, x, y, level = (int(v) for v in self.cmd)
                if cmd == CMD_STOP:
                    return False
                if cmd == CMD_END:
                    self.ending = True
                elif cmd == CMD_PATCH:
                    self.world.Send(self.blocks[level].patch(x, y), dest=0, tag=TAG_REPLY)
                elif cmd == CMD_SNAPSHOT:
                    for a in self.blocks[level].own():
                        self.world.Send(a, dest=0, tag=TAG_SNAP)
                else:
                    self.world.Send(self.blocks[level].gradient(x, y), dest=0, tag=TAG_REPLY)
                self.cmd_req = self.world.Irecv(self.cmd, source=0, tag=TAG_CMD)
                continue
            if not block:
                return True
            if time.monotonic() > deadline:
                raise LostRank("lost rank 0 (no command)")
            time.sleep(POLL)

    def run(self):
        """Every step, one sweep of each unfinished level held, coarsest first; each
        level checks its residual every ``check_every`` of its sweeps and stops when
        converged or out of sweeps."""
        cfg = self.cfg
        every = max(1, cfg["check_every"])
        order = [self.blocks[k] for k in sorted(self.blocks, reverse=True)]
        for b in order:
            b.begin(self.kb, cfg["solver"], cfg["omega"])
            b.done = cfg["max_sweeps"] <= 0
            if b.done and self.persistent:
                self._send_level(b)
        rank = self.world.Get_rank()
        steps = 0
        t0 = time.perf_counter()
        while not all(b.done for b in order):
            _fault(rank, "sweep", steps)
            for b in order:
                if not b.done:
                    b.gap = b.sweep(self._answer)
            steps += 1
            checked, gaps = False, [0.0]
            for b in order:
                if b.done or (b.sweeps % every and b.sweeps < cfg["max_sweeps"]):
                    continue
                gaps.append(b.check(b.gap, cfg, t0, every, stop=self.ending))
                checked = True
                if b.done and self.persistent:
                    self._send_level(b)
            if checked:
                self._beat(steps, max(gaps), all(b.done for b in order))
        loop_seconds = time.perf_counter() - t0
        for k in sorted(self.blocks):               # the same level order on every rank
            b = self.blocks[k]
            if not b.converged:
                b.residual = b.true_residual()
            b.end()
        self._finish(loop_seconds)

    def _send_level(self, b):
        """A persistent round: the finished level's part goes to the master at once."""
        k = next(k for k, blk in self.blocks.items() if blk is b)
        bufs = (*b.own(), np.array([b.sweeps, b.residual, float(b.converged)]))
        reqs = [self.world.Isend(a, dest=0, tag=TAG_EARLY + 3 * k + i) for i, a in enumerate(bufs)]
        self.early.append((reqs, bufs))

    def _finish(self, loop_seconds):
        from mpi4py import MPI
        reqs = [r for rs, _ in self.early for r in rs]
        for k in range(len(self.cfg["levels"])):   # every rank joins every level's gather
            if k in self.blocks:
                m, lev = self.blocks[k].own()
            else:
                m, lev = np.empty(0), np.empty(0, dtype=np.int16)
            reqs += [self.world.Igatherv([m, MPI.DOUBLE], None, root=0),
                     self.world.Igatherv([lev, MPI.SHORT], None, root=0)]
        wait(reqs, self.timeout, "lost rank 0 (field gather)")
        wait([r for r in self.heart_reqs if r is not None], self.timeout, "lost rank 0 (heartbeat)")
        final = np.zeros(FINAL_HEAD + FINAL_LEVEL * len(self.cfg["levels"]))
        final[:FINAL_HEAD] = (self.beats, loop_seconds)
        for k, b in self.blocks.items():
            at = FINAL_HEAD + FINAL_LEVEL * k
            final[at:at + FINAL_LEVEL] = (b.sweeps, b.residual, float(b.converged), b.adapt.omega,
                                          b.done_seconds, b.halo_seconds())
        self.world.Send(final, dest=0, tag=TAG_FINAL)
        self._serve(block=True)
        self.free()


def warm_kernels(we: float = 1.0, wd: float = 1.0):
    """The numba kernels, with every specialisation the loop uses loaded (or
    compiled), contiguous and strided views alike, so that no rank starts late and
    stalls its neighbours.  Cheap once loaded in this process."""
    kb = get_backend("numba")
    m, lev = np.ones((5, 5)), np.zeros((5, 5), dtype=np.int16)
    links = np.zeros((5, 5), dtype=np.uint8)
    for v in ((slice(0, 5), slice(0, 5)), (slice(0, 5), slice(0, 3))):
        kb.colour_pass(m[v], lev[v], links[v], 0, we, wd, 1.0, 0, 0)
        kb.half_sweep(m[v], lev[v], links[v], 0, we, wd, 1.0, 0, 0)
        kb.jacobi(m[v], lev[v], m.copy()[v], lev.copy()[v], links[v], we, wd)
    kb.residual(m, lev, links, we, wd)
    return kb


def slave_main(timeout: float, persistent: bool = False) -> int:
    """Everything a slave rank does; returns its exit status.  ``persistent`` (the
    planner service): one round after another until rank 0 says exit; between
    rounds rank 0 pings, so a silent rank 0 still ends the job."""
    comm = world()
    try:
        if persistent:
            try:
                warm_kernels()         # now, not in the first round, which the service waits for
            except (ValueError, OSError, MemoryError):
                pass                   # the round's own set-up reports it
        while True:
            cfg = _recv_config(comm, max(timeout, SETUP_TIMEOUT))
            if cfg["exit"] is not None:
                return cfg["exit"]                     # rank 0 says why
            if cfg.get("ping"):
                continue
            code = _slave_round(comm, cfg)
            if not persistent:
                return code
    except LostRank as e:
        abort(comm, f"rank {comm.Get_rank()}: {e}")
        return 3
    except Exception:                                  # a bug: say where, end the job now
        traceback.print_exc()
        abort(comm, f"rank {comm.Get_rank()}: internal error (traceback above)", code=4)
        return 4


def _slave_round(comm, cfg) -> int:
    """One configuration's relaxation: set up, report, relax, finish; 1 if some
    slave could not start (rank 0 says why)."""
    slaves = comm.Split(1, comm.Get_rank())
    status = np.zeros(STATUS_BYTES, dtype=np.uint8)
    host = socket.gethostname().encode()[:HOST_BYTES]
    status[:len(host)] = np.frombuffer(host, dtype=np.uint8)
    slave = Slave(comm, slaves, cfg)                   # receives its block first, so
    try:                                               # the master's sends complete
        _fault(comm.Get_rank(), "setup")
        slave.prepare()
    except (ValueError, OSError, MemoryError) as e:
        msg = (str(e) or type(e).__name__).encode()[:STATUS_BYTES - HOST_BYTES]
        status[HOST_BYTES:HOST_BYTES + len(msg)] = np.frombuffer(msg, dtype=np.uint8)
    wait([comm.Igather(status, None, root=0)], cfg["timeout"], "lost rank 0 (set-up)")
    go = np.zeros(1, dtype=np.int64)
    wait([comm.Ibcast(go, root=0)], cfg["timeout"], "lost rank 0 (go signal)", sleep=POLL)
    if not go[0]:                                      # some slave could not start
        if slave.cmd_req is not None:
            slave.cmd_req.Cancel()
            slave.cmd_req.Wait()
        slave.free()
        return 1
    slave.run()
    return 0
