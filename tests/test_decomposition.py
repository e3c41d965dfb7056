"""Ownership ranges: balanced by relaxing cells, every part non-empty, blocks with
ghost rows cut from the global padded arrays."""
import numpy as np
import pytest

from harmonic_mpi.mpi.decomposition import Decomposition, balanced_split


def test_balanced_split_equal_and_weighted():
    assert balanced_split(np.ones(12), 3) == [(0, 4), (4, 8), (8, 12)]
    # rows with no relaxing cells cost (almost) nothing: the work is split, not the rows
    w = np.r_[np.zeros(10), np.ones(10) * 50, np.zeros(10)]
    (a0, a1), (b0, b1) = balanced_split(w, 2)
    assert abs(w[a0:a1].sum() - w[b0:b1].sum()) <= 50
    assert balanced_split(np.ones(5), 5) == [(i, i + 1) for i in range(5)]
    with pytest.raises(ValueError, match="cannot split"):
        balanced_split(np.ones(3), 4)


def test_strips_and_blocks_cover_the_grid_once():
    rng = np.random.default_rng(0)
    active = rng.random((37, 23)) < 0.6
    for dec in (Decomposition.strips(active, 4), Decomposition.blocks(active, 4, (2, 2)),
                Decomposition.blocks(active, 3, (1, 3))):
        seen = np.zeros(active.shape, int)
        for s in range(dec.parts):
            r0, r1, c0, c1 = dec.extent(s)
            seen[r0:r1, c0:c1] += 1
            assert dec.owner(c0, r0) == s and dec.owner(c1 - 1, r1 - 1) == s
        assert (seen == 1).all()
    d = Decomposition.blocks(active, 4, (2, 2))
    assert d.neighbour(0, 1, 1) == 3 and d.neighbour(0, -1, 0) is None and d.neighbour(1, 1, -1) == 2


@pytest.mark.parametrize("depth", [1, 2])
def test_block_with_ghost_rows(depth):
    h, w = 9, 5
    arr_p = np.arange((h + 2) * (w + 2)).reshape(h + 2, w + 2) + 1
    dec = Decomposition.strips(np.ones((h, w), bool), 3)
    for s in range(3):
        r0, r1, _, _ = dec.extent(s)
        blk = dec.block(arr_p, s, depth)
        assert blk.shape == (r1 - r0 + 2 * depth, w + 2)
        assert np.array_equal(blk[depth:-depth], arr_p[r0 + 1:r1 + 1])      # own rows
        for k in range(depth):                                              # ghosts
            above, below = r0 + 1 - depth + k, r1 + 1 + k
            want_above = arr_p[above] if above >= 0 else 0
            want_below = arr_p[below] if below < h + 2 else 0
            assert np.array_equal(blk[k], np.broadcast_to(want_above, (w + 2,)))
            assert np.array_equal(blk[-depth + k], np.broadcast_to(want_below, (w + 2,)))


def test_blocks_on_even_rows_and_columns():
    active = np.ones((61, 47), dtype=bool)
    active[:, :20] = False                    # the work is in the right-hand columns
    dec = Decomposition.blocks(active, 6, (2, 3), even=True)
    for ranges, n in ((dec.row_ranges, 61), (dec.col_ranges, 47)):
        assert ranges[0][0] == 0 and ranges[-1][1] == n and all(a % 2 == 0 for a, _ in ranges)
        assert all(b == a2 for (_, b), (a2, _) in zip(ranges, ranges[1:]))
    work = [active[:, a:b].sum() for a, b in dec.col_ranges]
    assert max(work) - min(work) <= 2 * 61     # balanced to a column pair
    with pytest.raises(ValueError, match="whole column pairs"):
        Decomposition.blocks(active, 25, (1, 25), even=True)
    with pytest.raises(ValueError, match="whole row pairs"):
        Decomposition.blocks(active, 32, (32, 1), even=True)


@pytest.mark.parametrize("dims,depth", [((1, 1), 1), ((3, 1), 2), ((1, 3), 1), ((2, 2), 1), ((3, 2), 1)])
def test_multigrid_rows_of_a_part_are_the_global_rows(dims, depth):
    """Each part's level-1 rows, built by ``from_fine`` on its own padded block from
    what rank 0 sends it (members as local flat indices, its blocks of slots and
    leaks) and placed by the coarse rank's ``Layout``, are the global rows bit for
    bit; its correction changes its own cells as the global one does."""
    from harmonic_mpi.maps.synthetic import rooms
    from harmonic_mpi.multigrid import galerkin
    from harmonic_mpi.multigrid.distributed import master_parts
    from harmonic_mpi.multigrid.gather import ENTRY, NODE, Layout
    from harmonic_mpi.multigrid.hierarchy import build
    from harmonic_mpi.problem import Problem
    from harmonic_mpi.solvers import initial_field

    blocked = rooms(90, room=20, door=4, seed=3)[:61, :83]        # odd height and width
    goal = tuple(int(v) for v in np.argwhere(~blocked)[0][::-1])
    p = Problem.build(blocked, [goal])
    fld = initial_field(p, "corridor")
    fld.m[...] *= np.random.default_rng(0).uniform(0.5, 2.0, fld.m.shape)   # no smooth field
    we, wd = p.weights
    lv = build(p.links_p)[0]

    def buffers(n, ne):
        return [np.zeros(ne), np.ones(n), np.zeros(n), np.zeros(n), np.zeros(n),
                np.zeros(n, dtype=np.int64)]

    want = buffers(lv.n, lv.indices.shape[0])
    galerkin.from_fine(fld.m, fld.lev, p.links_p, we, wd, lv.members, lv.mptr, lv.indptr,
                       lv.slots, lv.leaks, *want)
    e = np.random.default_rng(1).uniform(0.5, 2.0, lv.n)
    fixed = fld.copy()
    galerkin.correct_cells(fixed.m, fixed.lev, e, lv.agg, 1.4)

    dec = Decomposition.blocks(p.links_p[1:-1, 1:-1] != 0, dims[0] * dims[1], dims, even=True)
    parts, (coarse, _) = master_parts(p, dec, depth)
    order, starts = coarse[-1]
    layout = Layout(order, starts, coarse[0][0])
    assert np.array_equal(np.sort(order), np.arange(lv.n))       # every node in one part
    got = [np.full_like(a, -7) for a in want]
    for s, (head, arrays, plan) in enumerate(parts):
        n, _, ne, total, distributed = (int(v) for v in head)
        assert plan is None and distributed == 0
        assert total == lv.n
        _, members, mptr, indptr, slots, leaks = arrays
        m, lev = dec.block(fld.m, s, depth), dec.block(fld.lev, s, depth)
        mine = buffers(n, ne)
        galerkin.from_fine(m, lev, dec.block(p.links_p, s, depth), we, wd, members, mptr, indptr,
                           slots.reshape(-1), leaks.reshape(-1), *mine, 0, n, 0)
        for g, a, kind in zip(got, mine, [ENTRY] + [NODE] * 5):
            layout.place(g, s, kind, a)
        galerkin.correct_fine(m, lev, layout.take(e, s, NODE), members, mptr, 1.4, 0, n, 0)
        own = (slice(depth, -depth), slice(1, -1))
        fm, fl = dec.block(fixed.m, s, depth), dec.block(fixed.lev, s, depth)
        assert np.array_equal(m[own], fm[own]) and np.array_equal(lev[own], fl[own]), s
    for g, w in zip(got, want):
        assert np.array_equal(g, w)
