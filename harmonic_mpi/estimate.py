"""Initial estimates of the log potential log V (V = 1 - U; 0 at the goal).

The estimate sets where relaxation starts.  ``corridor`` uses the decay of the
harmonic function along a channel: in a strip w cells wide between walls V falls by
exp(-pi / (w + 1)) per cell (exactly 0.209 for the nine-point kernel in a one-cell
corridor, against exp(-pi/2) = 0.208), so log V is minus a geodesic distance
weighted by pi / (w + 1), w taken from the clearance to the nearest obstacle.
"""
from __future__ import annotations

import numpy as np
from .jit import njit
from .kernels.layout import DI, DJ
from .problem import move_steps

_SQ2 = np.sqrt(2.0)


@njit(cache=True)
def chamfer(blocked):
    """Octile distance (cells) from each cell centre to the nearest blocked or outside cell."""
    h, w = blocked.shape
    big = 1e18
    d = np.empty((h + 2, w + 2))
    for i in range(h + 2):
        for j in range(w + 2):
            inside = 1 <= i <= h and 1 <= j <= w
            d[i, j] = big if inside and not blocked[i - 1, j - 1] else 0.0
    s2 = np.sqrt(2.0)
    for i in range(1, h + 1):
        for j in range(1, w + 1):
            v = min(d[i, j], d[i - 1, j] + 1.0, d[i, j - 1] + 1.0,
                    d[i - 1, j - 1] + s2, d[i - 1, j + 1] + s2)
            d[i, j] = v
    for i in range(h, 0, -1):
        for j in range(w, 0, -1):
            v = min(d[i, j], d[i + 1, j] + 1.0, d[i, j + 1] + 1.0,
                    d[i + 1, j + 1] + s2, d[i + 1, j - 1] + s2)
            d[i, j] = v
    return d[1:-1, 1:-1]


@njit(cache=True)
def _weighted_geodesic(rate, moves_p, goal):
    """Dijkstra over the legal moves, cost = step length * mean rate of its ends.

    The queue is a ring of buckets as wide as the cheapest step (Dial's): a cell taken
    from the lowest bucket cannot be improved by another cell of that bucket, so
    this is exact, and costs O(cells + range / width) instead of a heap's log."""
    h, w = goal.shape
    n = h * w
    dist = np.full((h, w), np.inf)
    dflat = dist.reshape(-1)
    width = np.inf
    top = 0.0
    for i in range(h):
        for j in range(w):
            if moves_p[i + 1, j + 1]:
                width = min(width, rate[i, j])
                top = max(top, rate[i, j])
    if width == np.inf:
        for i in range(h):
            for j in range(w):
                if goal[i, j]:
                    dist[i, j] = 0.0
        return dist
    ring = int(np.sqrt(2.0) * top / width) + 2
    head = np.full(ring, -1, dtype=np.int64)
    nxt = np.full(n, -1, dtype=np.int32)            # int32: 12 bytes a cell, not 24
    prv = np.full(n, -1, dtype=np.int32)
    slot = np.full(n, -1, dtype=np.int32)          # ring slot of a queued cell
    queued = 0
    gflat = goal.reshape(-1)
    for c in range(n):
        if gflat[c]:
            dflat[c] = 0.0
            nxt[c] = head[0]
            if head[0] >= 0:
                prv[head[0]] = c
            head[0] = c
            slot[c] = 0
            queued += 1
    s2 = np.sqrt(2.0)
    k = 0                                           # bucket index now (not modulo)
    while queued > 0:
        r = k % ring
        c = head[r]
        if c < 0:
            k += 1
            continue
        head[r] = nxt[c]                            # pop c
        if nxt[c] >= 0:
            prv[nxt[c]] = -1
        nxt[c] = prv[c] = -1
        slot[c] = -1
        queued -= 1
        i = c // w
        j = c - i * w
        t = dflat[c]
        b = moves_p[i + 1, j + 1]
        for q in range(8):
            if (b >> q) & 1:
                a, e = i + DI[q], j + DJ[q]
                step = 1.0 if q < 4 else s2
                nt = t + step * 0.5 * (rate[i, j] + rate[a, e])
                d = a * w + e
                if nt < dflat[d]:
                    dflat[d] = nt
                    if slot[d] >= 0:                # unlink from its old bucket
                        if prv[d] >= 0:
                            nxt[prv[d]] = nxt[d]
                        else:
                            head[slot[d]] = nxt[d]
                        if nxt[d] >= 0:
                            prv[nxt[d]] = prv[d]
                        queued -= 1
                    nb = max(int(nt / width), k) % ring
                    prv[d] = -1
                    nxt[d] = head[nb]
                    if head[nb] >= 0:
                        prv[head[nb]] = d
                    head[nb] = d
                    slot[d] = nb
                    queued += 1
    return dist


