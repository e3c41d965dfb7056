"""A slave's strip or block of one level: its arrays with ghost cells, the halo
exchange with the neighbours, one sweep of each solver (Jacobi, Gauss-Seidel in
colour order, SOR), the convergence check reduced over the level's slaves, and
the answers to the master about its cells (patch, gradient)."""
from __future__ import annotations

import math
import time
from collections import deque

import numpy as np

from ..convergence import AdaptiveOmega, StopRule, log_gap
from ..descent import best_step
from ..field import log_of
from ..field import ExtField
from ..kernels.layout import DI, DJ, STEP
from .balance import (DRIFT, LOG_ENTRIES, LOG_WIDTH, MG_DRIFT, WINDOWS_KEPT, RateMeter, damp_reversals,
                      leans_alike, move_ways, neighbour_cuts, strip_estimate, worth_moving)
from .balance_trace import trace_window
from .config import JobConfig, LevelConfig
from .decomposition import Decomposition
from . import guard
from .guard import wait
from .halo import Halo
from .tags import TAG_BLOCK, TAG_MIGRATE
from .wire import PATCH_DOUBLES, SLAVE_POLL, SLAVE_SPIN


MIN_ROWS = 4          # a strip keeps two ghost rows' worth of rows (``ghost_depth``)


def _nothing():
    pass


