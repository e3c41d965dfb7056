"""Paths down the harmonic field: discrete steepest descent and a smooth gradient path.

Descent climbs log V (V = 1 - U), i.e. descends U.  A step is legal when the move
graph allows it (no corner cutting); every kernel coupling is a legal step, so the
maximum principle leaves each relaxing cell a strictly better legal neighbour.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .descent import best_step, bilinear_gradient
from .jit import njit
from .kernels.layout import DI, DJ


@njit(cache=True)
def _descend(log_v, moves_p, goal, x, y, max_steps):
    xs = [x]
    ys = [y]
    for _ in range(max_steps):
        if goal[y, x]:
            break
        k = best_step(log_v, moves_p[y + 1, x + 1], y, x)
        if k < 0:
            break
        y, x = y + DI[k], x + DJ[k]
        xs.append(x)
        ys.append(y)
    return np.array(xs), np.array(ys)


@njit(cache=True)
def _stuck(log_v, moves_p, active_p):
    h, w = log_v.shape
    out = np.zeros((h, w), dtype=np.bool_)
    for y in range(h):
        for x in range(w):
            if active_p[y + 1, x + 1] and best_step(log_v, moves_p[y + 1, x + 1], y, x) < 0:
                out[y, x] = True
    return out


def stuck_cells(problem, log_v) -> np.ndarray:
    """Relaxing cells with no strictly better legal neighbour.  Empty means descent
    from every cell connected to the goal reaches it (values strictly increase)."""
    return _stuck(log_v, problem.moves_p, problem.links_p != 0)


def path_length(path) -> float:
    p = np.asarray(path, dtype=float)
    if len(p) < 2:
        return 0.0
    return float(np.hypot(*np.diff(p, axis=0).T).sum())


@dataclass
class Plan:
    arrived: bool       # descent ended on a goal cell
    path: list          # discrete cells [[x, y], ...], start first, goal last
    length: float       # 1 per straight step, sqrt(2) per diagonal
    smooth_path: list   # continuous points [[x, y], ...] in cell units
    smooth_length: float


def descend(problem, log_v, start) -> list:
    """Discrete steepest descent from ``start`` = (x, y); ends at a goal cell or where stuck."""
    x, y = start
    xs, ys = _descend(log_v, problem.moves_p, problem.goal, int(x), int(y), problem.blocked.size)
    return [[int(a), int(b)] for a, b in zip(xs, ys)]


def _segment_free(blocked, a, b, step=0.1) -> bool:
    n = max(1, int(math.ceil(math.hypot(b[0] - a[0], b[1] - a[1]) / step)))
    t = np.linspace(0.0, 1.0, n + 1)
    xs = np.rint(a[0] + t * (b[0] - a[0])).astype(int)
    ys = np.rint(a[1] + t * (b[1] - a[1])).astype(int)
    h, w = blocked.shape
    inside = (xs >= 0) & (ys >= 0) & (xs < w) & (ys < h)
    return bool(inside.all() and not blocked[ys, xs].any())


def smooth_path(problem, log_v, start, h=0.3, max_points=None) -> list:
    """Follow the interpolated gradient from the start's centre.  Where the
    interpolant is undefined (next to an obstacle) or a step would leave free space
    or fail to climb, take the discrete steepest step instead; so the path is
    collision-free and always arrives."""
    blocked, goal = problem.blocked, problem.goal
    px, py = float(start[0]), float(start[1])
    pts = [[px, py]]
    limit = max_points or 4 * problem.blocked.size
    while len(pts) < limit:
        cx, cy = int(round(px)), int(round(py))
        if goal[cy, cx]:
            break
        nxt = None
        g = bilinear_gradient(log_v, px, py)
        if g is not None and (g[0] or g[1]):
            norm = math.hypot(*g)
            cand = (px + h * g[0] / norm, py + h * g[1] / norm)
            ccx, ccy = int(round(cand[0])), int(round(cand[1]))
            if (_segment_free(blocked, (px, py), cand)
                    and 0 <= ccx < blocked.shape[1] and 0 <= ccy < blocked.shape[0]
                    and log_v[ccy, ccx] >= log_v[cy, cx]):
                nxt = cand
        if nxt is None:
            k = best_step(log_v, problem.moves_p[cy + 1, cx + 1], cy, cx)
            if k < 0:
                break
            target = (float(cx + DJ[k]), float(cy + DI[k]))
            if not _segment_free(blocked, (px, py), target):
                target = (float(cx), float(cy))      # back to the centre first
            nxt = target
        px, py = nxt
        pts.append([px, py])
    gx, gy = int(round(px)), int(round(py))
    if goal[gy, gx] and (px, py) != (gx, gy):
        pts.append([float(gx), float(gy)])
    return pts


def plan(problem, log_v, start) -> Plan:
    x, y = start
    if not problem.reach[y, x]:
        return Plan(False, [], 0.0, [], 0.0)
    cells = descend(problem, log_v, start)
    ok = problem.goal[cells[-1][1], cells[-1][0]]
    steps = np.abs(np.diff(np.asarray(cells), axis=0)).sum(axis=1) if len(cells) > 1 else []
    length = float(sum(math.sqrt(2.0) if s == 2 else 1.0 for s in steps))
    smooth = smooth_path(problem, log_v, start) if ok else []
    return Plan(bool(ok), cells, length, smooth, path_length(smooth))
