"""Multigrid under mpiexec: rank 0's side of the set-up, and the slaves' factory.

Strips or blocks, every boundary on a multiple of 2^(D+1) rows and columns
(``partition``), so a part holds whole blocks of the nodes of levels 1 to D+1.
Rank 0 builds the hierarchy once (``decompose`` chooses D and the cuts from it,
``master_parts`` lays it out) and sends each slave:
- level 1's rows of its nodes, their members already flat indices of the slave's
  own padded block (so the kernels run on it as on a whole grid), and its block of
  the coupling bits with the narrow cells cleared (tags 17, 18);
- with D > 0, its plan of the relaxed levels (``partition.PartLevel``s, pickled;
  tag 10);
- to the coarse rank (part 0) also the levels from D on, whole, and the ``Layout``
  of the parts' level-D nodes in the global numbering (tag 19).
``receive_part`` is the slave's side: it receives, then builds the
``part.PartMultigrid`` that runs the cycle.
"""
from __future__ import annotations

import json
import os
import pickle

import numpy as np

from ..field import log_of
from ..mpi.tags import TAG_MG_ARRAY, TAG_MG_HEAD, TAG_MG_LEVELS, TAG_MG_PLAN
from . import galerkin
from .clock import CycleClock
from .cycle import BAND, CoarseSolver, Multigrid, narrow_cells, open_links
from .gather import Layout, _put_runs, _take_runs
from .hierarchy import Level, build
from .part import FinePart, PartMultigrid
from .partition import alignment, choose_distributed, plan_levels, segments

CLOCK_ENV = "HARMONIC_MG_CLOCK"
HEAD = 5          # int64 [nodes, members, entries, level-1 nodes in all, relaxed levels] of a part

# what the coarse rank needs of each level: its first level's rows and pattern, and
# below it how the nodes merge (positions only served the build)
FIRST = ("indptr", "indices", "tpos")
ABOVE = ("indptr", "indices", "tpos", "members", "mptr", "slots", "agg")


def narrow_links(problem) -> np.ndarray:
    """The coupling bits that the four-colour sweep relaxes (``cycle.open_links``);
    the ordered pass takes the rest."""
    return open_links(problem, narrow_cells(problem))


def decompose(make, levels):
    """The decomposition and the number of relaxed levels: ``make(align)`` builds a
    decomposition with every cut on a multiple of ``align``; the most levels that
    ``partition.choose_distributed`` allows whose alignment the map can take."""
    dec = make(2)
    rows = min(b - a for a, b in dec.row_ranges)
    cols = min(b - a for a, b in dec.col_ranges)
    d = choose_distributed(levels, dec.parts, rows * dec.dims[0], cols * dec.dims[1], dec.dims)
    while d:
        try:
            return make(alignment(d)), d
        except ValueError:
            d -= 1
    return dec, 0


def master_parts(problem, dec, depth, levels=None, distributed: int = 0, narrow=None):
    """Rank 0's side of the set-up: per part the header, the arrays to send (open
    links, its nodes' members as flat indices of the part's own padded block, mptr
    and indptr of its rows put end to end, and its blocks of slots and leaks) and its
    plan of the relaxed levels; for the coarse rank the arrays of the levels from
    ``distributed`` on and where each part's nodes sit among them, as they are and
    as they travel.  Plans and levels travel as ``pack`` makes them (their arrays
    as raw buffers).  Level 1's
    per-cell arrays go only in blocks.  ``levels``: the hierarchy, if built;
    ``narrow``: ``narrow_links(problem)``, if made."""
    # first: its distance map is gone before the build
    open_links_ = narrow_links(problem) if narrow is None else narrow
    if levels is None:
        levels = build(problem.links_p)
    hp, wp = problem.links_p.shape
    plans = plan_levels(levels, dec, distributed) if levels else []
    parts = []
    for s in range(dec.parts):
        r0, r1, c0, c1 = dec.extent(s)
        arrays = [dec.block(open_links_, s, depth)]
        head = [0, 0, 0, 0, 0]
        blob = None
        if levels:
            lv, ids = levels[0], plans[s]["first"]
            mptr, at = segments(lv.mptr, ids)
            indptr, _ = segments(lv.indptr, ids)
            gi, gj = np.divmod(lv.members[at], wp)
            local = ((gi - (r0 + 1 - depth)) * (c1 - c0 + 2) + (gj - c0)).astype(np.int32)
            arrays += [local, mptr, indptr, dec.block(lv.slots.reshape(hp, wp, 8), s, depth),
                       dec.block(lv.leaks.reshape(hp, wp), s, depth)]
            head = [len(ids), int(mptr[-1]), int(indptr[-1]), lv.n, distributed]
            if distributed:
                blob = pack(plans[s]["levels"])
        parts.append((np.array(head, dtype=np.int64), arrays, blob))
    coarse = [[getattr(lv, f) for f in (ABOVE if k else FIRST)]
              for k, lv in enumerate(levels[distributed:])]
    if levels:
        order = [plans[s]["gathered"] for s in range(dec.parts)]
        starts = np.zeros(dec.parts + 1, dtype=np.int64)
        np.cumsum([len(ids) for ids in order], out=starts[1:])
        coarse.append([np.concatenate(order).astype(np.int64), starts])
    return parts, (coarse, pack(coarse) if coarse else [])


