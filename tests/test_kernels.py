"""Kernels: numba against the numpy reference, bit for bit; colour passes against
the fused sweep; sub-blocks against the whole grid; the extended exponent."""
import math

import numpy as np
import pytest

from harmonic_mpi.field import ExtField
from harmonic_mpi.kernels import numba_kernels as nk, numpy_kernels as npk
from harmonic_mpi.problem import Problem
from conftest import pinch_map


def _random_field(problem, seed=0, spread=3000.0):
    """A deep, rough field: log V uniform in [-spread, 0], so neighbours sit on different levels."""
    rng = np.random.default_rng(seed)
    log_v = np.where(problem.reach, -spread * rng.random(problem.shape), -np.inf)
    log_v[problem.goal] = 0.0
    return ExtField.from_log(log_v)


@pytest.fixture(params=[9, 5])
def problem(request):
    b = pinch_map(24, seed=3)
    b[12, 12] = False
    return Problem.build(b, [(12, 12)], kernel=request.param)


@pytest.mark.parametrize("omega", [1.0, 1.6])
def test_colour_pass_numba_equals_numpy(problem, omega):
    we, wd = problem.weights
    a, b = _random_field(problem), _random_field(problem)
    for colour in range(4):
        ga = nk.colour_pass(a.m, a.lev, problem.links_p, colour, we, wd, omega, 0, 0)
        gb = npk.colour_pass(b.m, b.lev, problem.links_p, colour, we, wd, omega, 0, 0)
        assert ga == gb
    assert np.array_equal(a.m, b.m) and np.array_equal(a.lev, b.lev)


def test_sweep_is_four_colour_passes(problem):
    we, wd = problem.weights
    a, b, c = (_random_field(problem, 1) for _ in range(3))
    for _ in range(3):
        nk.sweep(a.m, a.lev, problem.links_p, we, wd, 1.3, 0, 0)
        npk.sweep(c.m, c.lev, problem.links_p, we, wd, 1.3, 0, 0)
        for colour in range(4):
            nk.colour_pass(b.m, b.lev, problem.links_p, colour, we, wd, 1.3, 0, 0)
    assert np.array_equal(a.m, b.m) and np.array_equal(a.lev, b.lev)
    assert np.array_equal(a.m, c.m) and np.array_equal(a.lev, c.lev)


@pytest.mark.parametrize("row0, col0", [(0, 0), (1, 0), (0, 1), (3, 7)])
def test_half_sweeps_are_colour_pairs(problem, row0, col0):
    we, wd = problem.weights
    a, b, c = (_random_field(problem, 8) for _ in range(3))
    for parity in (0, 1, 0):
        ga = nk.half_sweep(a.m, a.lev, problem.links_p, parity, we, wd, 1.2, row0, col0)
        gc = npk.half_sweep(c.m, c.lev, problem.links_p, parity, we, wd, 1.2, row0, col0)
        gb = max(nk.colour_pass(b.m, b.lev, problem.links_p, 2 * parity + k, we, wd, 1.2, row0, col0)
                 for k in range(2))
        assert ga == gb == gc
    assert np.array_equal(a.m, b.m) and np.array_equal(a.lev, b.lev)
    assert np.array_equal(a.m, c.m) and np.array_equal(a.lev, c.lev)


def test_jacobi_residual_ordered_numba_equal_numpy(problem):
    we, wd = problem.weights
    f = _random_field(problem, 2)
    outs = []
    for k in (nk, npk):
        dst = f.copy()
        gap = k.jacobi(f.m, f.lev, dst.m, dst.lev, problem.links_p, we, wd)
        outs.append((gap, dst.m, dst.lev, k.residual(f.m, f.lev, problem.links_p, we, wd)))
    assert outs[0][0] == outs[1][0] == outs[0][3] == outs[1][3]
    assert np.array_equal(outs[0][1], outs[1][1]) and np.array_equal(outs[0][2], outs[1][2])
    order = np.flatnonzero(problem.links_p)[::-1].astype(np.int64)
    a, b = f.copy(), f.copy()
    assert (nk.ordered_pass(a.m, a.lev, problem.links_p, order, we, wd, 1.2)
            == npk.ordered_pass(b.m, b.lev, problem.links_p, order, we, wd, 1.2))
    assert np.array_equal(a.m, b.m) and np.array_equal(a.lev, b.lev)


