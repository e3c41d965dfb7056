"""A slave's strip or block of one level: its arrays with ghost cells, the halo
exchange with the neighbours, one sweep of each solver (Jacobi, Gauss-Seidel in
colour order, SOR), the convergence check reduced over the level's slaves, and
the answers to the master about its cells (patch, gradient)."""
from __future__ import annotations

import math
import time

import numpy as np

from ..convergence import AdaptiveOmega, StopRule, log_gap
from ..descent import best_step
from ..field import log_of
from ..field import ExtField
from ..kernels.layout import DI, DJ, STEP
from .config import JobConfig, LevelConfig
from .guard import wait
from .halo import Halo
from .wire import PATCH_DOUBLES, TAG_BLOCK


def _nothing():
    pass


class LevelBlock:
    """A slave's strip or block of one level: the local arrays, their halos, one sweep."""

    def __init__(self, world, comm, lv: LevelConfig, part: int, timeout: float):
        self.world, self.comm, self.part, self.timeout = world, comm, part, timeout
        self.dec = lv.decomposition
        self.depth = lv.depth
        self.weights = lv.weights
        self.group = lv.group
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
        if solver == "jacobi":
            self.spare = self.fld.copy()
            self.halos = {id(self.fld): Halo(self.comm, self.dec, self.part,
                                             [self.fld.m, self.fld.lev], self.timeout),
                          id(self.spare): Halo(self.comm, self.dec, self.part,
                                               [self.spare.m, self.spare.lev], self.timeout)}
        else:
            self.halos = {0: Halo(self.comm, self.dec, self.part, [self.fld.m, self.fld.lev],
                                  self.timeout, self.depth)}
        self.adapt = AdaptiveOmega(fixed=1.0 if solver in ("rbgs", "multigrid") else omega)
        if self.stepper is not None:
            self.stepper.begin()

    def halo(self) -> Halo:
        return self.halos[id(self.fld)] if self.solver == "jacobi" else self.halos[0]

    def sweep(self, between=_nothing) -> float:
        """One sweep; ``between()`` runs between its Gauss-Seidel passes (the slave
        answers the master there, so a request waits for a pass, not a sweep)."""
        if self.stepper is not None:
            gap = self.stepper.cycle(between)
        elif self.solver == "jacobi":
            src, dst = self.fld, self.spare
            gap = self._jacobi_sweep(src, dst, self.halos[id(src)])
            self.fld, self.spare = dst, src
        else:
            gap = self.relax(between)
        self.sweeps += 1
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

    # -- convergence ---------------------------------------------------------------

    def _allmax(self, *values: float) -> np.ndarray:
        from mpi4py import MPI
        out = np.zeros(len(values))
        req = self.comm.Iallreduce(np.array(values, dtype=float), out, op=MPI.MAX)
        wait([req], self.timeout, "lost rank (residual reduction)")
        return out

    def check(self, gap: float, cfg: JobConfig, since: float, every: int, stop: bool = False):
        """The reduced gap of the last sweep; the true residual once it is under tol.
        Every part of the level takes the same decision (the values are reduced); a
        stop asked of any part (the service's new round) ends the level on all."""
        raw, stop_any = self._allmax(gap, float(stop))
        self.raw = float(raw)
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
