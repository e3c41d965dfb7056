"""Compiled kernels (numba).  Same signatures as ``numpy_kernels``; see ``layout``.

Every kernel works on a block with one ghost layer and never writes Dirichlet cells
(``links == 0``), so the strip and block decompositions reuse them unchanged.
``row0, col0`` are the global coordinates of the block's element [0, 0]: colours are
global, which keeps a colour pass bit-identical however the grid is cut.
"""
import math

import numpy as np
from numba import njit

from .layout import LEVEL_BITS, MAX_LEVEL_STEP, RENORM_BITS, SCALE

_HI = 2.0 ** RENORM_BITS
_LO = 2.0 ** -RENORM_BITS
_HALF = LEVEL_BITS // 2


@njit(inline="always")
def _scale(lev, i, j, li):
    d = min(max(lev[i, j] - li, -MAX_LEVEL_STEP), MAX_LEVEL_STEP)
    return SCALE[d + MAX_LEVEL_STEP]


@njit(inline="always")
def _gather_plain(m, links, i, j, w_edge, w_diag):
    b = links[i, j]
    e = ((b & 1) * m[i, j + 1] + ((b >> 1) & 1) * m[i - 1, j]
         + ((b >> 2) & 1) * m[i, j - 1] + ((b >> 3) & 1) * m[i + 1, j])
    d = (((b >> 4) & 1) * m[i - 1, j + 1] + ((b >> 5) & 1) * m[i - 1, j - 1]
         + ((b >> 6) & 1) * m[i + 1, j - 1] + ((b >> 7) & 1) * m[i + 1, j + 1])
    return w_edge * e + w_diag * d


@njit(inline="always")
def _gather_scaled(m, lev, links, i, j, w_edge, w_diag):
    b = links[i, j]
    li = lev[i, j]
    e = ((b & 1) * m[i, j + 1] * _scale(lev, i, j + 1, li)
         + ((b >> 1) & 1) * m[i - 1, j] * _scale(lev, i - 1, j, li)
         + ((b >> 2) & 1) * m[i, j - 1] * _scale(lev, i, j - 1, li)
         + ((b >> 3) & 1) * m[i + 1, j] * _scale(lev, i + 1, j, li))
    d = (((b >> 4) & 1) * m[i - 1, j + 1] * _scale(lev, i - 1, j + 1, li)
         + ((b >> 5) & 1) * m[i - 1, j - 1] * _scale(lev, i - 1, j - 1, li)
         + ((b >> 6) & 1) * m[i + 1, j - 1] * _scale(lev, i + 1, j - 1, li)
         + ((b >> 7) & 1) * m[i + 1, j + 1] * _scale(lev, i + 1, j + 1, li))
    return w_edge * e + w_diag * d


@njit(inline="always")
def _gather(m, lev, links, i, j, w_edge, w_diag):
    """Kernel sum over the coupled neighbours of (i, j), in units of cell (i, j)'s level.
    Branch-free (bits multiply) because branchy inlined code compiled 5x slower; the
    common all-one-level neighbourhood skips the scale table (x * 1.0 is exact, so
    both paths give the same bits)."""
    li = lev[i, j]
    if (lev[i, j + 1] == li and lev[i - 1, j] == li and lev[i, j - 1] == li
            and lev[i + 1, j] == li and lev[i - 1, j + 1] == li and lev[i - 1, j - 1] == li
            and lev[i + 1, j - 1] == li and lev[i + 1, j + 1] == li):
        return _gather_plain(m, links, i, j, w_edge, w_diag)
    return _gather_scaled(m, lev, links, i, j, w_edge, w_diag)


@njit(inline="always")
def _rel_gap(a, b):
    """|log a - log b| in the cheap form |a - b| / min(a, b) (log1p of it is exact)."""
    lo = min(a, b)
    if lo > 0.0:
        return abs(a - b) / lo
    if a == b:
        return 0.0
    return np.inf


@njit(inline="always")
def _renorm(x, level):
    if x > _HI or (x < _LO and x > 0.0):
        e = math.frexp(x)[1]
        k = (e + _HALF) // LEVEL_BITS
        x = math.ldexp(x, -k * LEVEL_BITS)
        level += k
    return x, level


@njit(inline="always")
def _relax(m, lev, links, i, j, w_edge, w_diag, omega):
    acc = _gather(m, lev, links, i, j, w_edge, w_diag)
    old = m[i, j]
    gap = _rel_gap(acc, old)
    new = old + omega * (acc - old)
    if new < 0.25 * acc:          # over-relaxation far from convergence: stay positive
        new = 0.25 * acc
    m[i, j], lev[i, j] = _renorm(new, lev[i, j])
    return gap


@njit(cache=True)
def _relax_row(m, lev, links, i, jstart, w_edge, w_diag, omega):
    gap = 0.0
    for j in range(jstart, m.shape[1] - 1, 2):
        if links[i, j]:
            g = _relax(m, lev, links, i, j, w_edge, w_diag, omega)
            if g > gap:
                gap = g
    return gap


