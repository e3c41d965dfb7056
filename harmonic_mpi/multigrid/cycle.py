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
from . import galerkin
from .hierarchy import build

DENSE_LIMIT = 400        # the coarsest level is solved exactly up to this many nodes
BAND = 0.1               # log V per band of the flow order
NARROW = 2.5            # a cell nearer than this (octile cells) to a wall has a flow


@dataclass
class Options:
    pre: int = 0             # fine smoothing steps before the coarse correction
    post: int = 1            # and after
    coarse_sweeps: int = 1   # smoothing steps on a coarse level, each side
    gamma: int = 1           # coarse cycles per visit from the fine level: 1 is a V-cycle
    gamma_coarse: int = 2    # and from a coarse level (2: a W-cycle below level 1)
    power: float = 1.4       # over-correction of the fine level: factors raised to this power


class Buffers:
    def __init__(self, lv):
        self.data = np.zeros(lv.indices.shape[0])
        self.diag = np.ones(lv.n)
        self.rhs = np.zeros(lv.n)
        self.lam = np.zeros(lv.n)
        self.sm = np.zeros(lv.n)
        self.sl = np.zeros(lv.n, dtype=np.int64)
        self.c = np.ones(lv.n)
        self.flow = np.arange(lv.n)                     # nodes swept in flow order
        self.rest = np.zeros(0, dtype=np.int64)         # the others, in their order


class Multigrid:
    def __init__(self, problem, kb, options: Options | None = None, row0=0, col0=0):
        self.problem, self.kb = problem, kb
        self.opt = options or Options()
        self.levels = build(problem.links_p, row0, col0)
        self.bufs = [Buffers(lv) for lv in self.levels]
        self.flow = np.flatnonzero(problem.links_p)
        self.links_open = problem.links_p
        self._best, self._stale = np.inf, 0

    def step(self, fld) -> float:
        """One cycle, with the over-correction watched: it speeds a cycle 2 to 4 times,
        but on some maps (diagonal corridors) it overshoots, so whenever three cycles
        bring no progress it is halved.  Returns the last sweep's gap."""
        gap = self.cycle(fld)
        r = gap if np.isfinite(gap) else np.inf
        if r < 0.9 * self._best:
            self._best, self._stale = r, 0
        else:
            self._stale += 1
            if self._stale >= 3:
                self.opt.power = 1.0 + 0.5 * (self.opt.power - 1.0)
                self._stale = 0
        return gap

    @property
    def depth(self) -> int:
        return len(self.levels)

    def set_order(self, fld) -> None:
        """Split the cells (and nodes) into those with a flow, ordered by the potential
        of ``fld``, and the rest."""
        p = self.problem
        narrow = np.zeros(p.links_p.shape, dtype=bool)
        narrow[1:-1, 1:-1] = chamfer(p.blocked) < NARROW
        narrow &= p.links_p != 0
        key = log_of(fld.m, fld.lev).reshape(-1)
        self.flow = galerkin.band_order(np.flatnonzero(narrow), key, BAND)
        self.links_open = np.where(narrow, 0, p.links_p).astype(np.uint8)
        share = narrow.reshape(-1).astype(np.float64)
        for lv, b in zip(self.levels, self.bufs):
            if not lv.n:
                continue
            key = np.maximum.reduceat(key[lv.members], lv.mptr[:-1])
            share = np.add.reduceat(share[lv.members], lv.mptr[:-1]) / np.diff(lv.mptr)
            b.flow = galerkin.band_order(np.flatnonzero(share >= 0.5), key, BAND)
            b.rest = np.flatnonzero(share < 0.5)

    def cycle(self, fld) -> float:
        """One cycle on the fine field ``fld`` (in place); the last sweep's gap."""
        for _ in range(self.opt.pre):
            self._smooth(fld)
        if self.levels:
            self.restrict(fld)
            self.coarse()
            self.prolong(fld)
        gap = 0.0
        for _ in range(self.opt.post):
            gap = self._smooth(fld)
        return gap

    def restrict(self, fld) -> None:
        """Level 1's equations from the fine field."""
        p, lv, b = self.problem, self.levels[0], self.bufs[0]
        we, wd = p.weights
        galerkin.from_fine(fld.m, fld.lev, p.links_p, we, wd, lv.members, lv.mptr, lv.indptr,
                           lv.slots, lv.leaks, b.data, b.diag, b.rhs, b.lam, b.sm, b.sl)

    def coarse(self) -> np.ndarray:
        """Solve level 1's equations (in ``bufs[0]``) by the coarse cycles: the factors."""
        self.bufs[0].c[:] = 1.0
        for _ in range(self.opt.gamma):
            self._coarse(0)
        return self.bufs[0].c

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

    def _gs(self, k: int, sweeps: int) -> None:
        lv, b = self.levels[k], self.bufs[k]
        galerkin.gauss_seidel_lists(b.c, b.data, b.diag, b.rhs, lv.indptr, lv.indices,
                                    b.rest, b.flow, sweeps)

    def _coarse(self, k: int) -> None:
        lv, b, o = self.levels[k], self.bufs[k], self.opt
        if k == self.depth - 1:
            if lv.n <= DENSE_LIMIT:
                b.c[:] = galerkin.dense_solve(b.data, b.diag, b.rhs, lv.indptr, lv.indices)
            else:
                self._gs(k, 50)
            return
        self._gs(k, o.coarse_sweeps)
        up, ub = self.levels[k + 1], self.bufs[k + 1]
        galerkin.from_coarse(b.c, b.data, b.rhs, b.lam, b.sm, b.sl, lv.indptr, lv.indices,
                             lv.tpos, up.agg, up.members, up.mptr, up.indptr, up.slots,
                             ub.data, ub.diag, ub.rhs, ub.lam, ub.sm, ub.sl)
        ub.c[:] = 1.0
        for _ in range(o.gamma_coarse):
            self._coarse(k + 1)
        galerkin.correct_coarse(b.c, ub.c, up.members, up.mptr, o.power)
        self._gs(k, o.coarse_sweeps)
