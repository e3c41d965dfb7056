"""The aggregates of every level: which cells (then which coarse nodes) merge.

Level 0 is the grid's relaxing cells.  A node of level l+1 is a part of a 2x2 block
of level-l nodes (blocks in global coordinates, so a strip's blocks are the grid's):
the nodes of the block that couplings inside the block join.  A one-cell wall
through a block therefore leaves two nodes, and a maze's corridors never merge
with the corridor on the other side of a wall, whose potential may be e^300 apart.

Only the structure lives here (who is whose parent, the sparsity of each coarse
operator, where each fine coupling lands in it); the values depend on the current
field and are rebuilt every cycle (``galerkin``).
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ..jit import njit
from ..kernels.layout import DI, DJ
from .threads import side_by_side

INTERNAL = 255      # slot of a coupling inside one aggregate
DIRICHLET = 254     # slot of a coupling to a held cell (goal, patch border)
MAX_ROW = 253       # couplings of one coarse node, at most
RUN_MIN = 65536     # items a thread takes at least (fewer: one thread does all)
# INDEX: members, block positions and transpose positions are int32, not int64: at
# 4096² they were 31 of the hierarchy's 68 B a cell, and int32 holds a padded grid's
# flat index, and a level's entries, up to about 46,000² cells.


@njit(cache=True)
def _find(lab, a):
    while lab[a] != a:
        lab[a] = lab[lab[a]]
        a = lab[a]
    return a


@njit(cache=True)
def fine_aggregates(links, row0, col0):
    """Parts of the 2x2 blocks of relaxing cells.  Returns ``agg`` (coarse node of
    each padded cell, -1 for held cells), the members (flat padded indices) listed by
    node with ``mptr``, and each node's block position (global block row, column)."""
    hp, wp = links.shape
    h, w = hp - 2, wp - 2
    agg = np.full(hp * wp, -1, dtype=np.int32)
    members = np.empty(hp * wp, dtype=np.int32)            # INDEX, above
    nmax = ((h + 3) // 2) * ((w + 3) // 2) * 2 + 1
    mptr = np.zeros(nmax + 1, dtype=np.int64)
    posi = np.empty(nmax, dtype=np.int32)
    posj = np.empty(nmax, dtype=np.int32)
    ci = np.empty(4, dtype=np.int64)
    cj = np.empty(4, dtype=np.int64)
    lab = np.empty(4, dtype=np.int64)
    ids = np.empty(4, dtype=np.int64)
    nid = 0
    nm = 0
    for gb in range(row0 >> 1, ((row0 + h - 1) >> 1) + 1):
        for gc in range(col0 >> 1, ((col0 + w - 1) >> 1) + 1):
            cnt = 0
            for g in range(2 * gb, 2 * gb + 2):
                if g < row0 or g >= row0 + h:
                    continue
                for q in range(2 * gc, 2 * gc + 2):
                    if q < col0 or q >= col0 + w:
                        continue
                    i, j = g - row0 + 1, q - col0 + 1
                    if links[i, j]:
                        ci[cnt], cj[cnt] = i, j
                        cnt += 1
            if cnt == 0:
                continue
            for a in range(cnt):
                lab[a] = a
                ids[a] = -1
            for a in range(cnt):
                for b in range(a + 1, cnt):
                    for k in range(8):
                        if ci[a] + DI[k] == ci[b] and cj[a] + DJ[k] == cj[b]:
                            if (links[ci[a], cj[a]] >> k) & 1:
                                ra, rb = _find(lab, a), _find(lab, b)
                                lab[max(ra, rb)] = min(ra, rb)
            for a in range(cnt):
                r = _find(lab, a)
                if ids[r] < 0:
                    ids[r] = nid
                    posi[nid], posj[nid] = gb, gc
                    nid += 1
            # emit members grouped by node id (ids of this block are consecutive)
            lo = nid
            for a in range(cnt):
                r = ids[_find(lab, a)]
                if r < lo:
                    lo = r
            for node in range(lo, nid):
                for a in range(cnt):
                    if ids[_find(lab, a)] == node:
                        members[nm] = ci[a] * wp + cj[a]
                        agg[ci[a] * wp + cj[a]] = node
                        nm += 1
                mptr[node + 1] = nm
    return agg, members[:nm], mptr[:nid + 1], posi[:nid], posj[:nid]


@njit(cache=True)
def coarse_aggregates(n, posi, posj, indptr, indices):
    """Parts of the 2x2 blocks of level-l nodes (positions ``posi, posj``, couplings
    in CSR ``indptr, indices``): the same outputs as ``fine_aggregates``."""
    pi0, pj0 = posi.min() >> 1, posj.min() >> 1
    nbj = (posj.max() >> 1) - pj0 + 1
    nblk = ((posi.max() >> 1) - pi0 + 1) * nbj
    key = ((posi >> 1) - pi0) * nbj + ((posj >> 1) - pj0)
    start = np.zeros(nblk + 1, dtype=np.int64)      # counting sort of the nodes by block
    for a in range(n):
        start[key[a] + 1] += 1
    for b in range(nblk):
        start[b + 1] += start[b]
    fill = start[:-1].copy()
    order = np.empty(n, dtype=np.int64)
    for a in range(n):
        order[fill[key[a]]] = a
        fill[key[a]] += 1
    lab = np.arange(n)
    for a in range(n):
        for t in range(indptr[a], indptr[a + 1]):
            b = indices[t]
            if key[b] == key[a]:
                ra, rb = _find(lab, a), _find(lab, b)
                lab[max(ra, rb)] = min(ra, rb)
    agg = np.full(n, -1, dtype=np.int32)
    members = np.empty(n, dtype=np.int32)
    mptr = np.zeros(n + 1, dtype=np.int64)
    qi = np.empty(n, dtype=np.int32)
    qj = np.empty(n, dtype=np.int32)
    nid = 0
    nm = 0
    for blk in range(nblk):
        lo = nid
        for t in range(start[blk], start[blk + 1]):
            r = _find(lab, order[t])
            if agg[r] < 0:
                agg[r] = nid
                qi[nid], qj[nid] = posi[order[t]] >> 1, posj[order[t]] >> 1
                nid += 1
        for node in range(lo, nid):
            for t in range(start[blk], start[blk + 1]):
                a = order[t]
                if agg[_find(lab, a)] == node:
                    members[nm] = a
                    nm += 1
            mptr[node + 1] = nm
    for a in range(n):
        agg[a] = agg[_find(lab, a)]
    return agg, members[:nm], mptr[:nid + 1], qi[:nid], qj[:nid]


@njit(cache=True, nogil=True)
def _fine_rows(links, agg, members, mptr, marker, where, indptr, indices, slots, counting,
               lo, hi):
    """One pass over the couplings of level-1 nodes ``lo`` to ``hi``.  ``counting``:
    each node's number of distinct neighbours into ``indptr[node + 1]`` (``indices``:
    scratch of n + 1); else fill ``indices`` from the row starts ``indptr``, and
    ``slots``.  Returns whether a row outgrew MAX_ROW.  The slot lookup is written
    out in the loop: as a compiled helper returning (slot, count) it was not inlined,
    and its calls made this pass 11 times slower (0.31 s against 0.028 s at 1024^2).
    ``marker`` and ``where`` are the caller's, one pair per thread."""
    wp = links.shape[1]
    off = DI * wp + DJ
    bad = False
    for node in range(lo, hi):
        c = 0
        row = 0 if counting else indptr[node]
        for t in range(mptr[node], mptr[node + 1]):
            cell = members[t]
            b = links.flat[cell]
            for k in range(8):
                if not (b >> k) & 1:
                    continue
                q = agg[cell + off[k]]
                if q < 0:
                    continue
                if q == node:
                    slots[cell, k] = INTERNAL
                    continue
                if marker[q] != node:       # q's slot in node's row, appended when first met
                    marker[q] = node
                    where[q] = c
                    indices[row + c] = q
                    c += 1
                slot = where[q]
                bad |= slot >= MAX_ROW
                slots[cell, k] = min(slot, MAX_ROW)
        if counting:
            indptr[node + 1] = c
    return bad


def _cores() -> int:
    return len(os.sched_getaffinity(0))


def _ranges(n: int) -> list:
    """``n`` items cut into one run per usable core (at least ``RUN_MIN`` a run)."""
    k = max(1, min(_cores(), n // RUN_MIN))
    cuts = [n * i // k for i in range(k + 1)]
    return list(zip(cuts[:-1], cuts[1:]))


def _spread(fn, n: int) -> list:
    """``fn(lo, hi)`` over ``_ranges(n)``, side by side on threads (the loops are
    numba's with the GIL let go); the results in order."""
    runs = _ranges(n)
    return side_by_side(lambda r: fn(*r), runs, len(runs))


def fine_pattern(links, agg, members, mptr):
    """CSR sparsity of level 1 and each fine coupling's slot in its node's row
    (counted, then filled, by the same pass, each over runs of nodes on threads)."""
    n = len(mptr) - 1
    runs = _ranges(n)
    # per thread: marker, where, and the counting pass's row (a level-1 node has at
    # most 4 cells of 8 couplings, so at most 32 neighbours)
    scratch = [(np.full(n, -1, dtype=np.int64), np.zeros(n, dtype=np.int64),
                np.empty(33, dtype=np.int64)) for _ in runs]
    indptr = np.zeros(n + 1, dtype=np.int64)
    slots = np.full((links.size, 8), DIRICHLET, dtype=np.uint8)

    def rows(lo, hi, indices, counting):
        marker, where, row = scratch[runs.index((lo, hi))]
        return _fine_rows(links, agg, members, mptr, marker, where, indptr,
                          row if counting else indices, slots, counting, lo, hi)
    _spread(lambda lo, hi: rows(lo, hi, None, True), n)
    indptr = np.cumsum(indptr)
    indices = np.empty(indptr[-1], dtype=np.int64)
    for marker, _, _ in scratch:
        marker[:] = -1
    bad = any(_spread(lambda lo, hi: rows(lo, hi, indices, False), n))
    return indptr, indices, slots, bad


@njit(cache=True, nogil=True)
def _fine_slots(links, agg, mptr, members, indptr, slots, xs, lo, hi):
    wp = links.shape[1]
    off = DI * wp + DJ
    for node in range(lo, hi):
        ln = indptr[node + 1] - indptr[node]
        for t in range(mptr[node], mptr[node + 1]):
            c = members[t]
            b = links.flat[c]
            for k in range(8):
                if not (b >> k) & 1:
                    xs[c * 8 + k] = ln
                elif slots[c, k] == INTERNAL:
                    xs[c * 8 + k] = ln
                elif slots[c, k] == DIRICHLET or agg[c + off[k]] < 0:
                    xs[c * 8 + k] = ln + 1
                else:
                    xs[c * 8 + k] = slots[c, k]


def fine_slots(links, agg, mptr, members, indptr, slots):
    """Each fine coupling's slot as an index into its node's row extended by two:
    [0, len) the off-diagonal entries, len what stays inside the node (and the
    uncoupled directions, which add 0), len + 1 what goes to a held cell.  Lets
    ``galerkin.from_fine`` add every coupling without a branch.  Flat, one byte a
    coupling; a held cell's stay 0.  Runs of nodes on threads."""
    xs = np.zeros(links.size * 8, dtype=np.uint8)
    _spread(lambda lo, hi: _fine_slots(links, agg, mptr, members, indptr, slots, xs, lo, hi),
            mptr.shape[0] - 1)
    return xs


@njit(cache=True)
def fine_leaks(links):
    """Per cell, how many of its edge (low 4 bits) and corner (high 4 bits)
    neighbours take nothing back: blocked, held (a goal) or outside."""
    hp, wp = links.shape
    off = DI * wp + DJ
    out = np.zeros(hp * wp, dtype=np.uint8)
    lk = links.reshape(-1)
    for c in range(wp, hp * wp - wp):
        if lk[c] == 0:
            continue
        e = 0
        d = 0
        for k in range(8):
            if not ((lk[c] >> k) & 1 and lk[c + off[k]] != 0):
                if k < 4:
                    e += 1
                else:
                    d += 1
        out[c] = e | (d << 4)
    return out


@njit(cache=True)
def _coarse_rows(indptr, indices, agg, members, mptr, marker, where, cptr, cind, slots,
                 counting):
    """As ``_fine_rows``, one level up: the couplings are level l's CSR entries."""
    bad = False
    for node in range(mptr.shape[0] - 1):
        c = 0
        row = 0 if counting else cptr[node]
        for t in range(mptr[node], mptr[node + 1]):
            a = members[t]
            for e in range(indptr[a], indptr[a + 1]):
                q = agg[indices[e]]
                if q == node:
                    continue
                if marker[q] != node:       # q's slot in node's row, appended when first met
                    marker[q] = node
                    where[q] = c
                    cind[row + c] = q
                    c += 1
                slot = where[q]
                bad |= slot >= MAX_ROW
                slots[e] = min(slot, MAX_ROW)
        if counting:
            cptr[node + 1] = c
    return bad


def coarse_pattern(indptr, indices, agg, members, mptr):
    """CSR sparsity of level l+1 from level l's, and each level-l entry's slot."""
    n = len(mptr) - 1
    marker = np.full(n, -1, dtype=np.int64)
    where = np.zeros(n, dtype=np.int64)
    cptr = np.zeros(n + 1, dtype=np.int64)
    slots = np.full(indices.shape[0], INTERNAL, dtype=np.uint8)
    _coarse_rows(indptr, indices, agg, members, mptr, marker, where, cptr,
                 np.empty(n + 1, dtype=np.int64), slots, True)
    cptr = np.cumsum(cptr)
    cind = np.empty(cptr[-1], dtype=np.int64)
    marker[:] = -1
    bad = _coarse_rows(indptr, indices, agg, members, mptr, marker, where, cptr, cind, slots,
                       False)
    return cptr, cind, slots, bad


@njit(cache=True, nogil=True)
def _transpose_rows(indptr, indices, tpos, lo, hi):
    for a in range(lo, hi):
        for e in range(indptr[a], indptr[a + 1]):
            b = indices[e]
            tpos[e] = -1
            for f in range(indptr[b], indptr[b + 1]):
                if indices[f] == a:
                    tpos[e] = f
                    break


def transpose_positions(indptr, indices):
    """For each entry (a, b), the position of (b, a): the pattern is symmetric.
    Runs of rows on threads."""
    tpos = np.empty(indices.shape[0], dtype=np.int32)
    _spread(lambda lo, hi: _transpose_rows(indptr, indices, tpos, lo, hi), indptr.shape[0] - 1)
    return tpos


@dataclass
class Level:
    """A coarse level: its nodes' parents one level up are in the next Level."""
    n: int
    indptr: np.ndarray          # CSR sparsity of the off-diagonal couplings
    indices: np.ndarray
    members: np.ndarray         # the finer level's nodes (level 1: padded cells), by node
    mptr: np.ndarray
    slots: np.ndarray           # each finer coupling's slot in this level's rows
    posi: np.ndarray
    posj: np.ndarray
    agg: np.ndarray = None      # each finer node's node here (level 1: each padded cell's)
    leaks: np.ndarray = None    # level 1: each cell's couplings to held cells (fine_leaks)
    tpos: np.ndarray = None     # transpose positions of this level's entries


class HierarchyError(RuntimeError):
    """The aggregation met a shape it cannot hold (a node with too many neighbours)."""


def build(links_p: np.ndarray, row0: int = 0, col0: int = 0, coarsest: int = 96,
          min_ratio: float = 0.85) -> list[Level]:
    """Coarse levels until at most ``coarsest`` nodes remain, or a level no longer
    shrinks below ``min_ratio`` of the one before."""
    agg, members, mptr, posi, posj = fine_aggregates(links_p, row0, col0)
    n = len(mptr) - 1
    if n == 0:
        return []
    indptr, indices, slots, bad = fine_pattern(links_p, agg, members, mptr)
    if bad:
        raise HierarchyError("a level-1 node has more than 253 neighbours")
    slots = fine_slots(links_p, agg, mptr, members, indptr, slots)
    indices = indices.astype(np.int32)
    levels = [Level(n, indptr, indices, members, mptr, slots, posi, posj, agg,
                    tpos=transpose_positions(indptr, indices), leaks=fine_leaks(links_p))]
    while levels[-1].n > coarsest:
        lv = levels[-1]
        agg, members, mptr, posi, posj = coarse_aggregates(lv.n, lv.posi, lv.posj, lv.indptr,
                                                           lv.indices)
        n = len(mptr) - 1
        if n > min_ratio * lv.n:
            break
        indptr, indices, slots, bad = coarse_pattern(lv.indptr, lv.indices, agg, members, mptr)
        if bad:
            raise HierarchyError(f"a level-{len(levels) + 1} node has more than 253 neighbours")
        indices = indices.astype(np.int32)
        levels.append(Level(n, indptr, indices, members, mptr, slots, posi, posj, agg,
                            tpos=transpose_positions(indptr, indices)))
    return levels
