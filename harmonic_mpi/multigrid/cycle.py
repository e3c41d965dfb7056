"""The multigrid cycle: smooth, build the coarser level from the field, correct.

One object holds the hierarchy and the reused buffers of every level (as petsc4py's
demos hold a DMDA), so a cycle allocates nothing.

Smoothing follows the flow where there is one.  In a corridor a few cells wide the
field falls by e^-1.57 a cell, so a correction must travel outward from the goal:
those cells (and the coarse nodes made of them) are swept in order of their
potential, in bands of ``BAND`` in log V.  Everywhere else a cell's neighbours
weigh alike and the cheap four-colour sweep (lexicographic on coarse levels)
smooths as well while streaming through memory.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..estimate import chamfer
from ..field import log_of
from ..solver_limits import DENSE_LIMIT
from . import galerkin
from .clock import CycleClock, timer
from .hierarchy import build

BAND = 0.1               # log V per band of the flow order
NARROW = 2.5            # a cell nearer than this (octile cells) to a wall has a flow
# Backoff: the over-correction once the gap is under RAMP_GAP, and a slow cycle there
RAMP_GAP, FAST_POWER, SLOW = 1.0, 1.6, 0.6


@dataclass
class Options:
    pre: int = 0             # fine smoothing steps before the coarse correction
    post: int = 1            # and after
    coarse_sweeps: int = 1   # smoothing steps on a coarse level, each side
    gamma: int = 1           # coarse cycles per visit from the fine level: 1 is a V-cycle
    gamma_coarse: int = 2    # and from a coarse level (2: a W-cycle below level 1)
    power: float = 1.4       # over-correction of the fine level: factors raised to this power


def narrow_cells(problem) -> np.ndarray:
    """The relaxing cells (padded) nearer than ``NARROW`` to a wall: those with a
    flow, swept in order of the potential; the four-colour sweep takes the others."""
    narrow = np.zeros(problem.links_p.shape, dtype=bool)
    narrow[1:-1, 1:-1] = chamfer(problem.blocked) < NARROW
    narrow &= problem.links_p != 0
    return narrow


def open_links(problem, narrow: np.ndarray) -> np.ndarray:
    """The coupling bits with the ``narrow`` cells cleared: what the four-colour
    sweep relaxes."""
    return np.where(narrow, 0, problem.links_p).astype(np.uint8)


def node_keys(key, share, members, mptr):
    """Each node's key (the highest of its members') and share of narrow members
    (their mean), from its members' (``members``, by node with ``mptr``)."""
    if len(mptr) < 2:
        return np.zeros(0), np.zeros(0)
    starts = mptr[:-1]
    return (np.maximum.reduceat(key[members], starts),
            np.add.reduceat(share[members], starts) / np.diff(mptr))


class Buffers:
    """A coarse level's equations and iterate: ``n`` nodes, ``entries`` couplings.
    Under mpiexec a relaxed level's part also holds ``ghosts`` nodes of its
    neighbours (after its own, in ``c``, ``sm`` and ``sl``) and ``cross`` transposed
    couplings from them (after its own, in ``data``): see ``partition``."""

    def __init__(self, n: int, entries: int, ghosts: int = 0, cross: int = 0):
        self.n = n
        self.data = np.zeros(entries + cross)
        self.diag = np.ones(n)
        self.rhs = np.zeros(n)
        self.lam = np.zeros(n)
        self.sm = np.zeros(n + ghosts)
        self.sl = np.zeros(n + ghosts, dtype=np.int64)
        self.c = np.ones(n + ghosts)
        self.flow = np.arange(n)                        # nodes swept in flow order
        self.rest = np.zeros(0, dtype=np.int64)         # the others, in their order

    def order(self, key, share) -> None:
        """The nodes with a flow (at least half narrow) swept in bands of ``key``,
        then the others, in their order."""
        self.flow = galerkin.band_order(np.flatnonzero(share >= 0.5), key, BAND)
        self.rest = np.flatnonzero(share < 0.5)

    @property
    def equations(self) -> tuple:
        """The arrays ``galerkin.from_fine`` and ``from_coarse`` fill, in their order."""
        return self.data, self.diag, self.rhs, self.lam, self.sm, self.sl


