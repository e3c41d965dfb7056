"""Coarse operators from the current field, and the corrections they send back.

The correction is multiplicative: a node's cells are all multiplied by the node's
factor e, so the field stays positive and every sum below adds terms of one sign.
Summing the equations of a node's cells, weighted by nothing (the unscaled ones),
and dividing by the node's mass s = sum of its cells' V gives the coarse equation

    d_P e_P - sum_Q a_PQ e_Q = g_P,         e = 1 when the field is exact,

whose coefficients are ratios of neighbouring V: O(1) at any dynamic range.  The
mass s is kept in the kernels' extended exponent (mantissa and level), so that a
coarser level can be built from this one in the same way.
"""
from __future__ import annotations

import math

import numpy as np

from ..jit import njit
from ..kernels.layout import DI, DJ, LEVEL_BITS, MAX_LEVEL_STEP, RENORM_BITS, SCALE
from .hierarchy import INTERNAL, MAX_ROW

_HI = 2.0 ** RENORM_BITS
_LO = 2.0 ** -RENORM_BITS
_HALF = LEVEL_BITS // 2
E_MAX = 2.0 ** 600        # a factor per cycle is clipped to [1/E_MAX, E_MAX]
C_MAX = 2.0 ** 600        # and a coarse iterate to [C_MIN, C_MAX], so no mass overflows
C_MIN = 2.0 ** -600


@njit(inline="always")
def _sc(d):
    if d == 0:                    # the common case: one level (a predictable branch)
        return 1.0
    return SCALE[min(max(d, -MAX_LEVEL_STEP), MAX_LEVEL_STEP) + MAX_LEVEL_STEP]


@njit(inline="always")
def _norm(s, ref):
    """A node's mass as mantissa in [2^-64, 2^64] and level."""
    if s > 2.0 ** 64 or (0.0 < s < 2.0 ** -64):
        k = (math.frexp(s)[1] + _HALF) // LEVEL_BITS
        return math.ldexp(s, -k * LEVEL_BITS), ref + k
    return s, ref


@njit(cache=True)
def from_fine(m, lev, links, w_edge, w_diag, members, mptr, indptr, slots, leaks,
              data, diag, rhs, lam, sm, sl, lo=0, hi=-1, offset=0):
    """Level 1's coefficients from the fine field (mantissas ``m``, levels ``lev``).
    ``slots``: ``hierarchy.fine_slots``, so every coupling is added without a branch;
    ``leaks``: each cell's couplings to held cells (``hierarchy.fine_leaks``).  A node's
    reference level is its first cell's: the levels of a node's cells differ by one
    at most near the solution, and ``_sc`` clips the transients.

    Only nodes ``lo`` to ``hi`` (-1: the last) are built, and a member's flat index
    ``c`` is ``c - offset`` in ``m``, ``lev``, ``links``, ``leaks`` (and ``slots``, 8 an
    index): a slave passes its strip's arrays, ghost rows included, and its nodes."""
    wp = m.shape[1]
    off = DI * wp + DJ
    wk = np.array([w_edge] * 4 + [w_diag] * 4)
    if hi < 0:
        hi = mptr.shape[0] - 1
    mf = m.reshape(-1)
    lf = lev.reshape(-1)
    lk = links.reshape(-1)
    loc = np.zeros(MAX_ROW + 2)
    for node in range(lo, hi):
        ref = np.int64(lf[members[mptr[node]] - offset])
        row = indptr[node]
        ln = indptr[node + 1] - row
        for q in range(ln + 2):
            loc[q] = 0.0
        s = 0.0
        leak = 0.0
        for t in range(mptr[node], mptr[node + 1]):
            c = members[t] - offset
            vc = mf[c] * _sc(lf[c] - ref)
            s += vc
            b = np.int64(lk[c])
            for k in range(8):
                loc[slots[c * 8 + k]] += ((b >> k) & 1) * wk[k] * mf[c + off[k]] * _sc(lf[c + off[k]] - ref)
            leak += vc * ((leaks[c] & 15) * w_edge + (leaks[c] >> 4) * w_diag)
        if s > 0.0:
            inv = 1.0 / s
            for q in range(ln):
                data[row + q] = loc[q] * inv
            diag[node] = 1.0 - loc[ln] * inv
            rhs[node] = loc[ln + 1] * inv
            lam[node] = leak * inv
        else:                     # a node of cells at V = 0: hold it
            for q in range(ln):
                data[row + q] = 0.0
            diag[node] = 1.0
            rhs[node] = 1.0
            lam[node] = 1.0
        sm[node], sl[node] = _norm(s, ref)


