"""A slave's part of the distributed multigrid cycle.

A cycle on every slave: level 1's rows of its nodes from its cells
(``galerkin.from_fine``); then the coarse cycles.  The levels below ``D``
(``partition``) are relaxed on the parts, each on its own nodes with ghost nodes
swapped with its neighbours (``NodeHalo``), and each builds the next level's rows
of its nodes; level ``D``'s rows are gathered onto the coarse rank (part 0), which
solves it and the levels below it as one process does (``CoarseSolver``) and
scatters its factors back.  Then the correction of the part's cells, and the
post-smoothing: the four-colour sweep over the open cells with the cells' halo
(``LevelBlock``), and the flow-ordered pass over the part's own narrow cells.
With ``D`` = 0 level 1 itself is gathered (PETSc's PCTELESCOPE at level 1).
"""
from __future__ import annotations

import time

import numpy as np

from ..field import log_of
from ..mpi.tags import TAG_GATHER, TAG_SCATTER
from ..mpi.wire import SLAVE_POLL, SLAVE_SPIN
from . import galerkin
from .clock import CycleClock, timer
from .cycle import BAND, Backoff, Buffers, Options, node_keys
from .gather import ENTRY, NODE
from .node_halo import NodeHalo

_NO_AGG = np.zeros(0, dtype=np.int32)     # from_coarse's slots already say where each entry goes


class FinePart:
    """Level 1 as a part sees it: its nodes' members (flat indices of its own padded
    block), rows and slots, and the coupling bits the four-colour sweep relaxes."""

    def __init__(self, open_links, members, mptr, indptr, slots, leaks, total):
        self.open_links, self.members, self.mptr = open_links, members, mptr
        self.indptr, self.slots, self.leaks = indptr, slots, leaks
        self.n = len(mptr) - 1 if mptr is not None else 0
        self.total = total             # level-1 nodes in all (the same on every slave)