def test_plain_jacobi_numba_equals_numpy_and_extended(problem):
    we, wd = problem.weights
    rng = np.random.default_rng(4)
    src = np.where(problem.links_p | problem.moves_p, rng.random(problem.links_p.shape), 0.0) + 0.5
    d1, d2 = src.copy(), src.copy()
    nk.jacobi_plain(src, d1, problem.links_p, we, wd)
    npk.jacobi_plain(src, d2, problem.links_p, we, wd)
    assert np.array_equal(d1, d2)
    # a shallow field on one level: the extended kernel is the plain one
    lev = np.zeros(src.shape, dtype=np.int16)
    m_dst, lev_dst = src.copy(), lev.copy()
    nk.jacobi(src, lev, m_dst, lev_dst, problem.links_p, we, wd)
    assert np.array_equal(m_dst, d1) and not lev_dst.any()


def test_colour_pass_on_strips_equals_whole_grid():
    """The decomposition contract: a strip with ghost rows and its global row offset
    relaxes exactly like the same rows of the whole grid."""
    b = pinch_map(30, seed=5)
    b[15, 3] = False
    p = Problem.build(b, [(3, 15)])
    we, wd = p.weights
    whole = _random_field(p, 6)
    strips = [(0, 11), (11, 30)]                       # interior rows [lo, hi)
    parts = []
    for lo, hi in strips:                             # block rows lo..hi+1 incl. ghosts
        parts.append([whole.m[lo:hi + 2].copy(), whole.lev[lo:hi + 2].copy(),
                      p.links_p[lo:hi + 2].copy(), lo])
    for colour in range(4):
        nk.colour_pass(whole.m, whole.lev, p.links_p, colour, we, wd, 1.0, 0, 0)
        for m, lev, links, lo in parts:
            nk.colour_pass(m, lev, links, colour, we, wd, 1.0, lo, 0)
        # halo exchange: refresh each strip's ghost rows from its neighbour's interior
        (m0, l0, _, _), (m1, l1, _, lo1) = parts
        m0[-1], l0[-1] = m1[1], l1[1]
        m1[0], l1[0] = m0[-2], l0[-2]
    got = np.vstack([parts[0][0][1:-1], parts[1][0][1:-1]])
    assert np.array_equal(got, whole.m[1:-1])


def test_extended_exponent_corridor_far_below_float64():
    """A one-cell corridor 1200 long: V_i = sinh((N+1-i)a) / sinh((N+1)a) with
    cosh(a) = 5/2 (nine-point), log V at the far end about -1880: float64 alone is 0."""
    n = 1200
    b = np.ones((3, n + 2), dtype=bool)
    b[1, 1:n + 2] = False
    p = Problem.build(b, [(1, 1)])
    we, wd = p.weights
    m_cells = n                                       # relaxing cells 2..n+1, dead end after
    a = math.acosh(2.5)
    i = np.arange(1, m_cells + 1)
    exact = (np.log1p(-np.exp(-2 * (m_cells + 1 - i) * a)) - np.log1p(-np.exp(-2 * (m_cells + 1) * a))
             - i * a)
    f = ExtField.from_log(np.where(p.reach, -a * np.arange(n + 2)[None, :] * 0.9, -np.inf))
    f.m[2, 2] = 1.0
    for _ in range(3000):
        gap = nk.sweep(f.m, f.lev, p.links_p, we, wd, 1.0, 0, 0)
        if math.log1p(gap) < 1e-13:
            break
    got = f.to_log()[1, 2:n + 2]
    assert got[-1] < -1800
    assert np.allclose(got, exact, rtol=1e-10, atol=1e-9)


def test_log_of_in_bands_is_the_whole_formula_and_round_trips():
    """log_of adds the levels a band of rows at a time (to spare a field-sized
    float64); it must give the one-expression formula's bits, -inf where m is 0, on
    fields taller than a band, on strided slices and on one cell."""
    from harmonic_mpi.field import _LEVEL_LOG, _ROWS, log_of
    rng = np.random.default_rng(4)
    h = 2 * _ROWS + 37
    log_v = np.where(rng.random((h, 9)) < 0.1, -np.inf, -3000.0 * rng.random((h, 9)))
    f = ExtField.from_log(log_v)
    with np.errstate(divide="ignore"):
        whole = np.log(f.m) + f.lev.astype(np.float64) * _LEVEL_LOG
    assert np.array_equal(log_of(f.m, f.lev), whole)
    got = f.to_log()
    assert np.array_equal(np.isneginf(got), np.isneginf(log_v))
    ok = np.isfinite(log_v)
    assert np.max(np.abs(got[ok] - log_v[ok])) < 1e-9
    assert np.array_equal(log_of(f.m[1::3, 2:], f.lev[1::3, 2:]), whole[1::3, 2:])
    assert log_of(f.m[5, 3], f.lev[5, 3]) == whole[5, 3]
