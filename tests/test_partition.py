"""The distributed coarse levels' plan (``multigrid/partition.py``): every node of the
levels up to D in one part, and each part's rows, in its own numbering, the global
rows: after its ghosts and cross values are swapped as the node halo swaps them,
every entry reads its global target and its global transpose; the next level's
members and slots are the global ones."""
import numpy as np
import pytest

from harmonic_mpi.maps.synthetic import narrow_rooms
from harmonic_mpi.mpi.decomposition import Decomposition
from harmonic_mpi.multigrid import partition as P
from harmonic_mpi.multigrid.distributed import decompose
from harmonic_mpi.multigrid.hierarchy import build
from harmonic_mpi.problem import Problem


@pytest.fixture(scope="module")
def hierarchy():
    b = narrow_rooms(256, seed=1)
    p = Problem.build(b, [(255, 255)])
    return p, build(p.links_p)


def _swap(plans, j, values):
    """Each part's copy of level j's (data, c) with its ghosts and cross values filled
    from their owners' copies, as ``NodeHalo.nodes`` and ``cross`` fill them."""
    for s, plan in enumerate(plans):
        pl = plan["levels"][j]
        data, c = values[s]
        for nb in pl.neighbours:
            theirs = plans[nb.part]["levels"][j]
            back = next(x for x in theirs.neighbours if x.part == s)
            their_data, their_c = values[nb.part]
            lo = theirs.n_own + back.ghost_at
            their_c[lo:lo + back.ghosts] = c[nb.send_nodes]
            lo = theirs.entries + back.cross_at
            their_data[lo:lo + back.cross] = data[nb.send_entries]


@pytest.mark.parametrize("parts, dims", [(2, None), (3, None), (4, (2, 2))])
def test_each_parts_rows_are_the_global_rows(hierarchy, parts, dims):
    p, levels = hierarchy
    active = p.links_p[1:-1, 1:-1] != 0
    d = 2
    if dims:
        dec = Decomposition.blocks(active, parts, dims, align=P.alignment(d))
    else:
        dec = Decomposition.strips(active, parts, align=P.alignment(d))
    assert all(a % 8 == 0 for a, _ in dec.row_ranges + dec.col_ranges)
    plans = P.plan_levels(levels, dec, d)
    owners = [P.node_owner(dec, levels[j], j) for j in range(d + 1)]
    rng = np.random.default_rng(0)
    for j in range(d):
        lv, up = levels[j], levels[j + 1]
        # every node of level j + 1 is made of nodes of one part
        assert np.array_equal(owners[j + 1][np.repeat(np.arange(up.n), np.diff(up.mptr))],
                              owners[j][up.members])
        data, c = rng.random(lv.indices.shape[0]), rng.random(lv.n)
        values, rows = [], []
        for s in range(parts):
            pl, own = plans[s]["levels"][j], np.flatnonzero(owners[j] == s)
            _, at = P.segments(lv.indptr, own)
            mine = np.zeros(pl.entries + pl.n_cross), np.zeros(pl.n_own + pl.n_ghost)
            mine[0][:pl.entries], mine[1][:pl.n_own] = data[at], c[own]
            values.append(mine)
            rows.append((pl, own, at))
        _swap(plans, j, values)
        for s, (pl, own, at) in enumerate(rows):
            mine_data, mine_c = values[s]
            assert pl.n_ghost > 0 and pl.n_cross > 0          # every part has a neighbour
            assert np.array_equal(mine_c[pl.indices], c[lv.indices[at]]), (j, s)
            assert np.array_equal(mine_data[pl.tpos], data[lv.tpos[at]]), (j, s)
            up_own = np.flatnonzero(owners[j + 1] == s)
            _, m_at = P.segments(up.mptr, up_own)
            assert np.array_equal(own[pl.up_members], up.members[m_at])
            assert np.array_equal(pl.up_slots, up.slots[at])
    gathered = np.concatenate([plan["gathered"] for plan in plans])
    assert np.array_equal(np.sort(gathered), np.arange(levels[d].n))


def test_the_levels_relaxed_follow_the_nodes_a_part_and_the_map(hierarchy):
    """Levels with at least DISTRIBUTE_ABOVE nodes a part are relaxed on the parts,
    one level is always left to the coarse rank, and a map too small for the
    alignment falls back to fewer levels (at least whole 2x2 blocks)."""
    p, levels = hierarchy
    active = p.links_p[1:-1, 1:-1] != 0
    sizes = [lv.n for lv in levels]
    for parts in (1, 2, 3):
        dec, d = decompose(lambda a: Decomposition.strips(active, parts, align=a), levels)
        want = 0 if parts == 1 else sum(1 for n in sizes[:-1] if n >= P.DISTRIBUTE_ABOVE * parts)
        assert d == want, (parts, sizes, d)
        assert all(a % P.alignment(d) == 0 for a, _ in dec.row_ranges)
    thin = active[:24]                                   # 24 rows: no part gets 2 x 8 of them
    dec, d = decompose(lambda a: Decomposition.strips(thin, 2, align=a), levels)
    assert d <= 1 and all(a % 2 == 0 for a, _ in dec.row_ranges)