@njit(cache=True)
def from_coarse(c, f_data, f_rhs, f_lam, f_sm, f_sl, f_indptr, f_indices, f_tpos,
                agg, members, mptr, indptr, slots, data, diag, rhs, lam, sm, sl):
    """Level l+1's coefficients from level l's (``f_*``) and its iterate ``c``.

    The diagonal is summed by columns, as GTH does for Markov chains: a node's
    diagonal is what its cells lose to other nodes plus what leaks out of the grid,
    all positive terms, where subtracting the internal couplings from the total
    would cancel to nothing on a large, well-coupled node."""
    n = mptr.shape[0] - 1
    data[:] = 0.0
    for node in range(n):
        ref = -(1 << 40)
        for t in range(mptr[node], mptr[node + 1]):
            ref = max(ref, f_sl[members[t]])
        s = 0.0
        dcol = 0.0
        leak = 0.0
        g = 0.0
        row = indptr[node]
        for t in range(mptr[node], mptr[node + 1]):
            a = members[t]
            u = f_sm[a] * _sc(f_sl[a] - ref)
            s += u * c[a]
            leak += u * c[a] * f_lam[a]
            g += u * f_rhs[a]
            out = 0.0
            for e in range(f_indptr[a], f_indptr[a + 1]):
                slot = slots[e]
                if slot == INTERNAL:
                    continue
                b = f_indices[e]
                data[row + slot] += u * f_data[e] * c[b]
                out += f_sm[b] * _sc(f_sl[b] - ref) * f_data[f_tpos[e]]
            dcol += c[a] * (u * f_lam[a] + out)
        if s > 0.0 and dcol > 0.0:
            for e in range(row, indptr[node + 1]):
                data[e] /= s
            diag[node] = dcol / s
            rhs[node] = g / s
            lam[node] = leak / s
        else:                     # cells at V = 0, or cut off: hold the node
            for e in range(row, indptr[node + 1]):
                data[e] = 0.0
            diag[node] = 1.0
            rhs[node] = 1.0
            lam[node] = 1.0
        sm[node], sl[node] = _norm(s, ref)


@njit(cache=True)
def gauss_seidel_lists(c, data, diag, rhs, indptr, indices, first, then, sweeps):
    """Gauss-Seidel on a coarse level: the nodes of ``first``, then those of ``then``."""
    for _ in range(sweeps):
        for lst in (first, then):
            for t in range(lst.shape[0]):
                a = lst[t]
                acc = rhs[a]
                for e in range(indptr[a], indptr[a + 1]):
                    acc += data[e] * c[indices[e]]
                c[a] = min(max(acc / diag[a], C_MIN), C_MAX)


