"""Rank 0's side of the distributed coarse levels: who owns each node, and each
part's rows in a numbering of its own.

Level 1 is built on the slaves from their cells (``galerkin.from_fine``).  The
levels below ``D`` (0-based: ``levels[0]`` is level 1) are also *relaxed* there:
each part holds the rows of the nodes it owns, with the ghost nodes those rows
reach (as a strip holds ghost cells), and builds the next level's rows of its own
nodes (``galerkin.from_coarse``).  Level ``D`` is built on the parts and gathered
onto one slave, which solves it and the levels below it (``CoarseSolver``), as
hypre's BoomerAMG and PETSc's telescope agglomerate only the last few levels.

A node of ``levels[j]`` covers a block of 2^(j+1) x 2^(j+1) cells, so when every cut
lies on a multiple of 2^(D+1) rows and columns (``alignment``), each node of the
levels up to ``D`` lies in one part: its owner.

A part's numbering at a relaxed level: its own nodes first (ascending global id),
then its ghosts, grouped by owner (ascending part, then id), so that each
neighbour's ghosts arrive as one contiguous run.  Its rows keep the global order of
their entries, so every slot into a coarser row (``Level.slots``) stays valid.  The
transposed coupling of an entry to a ghost lives in the neighbour's rows: its value
arrives after the part's own entries (the *cross* values), and ``tpos`` points there.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from ..jit import njit
from .threads import side_by_side

# a level is relaxed on the slaves while it has at least this many nodes a part.
# Measured (scripts/mg_threshold.py, rooms 4096^2, two slaves, best of two runs):
# 512 -> 7 relaxed levels, 38.7 s; 1024 -> 6, 42.0 s; 2048 -> 5, 34.7 s; 8192 -> 4,
# 35.6 s.  Below ~2048 nodes a part a level's visits (2^(l-1) a cycle, each with
# three ghost swaps) cost more in waits and per-visit overhead than its serial
# solve on the coarse rank would
DISTRIBUTE_ABOVE = 2048


def alignment(distributed: int) -> int:
    """The multiple of rows and columns every cut must lie on for ``distributed``
    relaxed levels (level ``distributed`` built on the parts, too)."""
    return 2 ** (distributed + 1)


def choose_distributed(levels, parts: int, rows: int, cols: int, dims) -> int:
    """How many levels (from level 1) to relax on the parts: those with at least
    ``DISTRIBUTE_ABOVE`` nodes a part, leaving the coarse rank at least one level,
    and no more than an aligned cut leaves each part two aligned lines."""
    if parts < 2:
        return 0
    d = 0
    while d < len(levels) - 1 and levels[d].n >= DISTRIBUTE_ABOVE * parts:
        step = alignment(d + 1)
        if rows < 2 * step * dims[0] or cols < 2 * step * dims[1]:
            break
        d += 1
    return d


def node_owner(dec, lv, j: int) -> np.ndarray:
    """The part that owns each node of ``levels[j]`` (positions in blocks of
    2^(j+1) cells)."""
    scale = 2 ** (j + 1)
    r0 = np.array([a for a, _ in dec.row_ranges])
    c0 = np.array([a for a, _ in dec.col_ranges])
    br = np.searchsorted(r0, lv.posi * scale, side="right") - 1
    bc = np.searchsorted(c0, lv.posj * scale, side="right") - 1
    return (br * dec.dims[1] + bc).astype(np.int64)


def segments(ptr, ids):
    """The CSR pointer of the rows ``ids`` of ``ptr`` put end to end, and where their
    items sit in the whole array."""
    lens = np.diff(ptr)[ids]
    out = np.zeros(len(ids) + 1, dtype=np.int64)
    np.cumsum(lens, out=out[1:])
    at = np.empty(out[-1], dtype=np.int32)      # positions of entries: as hierarchy.INDEX
    _fill_segments(np.ascontiguousarray(ptr, dtype=np.int64), np.ascontiguousarray(ids, dtype=np.int64), at)
    return out, at


@njit(cache=True, nogil=True)
def _fill_segments(ptr, ids, at):
    # numpy's repeat-and-arange took 1 s of rank 0's 3.7 s set-up of two parts at 4096^2
    k = 0
    for r in range(len(ids)):
        for x in range(ptr[ids[r]], ptr[ids[r] + 1]):
            at[k] = x
            k += 1


@dataclass
class Neighbour:
    """What one part swaps with part ``part`` at one relaxed level."""
    part: int
    ghost_at: int                 # its nodes among our ghosts: [ghost_at, ghost_at + ghosts)
    ghosts: int
    send_nodes: np.ndarray        # our own nodes it holds as ghosts, in its order
    cross_at: int                 # its transposed couplings among our cross values
    cross: int
    send_entries: np.ndarray      # our entries whose values it needs, in its order


@dataclass
class PartLevel:
    """A part's rows of one relaxed level, and how they reach the next level."""
    n_own: int
    n_ghost: int
    indptr: np.ndarray
    indices: np.ndarray           # int32, in the part's numbering (ghosts after own)
    tpos: np.ndarray              # each entry's transpose: own entries, then cross values
    neighbours: list = field(default_factory=list)
    up_members: np.ndarray = None  # the next level's own nodes' members, in our numbering
    up_mptr: np.ndarray = None
    up_indptr: np.ndarray = None   # the next level's own rows (global entry order)
    up_slots: np.ndarray = None    # each own entry's slot in the next level's rows

    @property
    def entries(self) -> int:
        return int(self.indptr[-1])

    @property
    def n_cross(self) -> int:
        return sum(nb.cross for nb in self.neighbours)


