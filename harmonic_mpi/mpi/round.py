"""The master's side of one relaxation of the levels (a *round*), and what it
gives back: ``RoundResult`` (per level a ``LevelResult``), the levels that arrive
early in the service's rounds (``Arrival``) and the 3x3 patches around a cell
(``Patch``)."""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..field import ExtField
from .decomposition import Decomposition
from .guard import LostRank, wait
from .balance import LOG_ENTRIES, LOG_WIDTH
from .tags import TAG_BALANCE, TAG_CMD, TAG_EARLY, TAG_FINAL, TAG_HEART, TAG_REPLY, TAG_SNAP
from .wire import (CMD_END, CMD_PATCH, CMD_SNAPSHOT, CMD_STOP, PATCH_DOUBLES, final_buffer,
                   final_record)


@dataclass
class LevelResult:
    """One level at the end of a round; ``done_seconds``: from the slaves' first
    sweep until the level finished (the slowest slave holding it)."""
    field: ExtField
    sweeps: int
    residual: float
    converged: bool
    omega: float
    done_seconds: float
    decomposition: Decomposition
    ranks: list
    balance: Balance | None = None
    relaxed: int = 0              # multigrid: coarse levels relaxed on the slaves


@dataclass
class Balance:
    """How a level's work followed the slaves' speeds (the CLI's ``balance``):
    per slave holding it, its share of the relaxing cells at the end and its rate
    over the loop (cells per kernel second); ``log``: each exchange of the rates
    (seconds into the loop, the unix time, the level's sweeps, whether the cuts
    moved, the cuts, the rates)."""
    mode: str
    ranks: list
    shares: list
    rates: list
    calibrated: list | None
    repartitions: int
    move_seconds: float
    log: list
    loop_end_unix: float | None = None           # when the level's loop ended (with a log)
    asked: int = 0                               # multigrid: moves asked of rank 0 (some dropped)

    def fields(self) -> dict:
        return {"mode": self.mode, "ranks": self.ranks, "shares": self.shares, "rates": self.rates,
                "calibrated_rates": self.calibrated, "repartitions": self.repartitions,
                "move_seconds": self.move_seconds, "loop_end_unix": self.loop_end_unix,
                "moves_asked": self.asked,
                "log": [{"t": t, "unix": unix, "sweeps": sweeps, "moved": moved, "cuts": cuts,
                         "rates": rates} for t, unix, sweeps, moved, cuts, rates in self.log]}


@dataclass
class Timing:
    """Where the time went (the CLI's ``timing``)."""
    sweep_seconds: float          # the slowest slave's loop time / steps
    halo_fraction: float          # the largest share of a slave's loop spent in the halo
    coarse_fraction: float        # multigrid: the largest share in the coarse gather/solve/scatter
    master_cpu_fraction: float    # rank 0's CPU / wall time while the slaves iterate
    master_wall_seconds: float


@dataclass
class RoundResult:
    levels: list                  # LevelResult, finest first
    seconds: float                # from the set-up until the result
    timing: Timing
    hosts: list                   # rank 0's host, then each slave's


@dataclass
class Arrival:
    """A level of a persistent round, whole, as soon as its slaves finished it."""
    level: int
    field: ExtField
    sweeps: int
    residual: float
    converged: bool


@dataclass
class Patch:
    """The 3x3 cells of the padded field around a cell, and the level's progress."""
    m: np.ndarray
    lev: np.ndarray
    sweeps: int
    residual: float


