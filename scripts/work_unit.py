"""The work unit of issue 21: one plain float64 nine-point sweep of a grid over its
free mask, in numba.  A solve's seconds over this sweep's seconds on a grid of the
same size, timed in the same run, is its cost in units: a figure that travels
between machines, as a solve's seconds do not."""
from __future__ import annotations

import time

import numpy as np
from numba import njit


@njit(cache=True)
def sweep(u, out, free):
    h, w = u.shape
    for i in range(1, h - 1):
        for j in range(1, w - 1):
            if free[i, j]:
                out[i, j] = 0.2 * (u[i - 1, j] + u[i + 1, j] + u[i, j - 1] + u[i, j + 1]) + \
                            0.05 * (u[i - 1, j - 1] + u[i - 1, j + 1] + u[i + 1, j - 1] + u[i + 1, j + 1])


def unit_seconds(free: np.ndarray, repeats: int = 30) -> float:
    """The best of ``repeats`` sweeps over ``free`` (a padded mask), after a warm-up."""
    u, out = np.ones(free.shape), np.ones(free.shape)
    sweep(u, out, free)
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        sweep(u, out, free)
        best = min(best, time.perf_counter() - t0)
        u, out = out, u
    return best