class PartMultigrid:
    """Built from what ``distributed.receive_part`` received; its ``LevelBlock``
    holds the field, the links and the cells' halo."""

    def __init__(self, block, fine: FinePart, plevels, coarse, layout, timeout, wait, sleep=0.0,
                 clock: CycleClock | None = None):
        self.b, self.fine, self.plevels, self.clock = block, fine, plevels, clock
        self.mg, self.layout = coarse, layout          # on the coarse rank only
        self.timeout, self._guard, self.sleep_arg = timeout, wait, sleep
        # oversubscribed, a slave waiting for the coarse rank yields its core at once;
        # else it spins a moment first, as the cells' halo does
        self.sleep, self.spin = (sleep, 0.0) if sleep else (SLAVE_POLL, SLAVE_SPIN)
        self.gathered_seconds = 0.0     # level D's gather, its solve on the coarse rank, the scatter
        self.have_nodes = fine.total > 0     # the same on every slave: all join the coarse solve
        self.opt = Options()
        self.backoff = Backoff(self.opt)
        self.power = self.opt.power
        sizes = [(fine.n, int(fine.indptr[-1]) if self.have_nodes else 0)]
        sizes += [(len(pl.up_mptr) - 1, int(pl.up_indptr[-1])) for pl in plevels]
        ghosts = [(pl.n_ghost, pl.n_cross) for pl in plevels] + [(0, 0)]
        self.bufs = [Buffers(n, e, g, x) for (n, e), (g, x) in zip(sizes, ghosts)]
        self.halos = [NodeHalo(self.comm, pl, j, self._wait, block._rank)
                      for j, pl in enumerate(plevels)]

    @property
    def comm(self):
        return self.b.comm

    @property
    def distributed(self) -> int:
        return len(self.plevels)

    def _wait(self, reqs, what) -> None:
        self._guard(reqs, self.timeout, what, sleep=self.sleep, spin=self.spin)

    def begin(self):
        """After ``LevelBlock.begin``: fresh ghosts, the part's flow order (its own
        narrow cells by the potential), each relaxed level's, and on the coarse rank
        the levels' below."""
        b, f = self.b, self.fine
        self._exchange()
        d = b.depth
        narrow = (f.open_links == 0) & (b.links != 0)
        narrow[:d] = False                   # the ghost rim: the neighbours' cells
        narrow[narrow.shape[0] - d:] = False
        narrow[:, 0] = narrow[:, -1] = False
        key = log_of(b.fld.m, b.fld.lev).reshape(-1)
        self.flow = galerkin.band_order(np.flatnonzero(narrow), key, BAND)
        if not self.have_nodes:
            return
        # each node's key and share of narrow cells, as ``Multigrid.set_order`` takes them
        nkey, share = node_keys(key, narrow.reshape(-1).astype(np.float64), f.members, f.mptr)
        for pl, buf in zip(self.plevels, self.bufs):
            buf.order(nkey, share)
            nkey, share = node_keys(nkey, share, pl.up_members, pl.up_mptr)
        full = [np.empty(self.mg.levels[0].n) if self.mg else None for _ in range(2)]
        self._gather([nkey, share], full, [NODE, NODE])
        if self.mg is not None:
            self.mg.coarse_order(*full)

    # -- the coarse levels ---------------------------------------------------------

    def _gathered(self, buf, visits: int) -> None:
        """Level D: its rows (in ``buf``) onto the coarse rank, ``visits`` visits of it
        there, and its factors back into ``buf.c``."""
        t0 = time.perf_counter()
        mg, level = self.mg, self.distributed + 1
        full = list(mg.bufs[0].equations) if mg is not None else [None] * 6
        with timer(self.clock, level, "gather"):
            self._gather(list(buf.equations), full, [ENTRY] + [NODE] * 5)
        c = None
        if mg is not None:
            mg.opt.power = self.power
            with timer(self.clock, level, "solve"):
                c = mg.coarse(visits)
        with timer(self.clock, level, "scatter"):
            self._scatter(c, buf.c[:buf.n])
        self.gathered_seconds += time.perf_counter() - t0

    def _visit(self, j: int) -> None:
        """A visit of relaxed level j, as ``CoarseSolver._coarse`` makes one, with the
        ghosts swapped after every change of the iterate."""
        pl, b, h, ub, o = self.plevels[j], self.bufs[j], self.halos[j], self.bufs[j + 1], self.opt
        self._relax(j)
        with timer(self.clock, j + 1, "build"):
            galerkin.from_coarse(b.c, b.data, b.rhs, b.lam, b.sm, b.sl, pl.indptr, pl.indices,
                                 pl.tpos, _NO_AGG, pl.up_members, pl.up_mptr, pl.up_indptr,
                                 pl.up_slots, *ub.equations)
        ub.c[:] = 1.0
        if j + 1 < self.distributed:
            self._share(j + 1)
            for _ in range(o.gamma_coarse):
                self._visit(j + 1)
        else:
            self._gathered(ub, o.gamma_coarse)
        with timer(self.clock, j + 1, "correct"):
            galerkin.correct_coarse(b.c, ub.c, pl.up_members, pl.up_mptr, self.power)
        with timer(self.clock, j + 1, "swap"):
            h.nodes(b.c)
        self._relax(j)

    def _relax(self, j: int) -> None:
        pl, b = self.plevels[j], self.bufs[j]
        with timer(self.clock, j + 1, "relax"):
            galerkin.gauss_seidel_lists(b.c, b.data, b.diag, b.rhs, pl.indptr, pl.indices,
                                        b.rest, b.flow, self.opt.coarse_sweeps)
        with timer(self.clock, j + 1, "swap"):
            self.halos[j].nodes(b.c)

    def _share(self, j: int) -> None:
        """After relaxed level j's rows are built: its ghosts' masses and the
        transposed couplings its next build reads."""
        b, h = self.bufs[j], self.halos[j]
        with timer(self.clock, j + 1, "swap"):
            h.cross(b.data)
            h.nodes(b.sm, b.sl)

    def coarse_cycle(self) -> None:
        """The factors of level 1's own nodes into ``bufs[0].c``."""
        b = self.bufs[0]
        b.c[:] = 1.0
        if not self.plevels:
            self._gathered(b, self.opt.gamma)
            return
        self._share(0)
        for _ in range(self.opt.gamma):
            self._visit(0)

    # -- the gather and scatter of level D -------------------------------------------

    def _gather(self, mine, full, kinds):
        """Each local array into the coarse rank's global one, at its part's nodes or
        entries (``kinds``).  Point to point, not Igatherv, so that a lost slave is
        named."""
        if self.mg is None:
            reqs = [self.comm.Isend(a, dest=0, tag=TAG_GATHER + i) for i, a in enumerate(mine)]
            self._wait(reqs, f"lost rank {self.b._rank(0)} (multigrid gather)")
            return
        lay = self.layout
        reqs, peers, got = [], [], []
        for i, (a, g, kind) in enumerate(zip(mine, full, kinds)):
            lay.place(g, 0, kind, a)
            for s in range(1, self.comm.Get_size()):
                buf = lay.target(g, s, kind, (s, i, kind))
                reqs.append(self.comm.Irecv(buf, source=s, tag=TAG_GATHER + i))
                peers.append(s)
                if not lay.in_place(s, kind):
                    got.append((g, s, kind, buf))
        self._wait(reqs, lambda pending: self._lost(peers, pending, "gather"))
        for g, s, kind, buf in got:
            lay.place(g, s, kind, buf)

    def _scatter(self, c, out):
        """The factors of each slave's nodes from the coarse rank (``c``: all of them)."""
        if self.mg is None:
            self._wait([self.comm.Irecv(out, source=0, tag=TAG_SCATTER)],
                       f"lost rank {self.b._rank(0)} (multigrid coarse solve)")
            return
        lay = self.layout
        out[:] = lay.take(c, 0, NODE)
        peers = list(range(1, self.comm.Get_size()))
        sent = [lay.take(c, s, NODE) for s in peers]
        reqs = [self.comm.Isend(a, dest=s, tag=TAG_SCATTER) for s, a in zip(peers, sent)]
        self._wait(reqs, lambda pending: self._lost(peers, pending, "scatter"))

    def _lost(self, peers, pending, what):
        lost = sorted({self.b._rank(peers[i]) for i in pending})
        return f"lost rank {', '.join(map(str, lost))} (multigrid {what})"

    # -- the fine level --------------------------------------------------------------

    def _exchange(self):
        halo = self.b.halo()
        if halo.pending:
            halo.finish(self.b._rank)
        halo.exchange(self.b._rank)

    def cycle(self, between) -> float:
        """One cycle on the part: restrict, the coarse cycles, correct, smooth.
        Returns this part's gap of the smoothing."""
        b, f = self.b, self.fine
        m, lev = b.fld.m, b.fld.lev
        clock = self.clock
        if self.have_nodes:
            we, wd = b.weights
            with timer(clock, 0, "restrict"):
                galerkin.from_fine(m, lev, b.links, we, wd, f.members, f.mptr, f.indptr, f.slots,
                                   f.leaks, *self.bufs[0].equations, 0, f.n, 0)
            self.coarse_cycle()
            with timer(clock, 0, "prolong"):
                galerkin.correct_fine(m, lev, self.bufs[0].c, f.members, f.mptr, self.power, 0,
                                      f.n, 0)
                self._exchange()
        between()
        with timer(clock, 0, "smooth"):
            return self.smooth(between)

    def smooth(self, between) -> float:
        """The four-colour sweep over the open cells (the halo as rbgs swaps it), the
        ordered pass over the part's own narrow cells, then fresh ghosts."""
        b = self.b
        links, b.links = b.links, self.fine.open_links
        try:
            gap = b.relax(between)
        finally:
            b.links = links
        halo = b.halo()
        if halo.pending:
            halo.finish(b._rank)
        if len(self.flow):
            we, wd = b.weights
            gap = max(gap, b.kb.ordered_pass(b.fld.m, b.fld.lev, b.links, self.flow, we, wd, 1.0))
        self._exchange()
        return gap

    def carry(self, old: "PartMultigrid") -> None:
        """After a move of the cuts (``replan``): the back-off, the clock and the
        waits counted so far go on from the part it replaces."""
        self.opt, self.backoff, self.power = old.opt, old.backoff, old.power
        self.clock = old.clock if old.clock is not None else self.clock
        self.gathered_seconds = old.coarse_seconds

    def observe(self, gap: float) -> None:
        """The one-process back-off of the over-correction, on the gap reduced over
        the slaves, so every slave (and the coarse solve) keeps the same power."""
        self.backoff.observe(gap)
        self.power = self.opt.power

    @property
    def coarse_seconds(self) -> float:
        """What the coarse levels cost beyond the parts' own work: level D's gather,
        solve and scatter (the parts wait for the coarse rank), and the swaps of the
        relaxed levels' ghost nodes."""
        return self.gathered_seconds + sum(h.seconds for h in self.halos)