class Backoff:
    """The watch of the over-correction (``options.power``, changed in place).
    Over-correcting speeds a cycle 2 to 4 times, but far from the solution it
    overshoots: at power 1.6 the gap of rooms 4096² grew from 250 to 630 in the
    first cycles, and the solve took 36 cycles where 1.4 took 24.  So a solve starts
    at ``options.power`` and, whenever three cycles bring no progress against the
    best gap, halves its excess; once the gap is under ``RAMP_GAP`` it goes to
    ``FAST_POWER`` (the smooth error the piecewise-constant factors undershoot is
    then what is left), and from there a cycle that cuts the gap by less than
    ``SLOW`` is no progress (a steady crawl at 0.62 a cycle, AR0205SR at 1.6, passed
    for progress against the best gap every other cycle)."""

    def __init__(self, options: Options):
        self.opt, self._best, self._last, self._stale = options, np.inf, np.inf, 0
        self.fast = False

    def observe(self, gap: float) -> None:
        r = gap if np.isfinite(gap) else np.inf
        last, self._last = self._last, r
        if not self.fast and r < RAMP_GAP and self.opt.power < FAST_POWER:
            self.fast, self.opt.power, self._stale = True, FAST_POWER, 0
            return
        if r < (SLOW * last if self.fast else 0.9 * self._best):
            self._best, self._stale = min(r, self._best), 0
        else:
            self._stale += 1
            if self._stale >= 3:
                self.opt.power = 1.0 + 0.5 * (self.opt.power - 1.0)
                self._stale = 0


class CoarseSolver:
    """Coarse levels and their buffers, and the coarse cycles that solve the first
    one's equations (in ``bufs[0]``) for its nodes' factors.  It never touches the
    fine field: one process's ``Multigrid`` adds that (its levels are 1 and below),
    and under mpiexec the coarse rank runs this alone on the level it gathers and
    those below it (``part``).  ``levels[k]`` is the first level + k."""

    def __init__(self, levels, options: Options | None = None, clock: CycleClock | None = None):
        self.levels, self.clock = levels, clock
        self.opt = options or Options()
        self.bufs = [Buffers(lv.n, lv.indices.shape[0]) for lv in levels]

    @property
    def depth(self) -> int:
        return len(self.levels)

    def coarse(self, visits: int = 0) -> np.ndarray:
        """Solve the first level's equations (in ``bufs[0]``) by ``visits`` coarse
        cycles (``options.gamma`` unless given): the factors."""
        self.bufs[0].c[:] = 1.0
        for _ in range(visits or self.opt.gamma):
            self._coarse(0)
        return self.bufs[0].c

    def coarse_order(self, key, share) -> None:
        """The coarse levels' flow orders from level 1's node keys (the highest log V
        of a node's cells) and narrow shares: a node with a flow is one whose cells
        are at least half narrow."""
        for k, (lv, b) in enumerate(zip(self.levels, self.bufs)):
            if k:
                key, share = node_keys(key, share, lv.members, lv.mptr)
            b.order(key, share)

    def _gs(self, k: int, sweeps: int) -> None:
        lv, b = self.levels[k], self.bufs[k]
        with timer(self.clock, k + 1, "relax"):
            galerkin.gauss_seidel_lists(b.c, b.data, b.diag, b.rhs, lv.indptr, lv.indices,
                                        b.rest, b.flow, sweeps)

    def _coarse(self, k: int) -> None:
        """A visit of level k + 1 (``levels[k]``)."""
        lv, b, o, clock = self.levels[k], self.bufs[k], self.opt, self.clock
        if k == self.depth - 1:
            if lv.n <= DENSE_LIMIT:
                with timer(clock, k + 1, "solve"):
                    b.c[:] = galerkin.dense_solve(b.data, b.diag, b.rhs, lv.indptr, lv.indices)
            else:
                self._gs(k, 50)
            return
        self._gs(k, o.coarse_sweeps)
        up, ub = self.levels[k + 1], self.bufs[k + 1]
        with timer(clock, k + 1, "build"):
            galerkin.from_coarse(b.c, b.data, b.rhs, b.lam, b.sm, b.sl, lv.indptr, lv.indices,
                                 lv.tpos, up.agg, up.members, up.mptr, up.indptr, up.slots,
                                 *ub.equations)
        ub.c[:] = 1.0
        for _ in range(o.gamma_coarse):
            self._coarse(k + 1)
        with timer(clock, k + 1, "correct"):
            galerkin.correct_coarse(b.c, ub.c, up.members, up.mptr, o.power)
        self._gs(k, o.coarse_sweeps)


