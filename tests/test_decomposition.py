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