class Round:
    """One relaxation of the levels, advanced by ``poll`` without blocking (the
    planner service answers requests between polls): heartbeats, then the gathered
    fields, then the slaves' statistics.  In a persistent round each level also
    arrives on its own as soon as its slaves finish it (``arrived``), and the master
    may ask for the field around a cell (``patches``) or a whole level
    (``snapshot``) while the slaves relax."""

    def __init__(self, master, t0: float, persistent: bool = False):
        from mpi4py import MPI
        self.master, self.comm, self.t0 = master, master.comm, t0
        self.levels, self.slaves, self.timeout = master.levels, master.slaves, master.timeout
        self.persistent, self.ending, self.finished = persistent, False, False
        comm = self.comm
        self.gather, self.bufs = self._gathers()
        self.finals = np.zeros(self.slaves, dtype=final_record(len(self.levels)))
        self.final_reqs = [comm.Irecv(final_buffer(self.finals[s:s + 1]), source=s + 1, tag=TAG_FINAL)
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
        self.logs = {}                                  # level -> (request, buffer): balance logs
        for k, lv in enumerate(self.levels):
            if lv.line_cells:
                buf = np.zeros(1 + LOG_ENTRIES * LOG_WIDTH(len(lv.group)))
                self.logs[k] = (comm.Irecv(buf, source=lv.group[0] + 1, tag=TAG_BALANCE + 8 * k), buf)
        self.early = {}                                 # level -> [(part, reqs, bufs)]
        self.arrived: list[Arrival] = []                # taken by the caller
        if persistent:
            for k, lv in enumerate(self.levels):
                parts = []
                for s, slave in enumerate(lv.group):
                    bufs = _part_buffers(lv.decomposition, s)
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
            counts = [0] * (self.slaves + 1)
            for s, slave in enumerate(lv.group):
                r0, r1, c0, c1 = lv.decomposition.extent(s)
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
        if self.master.replanner is not None:
            self.master.replanner.poll()         # a level's new cuts: its parts wait for them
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
                dec = self.levels[k].decomposition
                fld = _empty_field(dec.shape)
                for s, _, (m, lev, _) in parts:
                    _place(fld, dec, s, m, lev)
                stats = parts[0][2][2]
                self.arrived.append(Arrival(k, fld, int(stats[0]), float(stats[1]), bool(stats[2])))
        if not self.done_gather and MPI.Request.Testall(self.gather):
            self.done_gather = True
            for r in self.seen:
                self.seen[r] = now
        if self.done_gather and not self.early and MPI.Request.Testall(self.final_reqs) \
                and MPI.Request.Testall([req for req, _ in self.logs.values()]) \
                and all(self.beats[r] == int(self.finals["beats"][r - 1]) for r in self.beats):
            self._close()                     # every heartbeat taken: none left queued
            return True
        silent = [r for r, t in self.seen.items() if now - t > 1.5 * self.timeout]
        if silent:
            raise LostRank(f"lost rank {', '.join(map(str, silent))} (no heartbeat)")
        return False

    def _close(self):
        self.finished = True
        if self.master.replanner is not None:
            self.master.replanner.close()
        if self.cpu is None:
            self.cpu = time.process_time() - self.cpu0
            self.wall = time.perf_counter() - self.wall0
        for req in self.heart_reqs.values():
            req.Cancel()
            req.Wait()

    def result(self) -> RoundResult:
        """The gathered levels and the slaves' statistics (after ``poll`` said over)."""
        loop = self.finals["loop_seconds"]
        balances = self.balances()
        halo = np.zeros(self.slaves)
        coarse = np.zeros(self.slaves)
        levels = []
        for k, (lv, (m_flat, lev_flat, counts, displs)) in enumerate(zip(self.levels, self.bufs)):
            dec = lv.decomposition
            fld = _empty_field(dec.shape)
            for s, slave in enumerate(lv.group):
                r0, r1, c0, c1 = dec.extent(s)
                a, n = displs[slave + 1], counts[slave + 1]
                _place(fld, dec, s, m_flat[a:a + n].reshape(r1 - r0, c1 - c0),
                       lev_flat[a:a + n].reshape(r1 - r0, c1 - c0))
            rows = self._rows(k)
            first = rows[0]
            halo[lv.group] += rows["halo_seconds"]
            coarse[lv.group] += rows["coarse_seconds"]
            levels.append(LevelResult(fld, int(first["sweeps"]), float(first["residual"]),
                                      bool(first["converged"]), float(first["omega"]),
                                      float(rows["done_seconds"].max()), dec, lv.ranks, balances[k],
                                      lv.relaxed))
        steps = max(lv.sweeps for lv in levels)
        timing = Timing(float(loop.max() / max(steps, 1)),
                        float((halo / np.maximum(loop, 1e-12)).max()),
                        float((coarse / np.maximum(loop, 1e-12)).max()),
                        self.cpu / max(self.wall, 1e-12), self.wall)
        return RoundResult(levels, time.perf_counter() - self.t0, timing, self.master.hosts)

    def _rows(self, k: int) -> np.ndarray:
        """Level k's ``FINAL_LEVEL`` records, from the final words of the slaves holding it."""
        return self.finals["levels"][self.levels[k].group, k]

    def balances(self) -> list:
        """Each level's ``Balance`` (None without one), after the round; the finest
        level's rates are what the next round's strips follow."""
        return [self._balance(k, lv, self._rows(k)) for k, lv in enumerate(self.levels)]

    def _balance(self, k, lv, rows):
        mode = self.master.balance_mode
        if mode == "none":
            return None
        cells = rows["cells"]
        log, end = [], None
        if k in self.logs:
            buf, parts = self.logs[k][1], len(lv.group)
            width = LOG_WIDTH(parts)
            for row in buf[1:1 + int(buf[0]) * width].reshape(-1, width):
                if row[3] < 0:                   # the loop's end
                    end = float(row[1])
                    continue
                log.append((float(row[0]), float(row[1]), int(row[2]), bool(row[3]),
                            [int(c) for c in row[4:5 + parts]], [float(r) for r in row[5 + parts:]]))
        rates = [float(r) for r in rows["rate"]]
        if k == 0 and all(r > 0 for r in rates) and len(lv.group) == self.slaves:
            self.master.rates = rates
        cal = self.master.calibrated
        return Balance(mode, lv.ranks, [float(c / max(cells.sum(), 1)) for c in cells], rates,
                       [cal[s] for s in lv.group] if cal else None, int(rows["moves"].max()),
                       float(rows["migrate_seconds"].max()), log, end,
                       self.master.replanner.asked.get(k, 0) if self.master.replanner else 0)

    # -- the persistent round's commands ----------------------------------------------

    def _command(self, rank: int, cmd: int, x: int = 0, y: int = 0, level: int = 0):
        self.comm.Send(np.array([cmd, x, y, level], dtype=np.int64), dest=rank, tag=TAG_CMD)

    def patches(self, cells) -> list:
        """For each (level, x, y): the ``Patch`` centred on the cell's padded
        position, from the slave that owns it, answered after the sweep it is in."""
        replies, reqs = [], []
        for k, x, y in cells:          # receives first: a slave's blocking Send must find them
            rank = self.master.owner(k, x, y)
            buf = np.zeros(PATCH_DOUBLES)
            reqs.append(self.comm.Irecv(buf, source=rank, tag=TAG_REPLY))
            replies.append(buf)
            self._command(rank, CMD_PATCH, x, y, k)
        wait(reqs, self.timeout, "lost rank (field patch request)", sleep=self.master.answer_sleep)
        return [Patch(b[:9].reshape(3, 3).copy(), b[9:18].reshape(3, 3).astype(np.int16),
                      int(b[18]), float(b[19])) for b in replies]

    def snapshot(self, level: int) -> ExtField:
        """The whole level as its slaves hold it now (each part after its own sweep)."""
        lv = self.levels[level]
        dec, parts, reqs = lv.decomposition, [], []
        for s, slave in enumerate(lv.group):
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