@chamfer.numpy
def _chamfer_numpy(blocked):
    """``chamfer`` a row at a time (``jit.without_numba``): a row's steps from the row
    before in one array operation, then its run along the row, v[q] = min(u[q],
    v[q - 1] + 1), as q + a running minimum of u[p] - p.  The run's ones are summed at
    once, not one by one, so a distance may differ in its last bit."""
    h, w = blocked.shape
    d = np.zeros((h + 2, w + 2))
    d[1:-1, 1:-1] = np.where(blocked, 0.0, 1e18)
    q = np.arange(w, dtype=float)

    def run(u, edge):
        return np.minimum(u, np.minimum.accumulate(np.minimum(u - q, edge + 1.0)) + q)
    for i in range(1, h + 1):                       # forward: from above and the left
        up = d[i - 1]
        u = np.minimum(np.minimum(d[i, 1:-1], up[1:-1] + 1.0), np.minimum(up[:-2] + _SQ2, up[2:] + _SQ2))
        d[i, 1:-1] = run(u, d[i, 0])
    for i in range(h, 0, -1):                       # backward: from below and the right
        down = d[i + 1]
        u = np.minimum(np.minimum(d[i, 1:-1], down[1:-1] + 1.0),
                       np.minimum(down[2:] + _SQ2, down[:-2] + _SQ2))
        d[i, 1:-1] = run(u[::-1], d[i, -1])[::-1]
    return d[1:-1, 1:-1]


@_weighted_geodesic.numpy
def _weighted_geodesic_numpy(rate, moves_p, goal):
    """``_weighted_geodesic`` as scipy's Dijkstra from every goal cell at once, each
    step's cost computed as the compiled one computes it (``jit.without_numba``)."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra
    h, w = goal.shape
    if not moves_p[1:-1, 1:-1].any():
        return np.where(goal, 0.0, np.inf)
    src, dst, cost = [], [], []
    for k, i, j, a, e in move_steps(moves_p):
        src.append(i * w + j)
        dst.append(a * w + e)
        cost.append((1.0 if k < 4 else _SQ2) * 0.5 * (rate[i, j] + rate[a, e]))
    graph = csr_matrix((np.concatenate(cost), (np.concatenate(src), np.concatenate(dst))),
                       shape=(h * w, h * w))
    dist = dijkstra(graph, directed=True, indices=np.flatnonzero(goal), min_only=True)
    return dist.reshape(h, w)


def corridor(problem) -> np.ndarray:
    """log V estimate from the clearance-weighted geodesic distance to the goal."""
    clearance = chamfer(problem.blocked)
    rate = np.pi / (2.0 * np.maximum(clearance, 1.0))
    est = -_weighted_geodesic(rate, problem.moves_p, problem.goal)
    est[~problem.reach] = -np.inf
    return est


def flat(problem) -> np.ndarray:
    """No knowledge: V = 1 on every reachable cell (an upper bound; relaxation descends)."""
    est = np.zeros(problem.shape)
    est[~problem.reach] = -np.inf
    return est


# The paper's summation of potentials: U = attraction to the goal + repulsion from
# obstacles, each obstacle cell within REPULSION_RADIUS adding k f(r).
REPULSION_RADIUS = 8
REPULSION = {
    "gaussian": lambda r: np.exp(-0.5 * (r / 2.0) ** 2),
    "inverse": lambda r: 1.0 / r,
    "inverse_square": lambda r: 1.0 / r ** 2,
}


def summed_potentials(problem, kind: str = "gaussian", attraction: float = 0.9,
                      repulsion: float = 0.05) -> np.ndarray:
    """log(1 - U) for U = attraction * d_goal / d_max + repulsion * sum f(r) over
    obstacle cells (the border counts as obstacle), U clipped below 1."""
    from scipy.signal import fftconvolve
    h, w = problem.shape
    gy, gx = np.nonzero(problem.goal)
    yy, xx = np.mgrid[0:h, 0:w]
    d_goal = np.full((h, w), np.inf)
    for y, x in zip(gy, gx):                       # goals are few: a cell, a border segment
        d_goal = np.minimum(d_goal, np.hypot(yy - y, xx - x))
    u = attraction * d_goal / max(float(d_goal.max()), 1.0)
    r = REPULSION_RADIUS
    ky, kx = np.mgrid[-r:r + 1, -r:r + 1]
    dist = np.hypot(ky, kx)
    kernel = np.where((dist > 0) & (dist <= r), REPULSION[kind](np.maximum(dist, 1e-9)), 0.0)
    obstacles = np.pad(problem.blocked, r, constant_values=True).astype(float)
    u = u + repulsion * fftconvolve(obstacles, kernel, mode="valid")
    est = np.log1p(-np.clip(u, 0.0, 1.0 - 1e-12))
    est[~problem.reach] = -np.inf
    est[problem.goal] = 0.0
    return est


ESTIMATES = {"corridor": corridor, "flat": flat,
             **{f"sum-{k}": (lambda kind: lambda problem: summed_potentials(problem, kind))(k)
                for k in REPULSION}}
