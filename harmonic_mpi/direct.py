"""Direct solve of the harmonic problem in the estimate-scaled frame.

With V_i = exp(phi_i) W_i, phi an estimate of log V, the equations become
W_i - sum_j w_ij exp(phi_j - phi_i) W_j = sum_goal w_ig exp(-phi_i): a sparse
M-matrix whose solution W is O(1) wherever phi is fair, so float64 holds it even
where V itself is e^-100000.  LU of an M-matrix needs no pivoting and its
triangular solves add terms of one sign only, so every W_i comes out with full
relative accuracy (no cancellation) -- the property descent needs far from the goal.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from .jit import njit

from .kernels.layout import DI, DJ

_W_LIMIT = 500.0   # |log W| beyond this: rescale by the solution and solve again


# neighbours in row-major order of their index, so each CSC column comes out sorted:
# NW, N, NE, W, (the cell), E, SW, S, SE as layout indices
_COLUMN_ORDER = np.array([5, 1, 4, 2, -1, 0, 6, 3, 7], dtype=np.int64)


@njit(cache=True)
def _assemble(links, phi_p, index, w_edge, w_diag, n):
    """CSC arrays of the scaled matrix and the right-hand side, one pass over the
    relaxing cells.  The couplings are symmetric, so column j holds the rows of j's
    coupled neighbours: A[i, j] = -w_ij exp(phi_j - phi_i)."""
    indptr = np.zeros(n + 1, dtype=np.int64)
    indices = np.empty(9 * n, dtype=np.int64)
    data = np.empty(9 * n)
    rhs = np.zeros(n)
    hp, wp = links.shape
    nz = 0
    col = 0
    for i in range(hp):
        for j in range(wp):
            if links[i, j] == 0:
                continue
            here = phi_p[i, j]
            for t in range(9):
                k = _COLUMN_ORDER[t]
                if k < 0:
                    indices[nz] = col
                    data[nz] = 1.0
                    nz += 1
                    continue
                if not (links[i, j] >> k) & 1:
                    continue
                a, b = i + DI[k], j + DJ[k]
                wk = w_edge if k < 4 else w_diag
                row = index[a, b]
                if row >= 0:                   # A[row, col]: the neighbour's equation
                    indices[nz] = row
                    data[nz] = -wk * np.exp(here - phi_p[a, b])
                    nz += 1
                else:                          # a goal (Dirichlet) neighbour: to the rhs
                    rhs[col] += wk * np.exp(phi_p[a, b] - here)
            col += 1
            indptr[col] = nz
    return indptr, indices[:nz], data[:nz], rhs


@_assemble.numpy
def _assemble_numpy(links, phi_p, index, w_edge, w_diag, n):
    """``_assemble`` a neighbour direction at a time (``jit.without_numba``): the same
    entries, in the same order within each column, and each right-hand side summed in
    the same order; equal to the bit where numpy's exp is libm's (on an AVX-512
    machine numpy has its own, up to 1 ulp apart)."""
    ai, aj = np.nonzero(links)                  # row-major: the columns' order
    cols = np.arange(n)
    bits, here = links[ai, aj], phi_p[ai, aj]
    rows, at, data, rank = [], [], [], []
    rhs = np.zeros(n)
    for t, k in enumerate(_COLUMN_ORDER):
        if k < 0:
            rows.append(cols), at.append(cols), data.append(np.ones(n)), rank.append(np.full(n, t))
            continue
        has = np.flatnonzero((bits >> k) & 1)
        a, b = ai[has] + DI[k], aj[has] + DJ[k]
        wk = w_edge if k < 4 else w_diag
        row = index[a, b]
        inner, goal = row >= 0, row < 0
        rows.append(row[inner]), at.append(has[inner]), rank.append(np.full(np.count_nonzero(inner), t))
        data.append(-wk * np.exp(here[has[inner]] - phi_p[a[inner], b[inner]]))
        np.add.at(rhs, has[goal], wk * np.exp(phi_p[a[goal], b[goal]] - here[has[goal]]))
    at, rank = np.concatenate(at), np.concatenate(rank)
    order = np.lexsort((rank, at))
    indptr = np.concatenate(([0], np.cumsum(np.bincount(at, minlength=n))))
    return indptr, np.concatenate(rows)[order], np.concatenate(data)[order], rhs


def scaled_system(problem, phi: np.ndarray):
    """Matrix, right-hand side and the (row, col) block indices of the relaxing cells."""
    links = problem.links_p
    ai, aj = np.nonzero(links)
    n = len(ai)
    index = np.full(links.shape, -1, dtype=np.int64)
    index[ai, aj] = np.arange(n)
    phi_p = np.full(links.shape, -np.inf)
    phi_p[1:-1, 1:-1] = phi
    w_edge, w_diag = problem.weights
    indptr, indices, data, rhs = _assemble(links, phi_p, index, w_edge, w_diag, n)
    a = sp.csc_matrix((data, indices, indptr), shape=(n, n))
    return a, rhs, (ai, aj)


# SuperLU's panel of columns factored together (its default is 10).  These grids' LU
# factors faster in narrow panels: 20 to 28% less time at 2 on every map measured,
# from 4,368 to 57,371 unknowns (a 128² coarse level, ost003d, den520d, a 512² window);
# the supernode relaxation made no difference.
PANEL = 2


def _lu_solve(a, rhs):
    lu = spla.splu(a, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, panel_size=PANEL,
                   options=dict(SymmetricMode=True))
    return lu.solve(rhs)


def solve_scaled(problem, phi: np.ndarray, rounds: int = 4, fixed=None):
    """log V on the grid from direct solves, rescaling while W leaves float64's comfort.
    ``fixed``: log V on the goal (Dirichlet) cells where it is not 0, e.g. the border
    of a patch that takes its values from a coarser field."""
    phi = np.where(problem.reach, phi, -np.inf)
    phi[problem.goal] = 0.0 if fixed is None else fixed[problem.goal]
    for done in range(1, rounds + 1):
        a, rhs, (ai, aj) = scaled_system(problem, phi)
        if not len(ai):
            return phi, done
        wv = _lu_solve(a, rhs)
        good = np.isfinite(wv) & (wv > 0)
        logw = np.log(np.where(good, wv, 1.0))
        phi[ai - 1, aj - 1] += np.clip(logw, -_W_LIMIT, _W_LIMIT)
        if good.all() and np.abs(logw).max() < _W_LIMIT:
            return phi, done
    return phi, rounds