class Multigrid(CoarseSolver):
    """One process's multigrid: the hierarchy built from the problem, the fine
    level's smoothing, restriction and correction around ``CoarseSolver``'s cycles."""

    def __init__(self, problem, kb, options: Options | None = None, row0=0, col0=0,
                 clock: CycleClock | None = None):
        with timer(clock, "setup", "hierarchy"):
            levels = build(problem.links_p, row0, col0)
        super().__init__(levels, options, clock)
        self.problem, self.kb = problem, kb
        self.flow = np.flatnonzero(problem.links_p)
        self.links_open = problem.links_p
        self.backoff = Backoff(self.opt)

    def step(self, fld) -> float:
        """One cycle, with the over-correction watched (``Backoff``).  Returns the
        last sweep's gap."""
        gap = self.cycle(fld)
        self.backoff.observe(gap)
        return gap

    def set_order(self, fld) -> None:
        """Split the cells (and nodes) into those with a flow, ordered by the potential
        of ``fld``, and the rest."""
        with timer(self.clock, "setup", "order"):
            self._set_order(fld)

    def _set_order(self, fld) -> None:
        narrow = narrow_cells(self.problem)
        key = log_of(fld.m, fld.lev).reshape(-1)
        self.flow = galerkin.band_order(np.flatnonzero(narrow), key, BAND)
        self.links_open = open_links(self.problem, narrow)
        if self.levels:
            lv = self.levels[0]
            self.coarse_order(*node_keys(key, narrow.reshape(-1).astype(np.float64),
                                         lv.members, lv.mptr))

    def cycle(self, fld) -> float:
        """One cycle on the fine field ``fld`` (in place); the last sweep's gap."""
        clock = self.clock
        for _ in range(self.opt.pre):
            with timer(clock, 0, "smooth"):
                self._smooth(fld)
        if self.levels:
            with timer(clock, 0, "restrict"):
                self.restrict(fld)
            self.coarse()
            with timer(clock, 0, "prolong"):
                self.prolong(fld)
        gap = 0.0
        for _ in range(self.opt.post):
            with timer(clock, 0, "smooth"):
                gap = self._smooth(fld)
        return gap

    def restrict(self, fld) -> None:
        """Level 1's equations from the fine field."""
        p, lv, b = self.problem, self.levels[0], self.bufs[0]
        we, wd = p.weights
        galerkin.from_fine(fld.m, fld.lev, p.links_p, we, wd, lv.members, lv.mptr, lv.indptr,
                           lv.slots, lv.leaks, *b.equations)

    def prolong(self, fld) -> None:
        """The fine field times its nodes' factors."""
        galerkin.correct_cells(fld.m, fld.lev, self.bufs[0].c, self.levels[0].agg, self.opt.power)

    def _smooth(self, fld) -> float:
        p, kb = self.problem, self.kb
        we, wd = p.weights
        gap = kb.sweep(fld.m, fld.lev, self.links_open, we, wd, 1.0, 0, 0)
        if len(self.flow):
            gap = max(gap, kb.ordered_pass(fld.m, fld.lev, p.links_p, self.flow, we, wd, 1.0))
        return gap
