"""Multigrid under mpiexec: "telescoped" at level 1, as PETSc's PCTELESCOPE does.

Strips or blocks, every boundary on an even row and an even column, so a part
holds whole 2x2 blocks and every level-1 node lies in one part.  Rank 0 builds the
hierarchy once (``master_parts``) and sends each slave the rows of its nodes, their
members already flat indices of the slave's own padded block (so the kernels run
on it as on a whole grid); slave 0 of the level (the *coarse rank*) also gets
levels >= 1 whole and the ``Layout`` of the parts' nodes in the global numbering
(a strip's are one contiguous range, a block's generally not).  A cycle on every
slave (``PartMultigrid.cycle``): level 1's rows of its nodes from its part
(``galerkin.from_fine``), a gather of them to the coarse rank, which solves the
global level 1 as one process does (``CoarseSolver.coarse``) and scatters the factors
back, the correction of the part's cells, then the post-smoothing: the four-colour
sweep over the open cells with the halo exchange (``LevelBlock``), and the
flow-ordered pass over the part's own narrow cells.
"""
from __future__ import annotations

import pickle
import time

import numpy as np

from ..field import log_of
from ..jit import njit
from ..mpi.tags import TAG_GATHER, TAG_MG_ARRAY, TAG_MG_HEAD, TAG_MG_LEVELS, TAG_SCATTER
from . import galerkin
from .cycle import BAND, Backoff, CoarseSolver, Multigrid, Options, narrow_cells, open_links
from .hierarchy import Level, build

HEAD = 4          # int64 [nodes, members, entries, level-1 nodes in all] of a part


def narrow_links(problem) -> np.ndarray:
    """The coupling bits that the four-colour sweep relaxes (``cycle.open_links``);
    the ordered pass takes the rest."""
    return open_links(problem, narrow_cells(problem))


# what the coarse rank needs of each level: level 1's rows and pattern, and above it
# how the nodes merge (positions only served the build)
FIRST = ("indptr", "indices", "tpos")
ABOVE = ("indptr", "indices", "tpos", "members", "mptr", "slots", "agg")
NODE, ENTRY = 0, 1        # an array of level 1 with a value per node, or per CSR entry


def _segments(ptr, ids):
    """The CSR pointer of the rows ``ids`` of ``ptr`` put end to end, and where their
    items sit in the whole array."""
    lens = np.diff(ptr)[ids]
    out = np.zeros(len(ids) + 1, dtype=np.int64)
    np.cumsum(lens, out=out[1:])
    at = np.repeat(ptr[ids] - out[:-1], lens) + np.arange(out[-1], dtype=np.int64)
    return out, at