def master_sends(comm, prepared, group):
    """Send every slave of ``group`` (0-based, part s on ``group[s]``) its part of
    ``master_parts``; returns the requests (the caller keeps ``prepared`` alive)."""
    parts, (_, coarse) = prepared
    reqs = []
    for s, (head, arrays, blob) in enumerate(parts):
        dest = group[s] + 1
        reqs.append(comm.Isend(head, dest=dest, tag=TAG_MG_HEAD))
        reqs += [comm.Isend(a, dest=dest, tag=TAG_MG_ARRAY) for a in arrays]
        if blob is not None:
            reqs += [comm.Isend(a, dest=dest, tag=TAG_MG_PLAN) for a in blob]
    # some level-1 node: the coarse rank solves
    reqs += [comm.Isend(a, dest=group[0] + 1, tag=TAG_MG_LEVELS) for a in coarse]
    return reqs


def pack(obj) -> list:
    """``obj`` pickled with its arrays' buffers out of band (protocol 5), as the
    messages that carry it: [pickle's size, buffers], the buffers' sizes, the
    pickle, each buffer.  In band, a 4096^2 part's plan (about 400 MB) took 1 s to
    pickle on rank 0 and 1 to 2 s to come and load on the slave."""
    buffers = []
    data = pickle.dumps(obj, protocol=5, buffer_callback=buffers.append)
    raw = [np.frombuffer(b.raw(), dtype=np.uint8) for b in buffers]
    sizes = np.array([r.size for r in raw], dtype=np.int64)
    return [np.array([len(data), len(raw)], dtype=np.int64), sizes,
            np.frombuffer(data, dtype=np.uint8), *raw]


def _receive_packed(world, wait, timeout, tag):
    """The other side of ``pack``: each buffer is received in place, not copied."""
    what = "lost rank 0 (multigrid set-up)"
    head = np.zeros(2, dtype=np.int64)
    wait([world.Irecv(head, source=0, tag=tag)], timeout, what)
    sizes = np.zeros(int(head[1]), dtype=np.int64)
    wait([world.Irecv(sizes, source=0, tag=tag)], timeout, what)
    data = np.empty(int(head[0]), dtype=np.uint8)
    buffers = [np.empty(int(n), dtype=np.uint8) for n in sizes]
    wait([world.Irecv(a, source=0, tag=tag) for a in [data, *buffers]], timeout, what)
    return pickle.loads(data.tobytes(), buffers=buffers)


def _receive_levels(world, wait, timeout):
    """The coarse rank's side of ``master_sends``: the levels from D on as
    ``Level``s, and the ``Layout`` of the parts' level-D nodes."""
    got = _receive_packed(world, wait, timeout, TAG_MG_LEVELS)
    (order, starts), got = got[-1], got[:-1]
    levels = []
    for k, arrays in enumerate(got):
        f = dict(zip(ABOVE if k else FIRST, arrays))
        n = len(f["indptr"]) - 1
        levels.append(Level(n, f["indptr"], f["indices"], f.get("members"), f.get("mptr"),
                            f.get("slots"), None, None, f.get("agg"), tpos=f["tpos"]))
    return levels, Layout(order, starts, levels[0].indptr)


def receive_part(world, block, wait, timeout, sleep=0.0) -> PartMultigrid:
    """A slave's side of ``master_sends``: receive its part, then build the
    ``PartMultigrid`` that runs it.  With ``HARMONIC_MG_CLOCK`` set (a folder; the
    benchmarks set it) the part times its cycle by level and phase and writes
    the rows there at the end of the round (``write_clock``)."""
    fine, plevels, got = _receive(world, block.links.shape, block.part, wait, timeout)
    coarse = layout = None
    if got is not None:
        levels, layout = got
        coarse = CoarseSolver(levels)
    clock = CycleClock() if os.environ.get(CLOCK_ENV) else None
    return PartMultigrid(block, fine, plevels, coarse, layout, timeout, wait, sleep, clock)


