"""Reference kernels in plain numpy: same signatures and, operation for operation,
the same arithmetic as ``numba_kernels``, so tests can compare the two bit for bit."""
import numpy as np

from .layout import DI, DJ, LEVEL_BITS, MAX_LEVEL_STEP, RENORM_BITS, SCALE

_HI = 2.0 ** RENORM_BITS
_LO = 2.0 ** -RENORM_BITS


def _gather(m, lev, links, ii, jj, w_edge, w_diag):
    li = lev[ii, jj].astype(np.int64)
    b = links[ii, jj]
    sums = []
    for ks in (range(4), range(4, 8)):
        s = np.zeros(len(ii))
        for k in ks:
            ni, nj = ii + DI[k], jj + DJ[k]
            d = np.clip(lev[ni, nj].astype(np.int64) - li, -MAX_LEVEL_STEP, MAX_LEVEL_STEP)
            s = s + ((b >> k) & 1) * m[ni, nj] * SCALE[d + MAX_LEVEL_STEP]
        sums.append(s)
    return w_edge * sums[0] + w_diag * sums[1]


def _rel_gap(a, b):
    lo = np.minimum(a, b)
    with np.errstate(divide="ignore", invalid="ignore"):
        g = np.where(lo > 0, np.abs(a - b) / np.where(lo > 0, lo, 1.0), np.where(a == b, 0.0, np.inf))
    return float(g.max()) if g.size else 0.0


def _renorm(x, level):
    out = (x > _HI) | ((x < _LO) & (x > 0))
    e = np.frexp(x)[1].astype(np.int64)
    k = np.where(out, (e + LEVEL_BITS // 2) // LEVEL_BITS, 0)
    return np.ldexp(x, -k * LEVEL_BITS), (level + k).astype(np.int16)


def _cells(links, colour, row0, col0):
    ii, jj = np.nonzero(links[1:-1, 1:-1])
    ii, jj = ii + 1, jj + 1
    if colour is None:
        return ii, jj
    sel = ((((ii + row0) & 1) << 1) | ((jj + col0) & 1)) == colour
    return ii[sel], jj[sel]


def colour_pass(m, lev, links, colour, w_edge, w_diag, omega, row0, col0):
    ii, jj = _cells(links, colour, row0, col0)
    acc = _gather(m, lev, links, ii, jj, w_edge, w_diag)
    old = m[ii, jj]
    gap = _rel_gap(acc, old)
    new = old + omega * (acc - old)
    new = np.where(new < 0.25 * acc, 0.25 * acc, new)
    m[ii, jj], lev[ii, jj] = _renorm(new, lev[ii, jj])
    return gap


def half_sweep(m, lev, links, parity, w_edge, w_diag, omega, row0, col0):
    return max(colour_pass(m, lev, links, 2 * parity + c, w_edge, w_diag, omega, row0, col0)
               for c in range(2))


def sweep(m, lev, links, w_edge, w_diag, omega, row0, col0):
    return max(colour_pass(m, lev, links, c, w_edge, w_diag, omega, row0, col0) for c in range(4))


def jacobi(m_src, lev_src, m_dst, lev_dst, links, w_edge, w_diag):
    ii, jj = _cells(links, None, 0, 0)
    acc = _gather(m_src, lev_src, links, ii, jj, w_edge, w_diag)
    gap = _rel_gap(acc, m_src[ii, jj])
    m_dst[ii, jj], lev_dst[ii, jj] = _renorm(acc, lev_src[ii, jj])
    return gap


def residual(m, lev, links, w_edge, w_diag):
    ii, jj = _cells(links, None, 0, 0)
    return _rel_gap(_gather(m, lev, links, ii, jj, w_edge, w_diag), m[ii, jj])


def jacobi_plain(src, dst, links, w_edge, w_diag):
    """Array-slicing Jacobi in plain float64: the numpy baseline of the benchmark."""
    c = (slice(1, -1), slice(1, -1))
    b = links[c]
    e = np.zeros(b.shape)
    d = np.zeros(b.shape)
    for k in range(8):
        nb = src[1 + DI[k]:src.shape[0] - 1 + DI[k], 1 + DJ[k]:src.shape[1] - 1 + DJ[k]]
        term = ((b >> k) & 1) * nb
        if k < 4:
            e += term
        else:
            d += term
    dst[c] = np.where(b != 0, w_edge * e + w_diag * d, src[c])


def ordered_pass(m, lev, links, order, w_edge, w_diag, omega):
    """Sequential by nature: the reference loops cell by cell (small grids only)."""
    width = m.shape[1]
    gap = 0.0
    for c in order:
        i, j = divmod(int(c), width)
        ii, jj = np.array([i]), np.array([j])
        acc = _gather(m, lev, links, ii, jj, w_edge, w_diag)
        old = m[ii, jj]
        gap = max(gap, _rel_gap(acc, old))
        new = old + omega * (acc - old)
        new = np.where(new < 0.25 * acc, 0.25 * acc, new)
        m[ii, jj], lev[ii, jj] = _renorm(new, lev[ii, jj])
    return gap