def _part_rows(lv, owner, s, own):
    """Part s's rows of ``lv`` (its own nodes ``own``): the local CSR pointer, the
    global ids of the entries and of their targets, which targets are ghosts, and
    the ghosts sorted by (owner, id)."""
    indptr, at = segments(lv.indptr, own)
    tgt = lv.indices[at]
    outside = owner[tgt] != s
    ghosts = np.unique(tgt[outside])
    ghosts = ghosts[np.lexsort((ghosts, owner[ghosts]))]
    return indptr, at, tgt, outside, ghosts


def _positions(index_sets, size):
    """For disjoint sets of ids (each part's own nodes, or its rows' entries): each
    id's position in its own set.  One array serves every part, where a search per
    part over all the entries cost 2 s at 2048^2."""
    pos = np.zeros(size, dtype=np.int32)         # one per entry of level 1: int32, as INDEX
    for ids in index_sets:
        _number(np.ascontiguousarray(ids, dtype=np.int32), pos)
    return pos


@njit(cache=True, nogil=True)
def _number(ids, pos):
    for k in range(len(ids)):
        pos[ids[k]] = k


def _part_level(levels, j, owners, owns, rows, s, node_at, entry_at) -> PartLevel:
    """Part s's ``PartLevel`` of relaxed level j (its send lists still filed under
    the receiver: ``plan_levels`` hands them over)."""
    lv, up, owner = levels[j], levels[j + 1], owners[j]
    own = owns[j][s]
    indptr, at, tgt, outside, ghosts = rows
    n_own = len(own)
    local = node_at[tgt]
    # the ghosts are sorted by (owner, id): a ghost's place by that key
    key_g = owner[ghosts] * lv.n + ghosts
    far = tgt[outside]
    local[outside] = n_own + np.searchsorted(key_g, owner[far] * lv.n + far)
    tpos = entry_at[lv.tpos[at]]
    neighbours = []
    cross_at = 0
    ghost_at = n_own
    peers = np.unique(owner[ghosts]) if len(ghosts) else np.zeros(0, dtype=np.int64)
    for q in peers:
        q = int(q)
        mine = np.flatnonzero(outside & (owner[tgt] == q))       # our entries to q's nodes
        send_entries = tpos[mine].copy()                         # in q's numbering
        tpos[mine] = len(at) + cross_at + np.arange(len(mine))
        g = ghosts[owner[ghosts] == q]
        neighbours.append(Neighbour(q, ghost_at - n_own, len(g), node_at[g], cross_at,
                                    len(mine), send_entries))
        cross_at += len(mine)
        ghost_at += len(g)
    pl = PartLevel(n_own, len(ghosts), indptr, local.astype(np.int32), tpos.astype(np.int32),
                   neighbours)
    up_own = owns[j + 1][s]
    pl.up_mptr, m_at = segments(up.mptr, up_own)
    pl.up_members = node_at[up.members[m_at]]
    pl.up_indptr, _ = segments(up.indptr, up_own)
    pl.up_slots = up.slots[at]
    return pl


def plan_levels(levels, dec, distributed: int) -> list[dict]:
    """Per part: the structure of every relaxed level (``PartLevel``), and the own
    nodes (ascending ids) of level 1 and of the gathered level ``distributed``:
    ``{"levels": [...], "first": ids, "gathered": ids}``.  The parts' rows of a level
    are built side by side on threads (numpy's gathers and numba's loops let go of
    the GIL): at 4096^2 this is most of rank 0's set-up of two parts, and rank 0's
    cores are otherwise idle while the slaves wait for their parts."""
    parts = dec.parts
    owners = [node_owner(dec, levels[j], j) for j in range(distributed + 1)]
    owns = [[np.flatnonzero(ow == s) for s in range(parts)] for ow in owners]
    plans = [{"levels": [], "first": owns[0][s], "gathered": owns[distributed][s]}
             for s in range(parts)]
    workers = max(1, min(parts, len(os.sched_getaffinity(0))))
    for j in range(distributed):
        lv, owner = levels[j], owners[j]
        rows = side_by_side(lambda s: _part_rows(lv, owner, s, owns[j][s]), range(parts), workers)
        node_at = _positions(owns[j], lv.n)          # a node's id in its owner's numbering
        entry_at = _positions([r[1] for r in rows], lv.indices.shape[0])
        made = side_by_side(lambda s: _part_level(levels, j, owners, owns, rows[s], s, node_at,
                                                  entry_at), range(parts), workers)
        for s, pl in enumerate(made):
            plans[s]["levels"].append(pl)
    # the send lists above are in the sender's numbering, but were filed under the
    # receiver: hand each to the part that sends it
    for j in range(distributed):
        got = [plans[s]["levels"][j].neighbours for s in range(parts)]
        sends = {}
        for s in range(parts):
            for nb in got[s]:
                sends[nb.part, s] = (nb.send_nodes, nb.send_entries)
        for s in range(parts):
            for nb in got[s]:
                nb.send_nodes, nb.send_entries = sends[s, nb.part]
    return plans
