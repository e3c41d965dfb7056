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

from .kernels.layout import DI, DJ

_W_LIMIT = 500.0   # |log W| beyond this: rescale by the solution and solve again


def scaled_system(problem, phi: np.ndarray):
    """Matrix, right-hand side and the (row, col) block indices of the relaxing cells."""
    links = problem.links_p
    h, w = problem.shape
    ai, aj = np.nonzero(links)
    n = len(ai)
    index = np.full(links.shape, -1, dtype=np.int64)
    index[ai, aj] = np.arange(n)
    phi_p = np.full(links.shape, -np.inf)
    phi_p[1:-1, 1:-1] = phi
    w_edge, w_diag = problem.weights
    rows, cols, vals = [np.arange(n)], [np.arange(n)], [np.ones(n)]
    rhs = np.zeros(n)
    here = phi_p[ai, aj]
    for k in range(8):
        on = ((links[ai, aj] >> k) & 1).astype(bool)
        ni, nj = ai + DI[k], aj + DJ[k]
        coef = (w_edge if k < 4 else w_diag) * np.exp(phi_p[ni, nj] - here)
        target = index[ni, nj]
        inner = on & (target >= 0)
        rows.append(np.nonzero(inner)[0])
        cols.append(target[inner])
        vals.append(-coef[inner])
        to_goal = on & (target < 0)            # the other Dirichlet cells coupled are goals
        np.add.at(rhs, np.nonzero(to_goal)[0], coef[to_goal])
    a = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(n, n))
    return a, rhs, (ai, aj)


def _lu_solve(a, rhs):
    lu = spla.splu(a, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                   options=dict(SymmetricMode=True))
    return lu.solve(rhs)


def solve_scaled(problem, phi: np.ndarray, rounds: int = 4):
    """log V on the grid from direct solves, rescaling while W leaves float64's comfort."""
    phi = np.where(problem.reach, phi, -np.inf)
    phi[problem.goal] = 0.0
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