@njit(cache=True)
def band_order(items, key, band):
    """``items`` sorted by ``-key`` in bands of width ``band`` (a counting sort: stable,
    so the items of one band keep their order).  Items with key -inf come last."""
    n = items.shape[0]
    top = -np.inf
    low = np.inf
    for t in range(n):
        k = key[items[t]]
        if k > top:
            top = k
        if k < low and k > -np.inf:
            low = k
    if n == 0 or top == -np.inf:
        return items.copy()
    nb = int((top - low) / band) + 2
    if nb > 32 * n + 2:                   # bounded work: at most 32 bands an item
        band = (top - low) / (32 * n)
        nb = 32 * n + 2
    count = np.zeros(nb + 1, dtype=np.int64)
    which = np.empty(n, dtype=np.int64)
    for t in range(n):
        k = key[items[t]]
        b = nb - 1 if k == -np.inf else min(int((top - k) / band), nb - 2)
        which[t] = b
        count[b + 1] += 1
    for b in range(nb):
        count[b + 1] += count[b]
    out = np.empty(n, dtype=np.int64)
    for t in range(n):
        out[count[which[t]]] = items[t]
        count[which[t]] += 1
    return out


@njit(cache=True)
def dense_solve(data, diag, rhs, indptr, indices):
    """Gaussian elimination without pivoting (an M-matrix needs none), for the
    coarsest level.  Returns the solution."""
    n = diag.shape[0]
    a = np.zeros((n, n))
    b = rhs.copy()
    for i in range(n):
        a[i, i] = diag[i]
        for e in range(indptr[i], indptr[i + 1]):
            a[i, indices[e]] -= data[e]
    for k in range(n):
        p = a[k, k]
        for i in range(k + 1, n):
            if a[i, k] != 0.0:
                f = a[i, k] / p
                for j in range(k + 1, n):
                    a[i, j] -= f * a[k, j]
                b[i] -= f * b[k]
    x = np.empty(n)
    for i in range(n - 1, -1, -1):
        acc = b[i]
        for j in range(i + 1, n):
            acc -= a[i, j] * x[j]
        x[i] = acc / a[i, i]
    return x


@njit(cache=True)
def _clip(e, power):
    if not (e > 0.0):                 # 0 or nan: no information, keep the cell
        return 1.0
    if power != 1.0:
        e = e ** power
    return min(max(e, 1.0 / E_MAX), E_MAX)


@njit(cache=True)
def correct_coarse(c, e, agg_members, mptr, power):
    """c of each level-l node times its parent's factor."""
    n = mptr.shape[0] - 1
    for node in range(n):
        f = _clip(e[node], power)
        for t in range(mptr[node], mptr[node + 1]):
            c[agg_members[t]] *= f


@njit(cache=True)
def correct_cells(m, lev, e, agg, power):
    """The fine field times its nodes' factors, cell by cell in memory order (``agg``:
    each padded cell's node, -1 for held cells)."""
    mf = m.reshape(-1)
    lf = lev.reshape(-1)
    f = np.empty(e.shape[0])
    for node in range(e.shape[0]):
        f[node] = _clip(e[node], power)
    for cell in range(mf.shape[0]):
        node = agg[cell]
        if node < 0:
            continue
        x = mf[cell] * f[node]
        if x > _HI or (x < _LO and x > 0.0):
            level = lf[cell]
            ex = math.frexp(x)[1]
            k = (ex + _HALF) // LEVEL_BITS
            x = math.ldexp(x, -k * LEVEL_BITS)
            lf[cell] = level + k
        mf[cell] = x


@njit(cache=True)
def correct_fine(m, lev, e, members, mptr, power, lo=0, hi=-1, offset=0):
    """The fine field's cells times their node's factor, renormalised (nodes ``lo``
    to ``hi``, flat indices less ``offset``: as ``from_fine``)."""
    mf = m.reshape(-1)
    lf = lev.reshape(-1)
    if hi < 0:
        hi = mptr.shape[0] - 1
    for node in range(lo, hi):
        f = _clip(e[node], power)
        for t in range(mptr[node], mptr[node + 1]):
            cell = members[t] - offset
            x = mf[cell] * f
            level = lf[cell]
            if x > _HI or (x < _LO and x > 0.0):
                ex = math.frexp(x)[1]
                k = (ex + _HALF) // LEVEL_BITS
                x = math.ldexp(x, -k * LEVEL_BITS)
                level += k
            mf[cell] = x
            lf[cell] = level