@njit(cache=True)
def colour_pass(m, lev, links, colour, w_edge, w_diag, omega, row0, col0):
    """Relax the cells of one of the four colours in place (SOR; omega=1 is Gauss-Seidel).
    Returns the largest relative residual seen before the update."""
    pi = (colour >> 1) & 1
    pj = colour & 1
    gap = 0.0
    for i in range(1, m.shape[0] - 1):
        if ((i + row0) & 1) == pi:
            jstart = 1 if ((1 + col0) & 1) == pj else 2
            g = _relax_row(m, lev, links, i, jstart, w_edge, w_diag, omega)
            if g > gap:
                gap = g
    return gap


@njit(cache=True)
def half_sweep(m, lev, links, parity, w_edge, w_diag, omega, row0, col0):
    """Colours 2*parity and 2*parity+1: the rows of one parity, even columns then odd
    ones in each row.  Same bits as those two ``colour_pass`` calls: the second colour
    reads the first only within its own row, so a strip needs no halo in between."""
    j_even = 1 if ((1 + col0) & 1) == 0 else 2
    gap = 0.0
    for i in range(1, m.shape[0] - 1):
        if ((i + row0) & 1) == parity:
            gap = max(gap, _relax_row(m, lev, links, i, j_even, w_edge, w_diag, omega))
            gap = max(gap, _relax_row(m, lev, links, i, 3 - j_even, w_edge, w_diag, omega))
    return gap


@njit(cache=True)
def sweep(m, lev, links, w_edge, w_diag, omega, row0, col0):
    """All four colours in one cache-friendly pass: colours 0, 1 of an even row, then
    colours 2, 3 of the odd row above it.  Same bits as four ``colour_pass`` calls."""
    nrow = m.shape[0] - 2
    j_even = 1 if ((1 + col0) & 1) == 0 else 2
    j_odd = 3 - j_even
    r = 1 if ((1 + row0) & 1) == 0 else 2
    gap = 0.0
    while r <= nrow + 1:
        if r <= nrow:
            gap = max(gap, _relax_row(m, lev, links, r, j_even, w_edge, w_diag, omega))
            gap = max(gap, _relax_row(m, lev, links, r, j_odd, w_edge, w_diag, omega))
        if r - 1 >= 1:
            gap = max(gap, _relax_row(m, lev, links, r - 1, j_even, w_edge, w_diag, omega))
            gap = max(gap, _relax_row(m, lev, links, r - 1, j_odd, w_edge, w_diag, omega))
        r += 2
    return gap


@njit(cache=True)
def jacobi(m_src, lev_src, m_dst, lev_dst, links, w_edge, w_diag):
    """One Jacobi sweep src -> dst (the paper's iteration).  Returns the largest
    relative residual of src."""
    gap = 0.0
    for i in range(1, m_src.shape[0] - 1):
        for j in range(1, m_src.shape[1] - 1):
            if links[i, j]:
                acc = _gather(m_src, lev_src, links, i, j, w_edge, w_diag)
                g = _rel_gap(acc, m_src[i, j])
                if g > gap:
                    gap = g
                m_dst[i, j], lev_dst[i, j] = _renorm(acc, lev_src[i, j])
    return gap


@njit(cache=True)
def residual(m, lev, links, w_edge, w_diag):
    """Largest relative residual |V - K V| / min(V, K V) over the active cells."""
    gap = 0.0
    for i in range(1, m.shape[0] - 1):
        for j in range(1, m.shape[1] - 1):
            if links[i, j]:
                g = _rel_gap(_gather(m, lev, links, i, j, w_edge, w_diag), m[i, j])
                if g > gap:
                    gap = g
    return gap


@njit(cache=True)
def jacobi_plain(src, dst, links, w_edge, w_diag):
    """Jacobi sweep in plain float64 V = 1 - U (no extended exponent): the kernel's
    speed limit, branch-free so that it vectorises.  Only for shallow fields."""
    for i in range(1, src.shape[0] - 1):
        for j in range(1, src.shape[1] - 1):
            v = _gather_plain(src, links, i, j, w_edge, w_diag)
            dst[i, j] = v if links[i, j] else src[i, j]


@njit(cache=True)
def ordered_pass(m, lev, links, order, w_edge, w_diag, omega):
    """SOR over the cells in ``order`` (flat indices into the block), in place.
    Ordered outwards from the goal, a pass carries a correction down a corridor in
    one go instead of one cell per sweep.  Returns the largest relative residual."""
    width = m.shape[1]
    gap = 0.0
    for n in range(order.shape[0]):
        c = order[n]
        g = _relax(m, lev, links, c // width, c % width, w_edge, w_diag, omega)
        if g > gap:
            gap = g
    return gap