class LevelBlock:
    """A slave's strip or block of one level: the local arrays, their halos, one sweep."""

    def __init__(self, world, comm, lv: LevelConfig, part: int, timeout: float, level: int = 0):
        self.world, self.comm, self.part, self.timeout = world, comm, part, timeout
        self.level = level              # its index among the round's levels
        self.dec = lv.decomposition
        self.depth = lv.depth
        self.weights = lv.weights
        self.line_cells = lv.line_cells
        self.group = lv.group
        self.relaxed_levels = lv.relaxed    # multigrid: its cuts lie on multiples of 2^(it + 1)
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
        self.raw = math.inf             # the last reduced gap
        self.stepper = None             # multigrid: a PartMultigrid, whose cycle is a "sweep"
        self.initial = self.dec         # the master's layout: the parts go back to it at the end
        self.meter = RateMeter()        # this part's cells relaxed per kernel second
        self._stolen_outside = 0.0      # taken from this part in its checks since its last sweep
        self.kernel_seconds, self.relaxed = 0.0, 0
        self.log = []                   # dynamic balance: (t, cuts..., rates...) per exchange
        self.estimate = None            # the parts' rates the cuts follow (the same on every part)
        self.windows = deque(maxlen=WINDOWS_KEPT)   # strips: the last windows' rates
        self.moves = 0
        self.migrate_seconds = 0.0
        self.balance_due = False        # the parts exchange their rates at this check
        self.move = None                # multigrid: a move asked of rank 0 (``replan.Move``)
        self.move_ready = False         # ... whose levels every part has: make it now
        self.leaned = None              # multigrid: the cuts the last window would have moved to
        self.last_way = [0] * (self.dec.parts - 1)   # strips: each cut's last move, -1, 0, 1
        self._count_cells()

    def run_rate(self) -> float:
        """Cells relaxed per kernel second over the whole loop."""
        return self.relaxed / self.kernel_seconds if self.kernel_seconds > 0 else 0.0

    def log_array(self) -> np.ndarray:
        """The balance log, fixed size: count, then rows (t, unix time, sweeps, moved,
        cuts, rates)."""
        width = LOG_WIDTH(self.dec.parts)
        out = np.zeros(1 + LOG_ENTRIES * width)
        out[0] = len(self.log)
        if self.log:
            out[1:1 + len(self.log) * width] = np.asarray(self.log, dtype=float).ravel()
        return out

    def _count_cells(self):
        own = self.links[self.depth:-self.depth, 1:-1]
        self.cells = int(np.count_nonzero(own))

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
        """Halos and omega; multigrid smooths as rbgs does (its cycle: ``stepper``)."""
        self.kb, self.solver = kb, solver
        self._make_halos()
        self.adapt = AdaptiveOmega(fixed=1.0 if solver in ("rbgs", "multigrid") else omega)
        if self.stepper is not None:
            self.stepper.begin()

    def _make_halos(self):
        if self.solver == "jacobi":
            self.spare = self.fld.copy()
            self.halos = {id(self.fld): Halo(self.comm, self.dec, self.part,
                                             [self.fld.m, self.fld.lev], self.timeout),
                          id(self.spare): Halo(self.comm, self.dec, self.part,
                                               [self.spare.m, self.spare.lev], self.timeout)}
        else:
            self.halos = {0: Halo(self.comm, self.dec, self.part, [self.fld.m, self.fld.lev],
                                  self.timeout, self.depth)}

    def halo(self) -> Halo:
        return self.halos[id(self.fld)] if self.solver == "jacobi" else self.halos[0]

    def sweep(self, between=_nothing) -> float:
        """One sweep; ``between()`` runs between its Gauss-Seidel passes (the slave
        answers the master there, so a request waits for a pass, not a sweep)."""
        t0, waits, stolen0 = time.perf_counter(), self._wait_seconds(), guard.stolen[0]
        if self.stepper is not None:
            gap = self.stepper.cycle(between)
        elif self.solver == "jacobi":
            src, dst = self.fld, self.spare
            gap = self._jacobi_sweep(src, dst, self.halos[id(src)])
            self.fld, self.spare = dst, src
        else:
            gap = self.relax(between)
        self.sweeps += 1
        # relaxing time: the sweep less its waits, plus what the host took from this
        # process inside this level's own waits (its sweep's and its checks'):
        # throttled or preempted there, the part was slow, not waiting.  Only its own:
        # a slave's other levels count theirs (one count over all the levels charged
        # every pause to each, and a small level's rate fell toward nothing)
        spent = (time.perf_counter() - t0 - (self._wait_seconds() - waits)
                 + guard.stolen[0] - stolen0 + self._stolen_outside)
        self._stolen_outside = 0.0
        self.kernel_seconds += spent
        self.relaxed += self.cells
        self.meter.add(self.cells, spent)
        return gap

    def relax(self, between=_nothing) -> float:
        """One Gauss-Seidel/SOR sweep of ``links`` (the strip's last exchange may be
        left in flight)."""
        if self.depth == 2:
            return self._strip_sweep(self.halos[0], self.adapt.omega, between)
        return self._colour_sweep(self.halos[0], self.adapt.omega, between)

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

    # -- moving rows between the strips (dynamic balance, see ``balance``) ----------

    def _move_rules(self) -> tuple:
        """(step, fewest rows, drift) of a move: a multigrid part keeps its cuts on
        whole blocks of its relaxed levels' nodes and two blocks of rows
        (``partition.choose_distributed``), and moves only for a large imbalance."""
        if self.stepper is None:
            return 1, MIN_ROWS, DRIFT
        step = 2 ** (self.relaxed_levels + 1)
        return step, max(MIN_ROWS, 2 * step), MG_DRIFT

    def can_move(self) -> bool:
        """Strips (the master sends ``line_cells`` only for a level that may move),
        each of at least the fewest rows a move keeps."""
        return (self.dec.dims[1] == 1 and self.dec.parts > 1 and bool(self.line_cells)
                and self.initial.min_rows() >= self._move_rules()[1])

    def rebalance(self, since: float) -> bool:
        """Every part of the level calls this at the same check: a multigrid move whose
        levels have come is made; the window's rates are gathered, logged, and the
        cuts moved when that pays (``worth_moving``) and no move is under way."""
        moved = False
        if self.move_ready:
            self._finish_move()
            moved = True
        if not self.balance_due:
            self._log(since, 1.0, self.estimate)
            return moved
        rates = np.zeros(self.dec.parts)
        req = self.comm.Iallgather(np.array([self.meter.take()]), rates)
        wait([req], self.timeout, "lost rank (rate exchange)")
        # a window's rates are noisy (caches, a throttled host's CFS periods): a strip's
        # cuts follow each part's median over the last three windows.  (An average
        # that halved each older window's weight was moved by one window alone: a
        # held host given less work than its quota runs unthrottled for a window, and
        # one such window took the cuts from 0.22 of the rows back to 0.5, in CI.)
        # A multigrid window is a whole cycle and a move is rare and dear: its cuts
        # follow the newest window, all at once, and it is asked only when the window
        # before leaned the same way (``balance.leans_alike``), since one cycle's rate
        # can dip by a third.  (Asking at once and letting the next window confirm or
        # drop the move was tried: rank 0's builds for the asks then shared the
        # slaves' cores here, skewed the confirming windows, and 10 of 12 asks were
        # dropped)
        if self.stepper is not None:
            self.estimate = rates
        else:
            self.windows.append(rates)
            self.estimate = strip_estimate(self.windows)
        if not moved and self.move is None:
            old = self.dec.row_ranges
            step, rows, drift = self._move_rules()
            new = neighbour_cuts(self.line_cells, old, self.estimate, rows, step)
            if self.stepper is None:
                new = damp_reversals(old, new, self.last_way, step)
            pays = worth_moving(self.line_cells, old, new, self.estimate, drift)
            leaned, self.leaned = self.leaned, (new if pays else None)
            if pays and self.stepper is None:
                self.last_way = move_ways(old, new)
                self.migrate(new)
                moved = True
            elif pays and leaned is not None and leans_alike(old, leaned, new):
                from ..multigrid.replan import Move
                self.move = Move(self.stepper, new)       # rank 0 builds; the cycles go on
                self.leaned = None
        self._log(since, float(moved), rates)
        return moved

    def _finish_move(self, make: bool = True):
        """The move asked of rank 0 made (``make``) or dropped; its waits are neither
        relaxing nor slowness."""
        t0, spent = time.perf_counter(), self.migrate_seconds
        if make:
            self.stepper = self.move.finish()             # the field moves with it
        else:
            self.move.drop()
        self.move, self.move_ready = None, False
        self.migrate_seconds = spent + time.perf_counter() - t0

    def end_move(self):
        """The loop is over with a move asked: rank 0's levels for it are taken and let
        go (its sends must complete)."""
        if self.move is not None:
            self._finish_move(make=False)

    def _log(self, since, moved, rates):
        if len(self.log) < LOG_ENTRIES - 1 or moved < 0:
            cuts = [a for a, _ in self.dec.row_ranges] + [self.dec.row_ranges[-1][1]]
            self.log.append((time.perf_counter() - since, time.time(), self.sweeps, moved,
                             *cuts, *rates))
            if moved >= 0:
                trace_window(*self.log[-1][:4], cuts)

    def log_end(self, since):
        """The loop is over: a last row (moved = -1) with the cuts as they ended."""
        est = self.estimate if self.estimate is not None else np.zeros(self.dec.parts)
        self._log(since, -1.0, est)

    def migrate(self, ranges):
        """Make the strips ``ranges``: each part sends the rows it holds that another
        part will own (in-run moves: only neighbours, see ``neighbour_cuts``), keeps
        the rest, then the ghost rows are exchanged as in a sweep.  No value changes,
        so the field after the move is the one before, bit for bit."""
        ranges = [tuple(r) for r in ranges]
        old = [tuple(r) for r in self.dec.row_ranges]
        if ranges == old:
            return
        t0 = time.perf_counter()
        for h in self.halos.values():
            if h.pending:
                h.finish(self._rank)
            h.free()
        d, me, last = self.depth, self.part, len(ranges) - 1
        (r0, r1), (n0, n1) = old[me], ranges[me]
        before = [self.links, self.fld.m, self.fld.lev]
        # zeros: the ghost rows' outer columns (the grid's padding, V = 0) are never exchanged
        after = [np.zeros((n1 - n0 + 2 * d,) + a.shape[1:], dtype=a.dtype) for a in before]
        reqs = []
        for q in range(len(ranges)):
            if q == me:
                continue
            a, b = max(r0, ranges[q][0]), min(r1, ranges[q][1])      # mine, q's from now
            if a < b:
                reqs += [self.comm.Isend(np.ascontiguousarray(arr[a - r0 + d:b - r0 + d]), dest=q,
                                         tag=TAG_MIGRATE + i) for i, arr in enumerate(before)]
            a, b = max(old[q][0], n0), min(old[q][1], n1)            # q's, mine from now
            if a < b:
                reqs += [self.comm.Irecv(arr[a - n0 + d:b - n0 + d], source=q, tag=TAG_MIGRATE + i)
                         for i, arr in enumerate(after)]
        a, b = max(r0, n0), min(r1, n1)
        for new, arr in zip(after, before):
            if a < b:
                new[a - n0 + d:b - n0 + d] = arr[a - r0 + d:b - r0 + d]
            if me == 0:                       # the grid's edges never move: their ghosts stay
                new[:d] = arr[:d]
            if me == last:
                new[-d:] = arr[-d:]
        wait(reqs, self.timeout, "lost rank (moving rows)")
        self.links, self.fld = after[0], ExtField(after[1], after[2])
        self.dec = Decomposition(self.dec.shape, self.dec.dims, ranges, self.dec.col_ranges)
        self.origin = (n0 + 1 - d, self.origin[1])
        self.regions = self._strip_regions() if d == 2 else self._regions()
        links = Halo(self.comm, self.dec, me, [self.links], self.timeout, d)
        links.exchange(self._rank)
        links.free()
        self._make_halos()
        self.halo().exchange(self._rank)
        self._count_cells()
        self.moves += 1
        self.migrate_seconds += time.perf_counter() - t0

    # -- convergence ---------------------------------------------------------------

    def _allmax(self, *values: float) -> np.ndarray:
        from mpi4py import MPI
        out = np.zeros(len(values))
        req = self.comm.Iallreduce(np.array(values, dtype=float), out, op=MPI.MAX)
        stolen0 = guard.stolen[0]
        wait([req], self.timeout, "lost rank (residual reduction)", sleep=SLAVE_POLL, spin=SLAVE_SPIN)
        self._stolen_outside += guard.stolen[0] - stolen0
        return out

    def check(self, gap: float, cfg: JobConfig, since: float, every: int, stop: bool = False,
              balance: bool = False):
        """The reduced gap of the last sweep; the true residual once it is under tol.
        Every part of the level takes the same decision (the values are reduced); a
        stop asked of any part (the service's new round) ends the level on all."""
        waiting = self.move is not None and not self.move.arrived()
        raw, stop_any, due, waits = self._allmax(gap, float(stop), float(balance and self.meter.ready()),
                                                 float(waiting))
        self.raw = float(raw)
        self.balance_due = bool(due)            # some part's rate window is full: all exchange
        self.move_ready = self.move is not None and not waits
        rule = StopRule(cfg.tol, self.true_residual)     # the one-process rule, on reduced values
        self.converged = rule.check(float(raw))
        g = rule.monitored
        self.adapt.observe(math.expm1(g) if math.isfinite(g) else math.inf, sweeps=every)
        self.residual = rule.residual
        if self.converged or self.sweeps >= cfg.max_sweeps or stop_any:
            self.done, self.done_seconds = True, time.perf_counter() - since
        return g

    def true_residual(self) -> float:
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

    def _wait_seconds(self) -> float:
        """Time in halo exchanges and multigrid's coarse solve."""
        coarse = self.stepper.coarse_seconds if self.stepper is not None else 0.0
        return self.halo_seconds() + coarse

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
        """log V at cell (x, y) and the unit step of steepest descent there (zeros
        where no legal step improves): ``descent.best_step`` on the 3x3 cells around."""
        i, j = y + 1 - self.origin[0], x + 1 - self.origin[1]
        around = (slice(i - 1, i + 2), slice(j - 1, j + 2))
        patch = log_of(self.fld.m[around], self.fld.lev[around])
        k = best_step(patch, int(self.links[i, j]), 1, 1)
        step = (0.0, 0.0) if k < 0 else (DJ[k] / STEP[k], DI[k] / STEP[k])
        return np.array([patch[1, 1], step[0], step[1]])
