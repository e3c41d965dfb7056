"""The two local readings of a log V field that steer: the best legal step from a
cell, and the gradient of the bilinear interpolant between cell centres.

Descent climbs log V (V = 1 - U), i.e. descends U.  A step is legal when the cell's
move bits allow it (no corner cutting).  Used by the paths (``paths``), by a level's
trajectory vector (``anytime.Level.vector``) and by a level block of the MPI job.
"""
from __future__ import annotations

import math

import numpy as np

from .jit import njit
from .kernels.layout import DI, DJ, STEP


@njit(plain=True)
def best_step(log_v, bits, y, x):
    """Index k of the steepest strictly improving legal step from cell (x, y) of
    ``log_v``, with ``bits`` the cell's move bits (bit k: step k is legal), or -1.
    The slope is the change of log V per unit length (``STEP[k]``)."""
    here = log_v[y, x]
    best, best_k = 0.0, -1
    for k in range(8):
        if (bits >> k) & 1:
            slope = (log_v[y + DI[k], x + DJ[k]] - here) / STEP[k]
            if slope > best:
                best, best_k = slope, k
    return best_k


def bilinear_gradient(log_v, px, py):
    """Gradient of the bilinear interpolant of log V at (px, py), or None where a
    corner of the interpolation square is blocked or unreachable."""
    ok, gx, gy = gradient_at(log_v, float(px), float(py))
    return (gx, gy) if ok else None


@njit(cache=True, plain=True)
def gradient_at(log_v, px, py):
    """``bilinear_gradient`` for compiled callers (the smooth path): (defined, gx, gy)."""
    x0, y0 = int(math.floor(px)), int(math.floor(py))
    h, w = log_v.shape
    if x0 < 0 or y0 < 0 or x0 + 1 >= w or y0 + 1 >= h:
        return False, 0.0, 0.0
    a, b = log_v[y0, x0], log_v[y0, x0 + 1]
    c, d = log_v[y0 + 1, x0], log_v[y0 + 1, x0 + 1]
    if not (np.isfinite(a) and np.isfinite(b) and np.isfinite(c) and np.isfinite(d)):
        return False, 0.0, 0.0
    fx, fy = px - x0, py - y0
    return True, (1 - fy) * (b - a) + fy * (d - c), (1 - fx) * (c - a) + fx * (d - b)