def part_nodes(lv, dec, s):
    """The level-1 nodes (sorted ids) of part s: those whose 2x2 block lies in it
    (every boundary on an even row and column, so each block lies in one part)."""
    r0, r1, c0, c1 = dec.extent(s)
    inside = (lv.posi >= r0 // 2) & (lv.posi <= (r1 - 1) // 2) & \
             (lv.posj >= c0 // 2) & (lv.posj <= (c1 - 1) // 2)
    return np.flatnonzero(inside)


def master_parts(problem, dec, depth):
    """Rank 0's side of the set-up: per part the header and the arrays to send (open
    links, its nodes' members as flat indices of the part's own padded block, mptr
    and indptr of its rows put end to end, and its blocks of slots and leaks), and
    for the coarse rank a manifest (pickled: shapes and dtypes) of the arrays of
    levels >= 1 and of where each part's nodes sit among them, which travel as raw
    buffers.  Level 1's per-cell arrays go only in blocks."""
    open_links = narrow_links(problem)          # first: its distance map is gone before the build
    levels = build(problem.links_p)
    hp, wp = problem.links_p.shape
    parts, order = [], []
    for s in range(dec.parts):
        r0, r1, c0, c1 = dec.extent(s)
        arrays = [dec.block(open_links, s, depth)]
        head = [0, 0, 0, 0]
        if levels:
            lv = levels[0]
            ids = part_nodes(lv, dec, s)
            order.append(ids)
            mptr, at = _segments(lv.mptr, ids)
            indptr, _ = _segments(lv.indptr, ids)
            gi, gj = np.divmod(lv.members[at], wp)
            local = (gi - (r0 + 1 - depth)) * (c1 - c0 + 2) + (gj - c0)
            arrays += [local, mptr, indptr, dec.block(lv.slots.reshape(hp, wp, 8), s, depth),
                       dec.block(lv.leaks.reshape(hp, wp), s, depth)]
            head = [len(ids), int(mptr[-1]), int(indptr[-1]), lv.n]
        parts.append((np.array(head, dtype=np.int64), arrays))
    coarse = [[getattr(lv, f) for f in (ABOVE if k else FIRST)] for k, lv in enumerate(levels)]
    if levels:
        starts = np.zeros(dec.parts + 1, dtype=np.int64)
        np.cumsum([len(ids) for ids in order], out=starts[1:])
        coarse.append([np.concatenate(order).astype(np.int64), starts])
    manifest = pickle.dumps([[(a.dtype.str, a.shape) for a in arrays] for arrays in coarse])
    manifest = np.frombuffer(manifest, dtype=np.uint8)
    return parts, (coarse, manifest, np.array([manifest.size], dtype=np.int64))


def master_sends(comm, prepared, group):
    """Send every slave of ``group`` (0-based, part s on ``group[s]``) its part of
    ``master_parts``; returns the requests (the caller keeps ``prepared`` alive)."""
    parts, (coarse, manifest, size) = prepared
    reqs = []
    for s, (head, arrays) in enumerate(parts):
        dest = group[s] + 1
        reqs.append(comm.Isend(head, dest=dest, tag=TAG_MG_HEAD))
        reqs += [comm.Isend(a, dest=dest, tag=TAG_MG_ARRAY) for a in arrays]
    if coarse:                            # some level-1 node: the coarse rank solves
        dest = group[0] + 1
        reqs += [comm.Isend(size, dest=dest, tag=TAG_MG_LEVELS),
                 comm.Isend(manifest, dest=dest, tag=TAG_MG_LEVELS)]
        reqs += [comm.Isend(a, dest=dest, tag=TAG_MG_LEVELS) for arrays in coarse for a in arrays]
    return reqs


def _receive_levels(world, wait, timeout):
    """The coarse rank's side of ``master_sends``: levels >= 1 as ``Level``s, and
    the ``Layout`` of the parts' nodes."""
    what = "lost rank 0 (multigrid set-up)"
    size = np.zeros(1, dtype=np.int64)
    wait([world.Irecv(size, source=0, tag=TAG_MG_LEVELS)], timeout, what)
    data = np.empty(int(size[0]), dtype=np.uint8)
    wait([world.Irecv(data, source=0, tag=TAG_MG_LEVELS)], timeout, what)
    manifest = pickle.loads(data.tobytes())
    got = [[np.empty(shape, dtype=np.dtype(t)) for t, shape in specs] for specs in manifest]
    wait([world.Irecv(a, source=0, tag=TAG_MG_LEVELS) for arrays in got for a in arrays], timeout, what)
    (order, starts), got = got[-1], got[:-1]
    levels = []
    for k, arrays in enumerate(got):
        f = dict(zip(ABOVE if k else FIRST, arrays))
        n = len(f["indptr"]) - 1
        levels.append(Level(n, f["indptr"], f["indices"], f.get("members"), f.get("mptr"),
                            f.get("slots"), None, None, f.get("agg"), tpos=f["tpos"]))
    return levels, Layout(order, starts, levels[0].indptr)


def _index(ids):
    """A slice where the ids run contiguously (a strip's nodes: its values are sent
    and received in place), else the runs of consecutive ids, (starts, lengths): a
    block's nodes make one run per block row (the numbering is block-row-major)."""
    if not len(ids):
        return slice(0, 0)
    if ids[-1] - ids[0] + 1 == len(ids):
        return slice(int(ids[0]), int(ids[-1]) + 1)
    cut = np.flatnonzero(np.diff(ids) != 1) + 1
    first = np.concatenate([[0], cut])
    return ids[first].astype(np.int64), np.diff(np.concatenate([first, [len(ids)]])).astype(np.int64)


@njit(cache=True)
def _put_runs(full, values, starts, lens):
    """``values`` (compact) into ``full`` at the runs, where fancy indexing would read
    an index per value (measured at 1024^2, 1x2 blocks, the coarse rank's placing and
    taking of a cycle: 6.7 ms, by fancy indexing 9.9 ms, as plain copies 3.1 ms; the
    cycle takes ~190 ms under mpiexec -n 3)."""
    k = 0
    for r in range(starts.shape[0]):
        a = starts[r]
        for t in range(lens[r]):
            full[a + t] = values[k]
            k += 1


@njit(cache=True)
def _take_runs(full, starts, lens, out):
    k = 0
    for r in range(starts.shape[0]):
        a = starts[r]
        for t in range(lens[r]):
            out[k] = full[a + t]
            k += 1


class Layout:
    """Where each part's rows sit in the coarse rank's global level 1: its nodes
    (``order[starts[s]:starts[s + 1]]``, sorted) and their CSR entries, each a slice
    where contiguous (strips, blocks of one column) or runs (the other blocks: their
    values arrive compact and are placed)."""

    def __init__(self, order, starts, indptr):
        self.index = []
        for s in range(len(starts) - 1):
            ids = order[starts[s]:starts[s + 1]]
            self.index.append((_index(ids), _index(_segments(indptr, ids)[1])))
        self.spare = {}

    def size(self, s, kind) -> int:
        ix = self.index[s][kind]
        return ix.stop - ix.start if isinstance(ix, slice) else int(ix[1].sum())

    def in_place(self, s, kind) -> bool:
        """Whether part s's values are received straight into the global array."""
        return isinstance(self.index[s][kind], slice)

    def target(self, full, s, kind, key):
        """Where part s's compact values of ``full`` are received: a view of it, or a
        buffer kept under ``key`` (then ``place`` it)."""
        if self.in_place(s, kind):
            return full[self.index[s][kind]]
        buf = self.spare.get(key)
        if buf is None or buf.dtype != full.dtype:
            buf = self.spare[key] = np.empty(self.size(s, kind), dtype=full.dtype)
        return buf

    def place(self, full, s, kind, values):
        ix = self.index[s][kind]
        if isinstance(ix, slice):
            full[ix] = values
        else:
            _put_runs(full, values, *ix)

    def take(self, full, s, kind):
        """Part s's values of ``full``, compact (a view where contiguous)."""
        ix = self.index[s][kind]
        if isinstance(ix, slice):
            return full[ix]
        out = np.empty(self.size(s, kind), dtype=full.dtype)
        _take_runs(full, *ix, out)
        return out


class PartMultigrid:
    """A slave's part (strip or block) of the distributed cycle (its ``LevelBlock``
    holds the field, the links and the halo); on the coarse rank also levels >= 1
    and their solve.  Its nodes' members are flat indices of its own padded block."""

    def __init__(self, world, block, wait, timeout, sleep=0.0):
        self.world, self.b, self.wait, self.timeout, self.sleep = world, block, wait, timeout, sleep
        self.coarse_seconds = 0.0
        head = np.zeros(HEAD, dtype=np.int64)
        wait([world.Irecv(head, source=0, tag=TAG_MG_HEAD)], timeout, "lost rank 0 (multigrid set-up)")
        self.n, nm, ne, total = (int(v) for v in head)
        self.have_nodes = total > 0          # the same on every slave: all join the coarse solve
        shape = block.links.shape
        self.open_links = np.empty(shape, dtype=np.uint8)
        arrays = [self.open_links]
        if self.have_nodes:
            cells = shape[0] * shape[1]
            self.members = np.empty(nm, dtype=np.int64)
            self.mptr = np.empty(self.n + 1, dtype=np.int64)
            self.indptr = np.empty(self.n + 1, dtype=np.int64)
            self.slots = np.empty(cells * 8, dtype=np.uint8)
            self.leaks = np.empty(cells, dtype=np.uint8)
            arrays += [self.members, self.mptr, self.indptr, self.slots, self.leaks]
        wait([world.Irecv(a, source=0, tag=TAG_MG_ARRAY) for a in arrays], timeout,
             "lost rank 0 (multigrid set-up)")
        self.mg = self.layout = None
        if block.part == 0 and self.have_nodes:
            levels, self.layout = _receive_levels(world, wait, timeout)
            self.mg = CoarseSolver(levels)
        self.bufs = [np.zeros(ne), np.ones(self.n), np.zeros(self.n), np.zeros(self.n),
                     np.zeros(self.n), np.zeros(self.n, dtype=np.int64)]
        self.e = np.ones(self.n)
        self.backoff = Backoff(Options())
        self.power = self.backoff.opt.power

    @property
    def comm(self):
        return self.b.comm

    def begin(self):
        """After ``LevelBlock.begin``: fresh ghosts, the part's flow order (its own
        narrow cells by the potential) and, on the coarse rank, the coarse levels'."""
        b = self.b
        self._exchange()
        d = b.depth
        narrow = (self.open_links == 0) & (b.links != 0)
        narrow[:d] = False                   # the ghost rim: the neighbours' cells
        narrow[narrow.shape[0] - d:] = False
        narrow[:, 0] = narrow[:, -1] = False
        key = log_of(b.fld.m, b.fld.lev).reshape(-1)
        self.flow = galerkin.band_order(np.flatnonzero(narrow), key, BAND)
        if not self.have_nodes:
            return
        # each node's key and share of narrow cells, as ``Multigrid.set_order`` takes them
        nkey = np.zeros(self.n)
        share = np.zeros(self.n)
        if self.n:
            nkey = np.maximum.reduceat(key[self.members], self.mptr[:-1])
            share = np.add.reduceat(narrow.reshape(-1)[self.members].astype(np.float64),
                                    self.mptr[:-1]) / np.diff(self.mptr)
        full = [np.empty(self.mg.levels[0].n) if self.mg else None for _ in range(2)]
        self._gather([nkey, share], full, [NODE, NODE])
        if self.mg is not None:
            self.mg.coarse_order(*full)

    def _gather(self, mine, full, kinds):
        """Each local array into the coarse rank's global one, at its part's nodes or
        entries (``kinds``).  Point to point, not Igatherv, so that a lost slave is
        named."""
        if self.mg is None:
            reqs = [self.comm.Isend(a, dest=0, tag=TAG_GATHER + i) for i, a in enumerate(mine)]
            self.wait(reqs, self.timeout, f"lost rank {self.b._rank(0)} (multigrid gather)",
                      sleep=self.sleep)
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
        self.wait(reqs, self.timeout, lambda pending: self._lost(peers, pending, "gather"),
                  sleep=self.sleep)
        for g, s, kind, buf in got:
            lay.place(g, s, kind, buf)

    def _scatter(self, c):
        """The factors of each slave's nodes from the coarse rank (``c``: all of them)."""
        if self.mg is None:
            self.wait([self.comm.Irecv(self.e, source=0, tag=TAG_SCATTER)], self.timeout,
                      f"lost rank {self.b._rank(0)} (multigrid coarse solve)", sleep=self.sleep)
            return
        lay = self.layout
        self.e[:] = lay.take(c, 0, NODE)
        peers = list(range(1, self.comm.Get_size()))
        out = [lay.take(c, s, NODE) for s in peers]
        reqs = [self.comm.Isend(a, dest=s, tag=TAG_SCATTER) for s, a in zip(peers, out)]
        self.wait(reqs, self.timeout, lambda pending: self._lost(peers, pending, "scatter"),
                  sleep=self.sleep)

    def _lost(self, peers, pending, what):
        lost = sorted({self.b._rank(peers[i]) for i in pending})
        return f"lost rank {', '.join(map(str, lost))} (multigrid {what})"

    def _exchange(self):
        halo = self.b.halo()
        if halo.pending:
            halo.finish(self.b._rank)
        halo.exchange(self.b._rank)

    def cycle(self, between) -> float:
        """One cycle on the part: restrict, coarse solve (on the coarse rank),
        correct, smooth.  Returns this part's gap of the smoothing."""
        b = self.b
        m, lev = b.fld.m, b.fld.lev
        if self.have_nodes:
            we, wd = b.weights
            galerkin.from_fine(m, lev, b.links, we, wd, self.members, self.mptr, self.indptr,
                               self.slots, self.leaks, *self.bufs, 0, self.n, 0)
            t0 = time.perf_counter()
            mg = self.mg
            full = None
            if mg is not None:
                g = mg.bufs[0]
                full = [g.data, g.diag, g.rhs, g.lam, g.sm, g.sl]
            self._gather(self.bufs, full or [None] * 6, [ENTRY] + [NODE] * 5)
            c = None
            if mg is not None:
                mg.opt.power = self.power
                c = mg.coarse()
            self._scatter(c)
            self.coarse_seconds += time.perf_counter() - t0
            galerkin.correct_fine(m, lev, self.e, self.members, self.mptr, self.power, 0, self.n, 0)
            self._exchange()
        between()
        return self.smooth(between)

    def smooth(self, between) -> float:
        """The four-colour sweep over the open cells (the halo as rbgs swaps it), the
        ordered pass over the part's own narrow cells, then fresh ghosts."""
        b = self.b
        links, b.links = b.links, self.open_links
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

    def observe(self, gap: float) -> None:
        """The one-process back-off of the over-correction, on the gap reduced over
        the slaves, so every slave (and the coarse solve) keeps the same power."""
        self.backoff.observe(gap)
        self.power = self.backoff.opt.power


def warm(kb) -> None:
    """Load (or compile) every multigrid kernel a slave calls, with the argument types
    it calls them with, on a tiny grid: no rank stalls the others in its first cycle."""
    from ..problem import Problem
    from ..solvers import initial_field
    problem = Problem.build(np.zeros((40, 40), dtype=bool), [(0, 0)])     # three levels
    fld = initial_field(problem, "flat")
    mg = Multigrid(problem, kb)
    lv, b = mg.levels[0], mg.bufs[0]
    we, wd = problem.weights
    galerkin.from_fine(fld.m, fld.lev, problem.links_p, we, wd, lv.members, lv.mptr, lv.indptr,
                       lv.slots, lv.leaks, b.data, b.diag, b.rhs, b.lam, b.sm, b.sl, 0, lv.n, 0)
    runs = np.zeros(1, dtype=np.int64), np.ones(1, dtype=np.int64)
    for a in (b.data, b.sl):
        _put_runs(a, a[:1].copy(), *runs)
        _take_runs(a, *runs, a[:1].copy())
    coarse = CoarseSolver(mg.levels)
    coarse.coarse_order(np.zeros(lv.n), np.zeros(lv.n))
    galerkin.correct_fine(fld.m, fld.lev, coarse.coarse(), lv.members, lv.mptr, 1.4, 0, lv.n, 0)
    kb.ordered_pass(fld.m, fld.lev, problem.links_p, galerkin.band_order(
        np.flatnonzero(problem.links_p), log_of(fld.m, fld.lev).reshape(-1), BAND), we, wd, 1.0)
