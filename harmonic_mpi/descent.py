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


@njit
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
    x0, y0 = int(math.floor(px)), int(math.floor(py))
    h, w = log_v.shape
    if x0 < 0 or y0 < 0 or x0 + 1 >= w or y0 + 1 >= h:
        return None
    q = log_v[y0:y0 + 2, x0:x0 + 2]
    if not np.isfinite(q).all():
        return None
    fx, fy = px - x0, py - y0
    gx = (1 - fy) * (q[0, 1] - q[0, 0]) + fy * (q[1, 1] - q[1, 0])
    gy = (1 - fx) * (q[1, 0] - q[0, 0]) + fx * (q[1, 1] - q[0, 1])
    return gx, gy