def take_part(world, shape, part: int, wait, timeout) -> None:
    """A part's messages from ``master_sends``, for a block of ``shape``, received and
    let go: a move still under way when the loop ends (``replan.Move.drop``) still
    takes rank 0's sends, so that they complete and the next ones match."""
    _receive(world, shape, part, wait, timeout)


def _receive(world, shape, part: int, wait, timeout):
    """The messages of ``master_sends`` for part ``part`` whose block has ``shape``:
    its ``FinePart``, its relaxed levels' plans, and for the coarse rank the levels
    from D on with their ``Layout`` (else None)."""
    what = "lost rank 0 (multigrid set-up)"
    head = np.zeros(HEAD, dtype=np.int64)
    wait([world.Irecv(head, source=0, tag=TAG_MG_HEAD)], timeout, what)
    n, nm, ne, total, distributed = (int(v) for v in head)
    arrays = [np.empty(shape, dtype=np.uint8)]
    if total:
        cells = shape[0] * shape[1]
        arrays += [np.empty(nm, dtype=np.int32), np.empty(n + 1, dtype=np.int64),
                   np.empty(n + 1, dtype=np.int64), np.empty(cells * 8, dtype=np.uint8),
                   np.empty(cells, dtype=np.uint8)]
    wait([world.Irecv(a, source=0, tag=TAG_MG_ARRAY) for a in arrays], timeout, what)
    fine = FinePart(*arrays, total) if total else FinePart(arrays[0], None, None, None, None, None, 0)
    plevels = _receive_packed(world, wait, timeout, TAG_MG_PLAN) if distributed else []
    got = _receive_levels(world, wait, timeout) if part == 0 and total else None
    return fine, plevels, got


def write_clock(part: PartMultigrid, rank: int) -> None:
    """The part's clock rows as JSON in ``$HARMONIC_MG_CLOCK/rank<rank>.json``."""
    folder = os.environ.get(CLOCK_ENV)
    if part.clock is None or not folder:
        return
    rows = {"rank": rank, "part": part.b.part, "relaxed": part.distributed,
            "rows": part.clock.rows()}
    with open(os.path.join(folder, f"rank{rank}.json"), "w") as f:
        json.dump(rows, f)


def scratch_problem():
    """The tiny problem the warm-ups run on: an open 40 x 40 grid, three levels."""
    from ..problem import Problem
    return Problem.build(np.zeros((40, 40), dtype=bool), [(0, 0)])


def warm(kb) -> None:
    """Load (or compile) every multigrid kernel a slave calls, with the argument types
    it calls them with, on a tiny grid: no rank stalls the others in its first cycle."""
    from ..solvers import initial_field
    problem = scratch_problem()
    fld = initial_field(problem, "flat")
    mg = Multigrid(problem, kb)
    lv, b = mg.levels[0], mg.bufs[0]
    we, wd = problem.weights
    galerkin.from_fine(fld.m, fld.lev, problem.links_p, we, wd, lv.members, lv.mptr, lv.indptr,
                       lv.slots, lv.leaks, *b.equations, 0, lv.n, 0)
    runs = np.zeros(1, dtype=np.int64), np.ones(1, dtype=np.int64)
    for a in (b.data, b.sl):
        _put_runs(a, a[:1].copy(), *runs)
        _take_runs(a, *runs, a[:1].copy())
    coarse = CoarseSolver(mg.levels)
    coarse.coarse_order(np.zeros(lv.n), np.zeros(lv.n))
    galerkin.correct_fine(fld.m, fld.lev, coarse.coarse(), lv.members, lv.mptr, 1.4, 0, lv.n, 0)
    up = mg.levels[1]           # a relaxed level's build: from_coarse with no aggregate map
    galerkin.from_coarse(b.c, b.data, b.rhs, b.lam, b.sm, b.sl, lv.indptr, lv.indices, lv.tpos,
                         np.zeros(0, dtype=np.int32), up.members, up.mptr, up.indptr, up.slots,
                         *mg.bufs[1].equations)
    kb.ordered_pass(fld.m, fld.lev, problem.links_p, galerkin.band_order(
        np.flatnonzero(problem.links_p), log_of(fld.m, fld.lev).reshape(-1), BAND), we, wd, 1.0)
