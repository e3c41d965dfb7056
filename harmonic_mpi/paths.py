"""Paths down the harmonic field: discrete steepest descent and a smooth gradient path.

Descent climbs log V (V = 1 - U), i.e. descends U.  A step is legal when the move
graph allows it (no corner cutting); every kernel coupling is a legal step, so the
maximum principle leaves each relaxing cell a strictly better legal neighbour.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .descent import best_step, gradient_at
from .jit import njit
from .kernels.layout import DI, DJ


@njit(cache=True, plain=True)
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
    return bool(_free(blocked, a[0], a[1], b[0], b[1], step))


@njit(cache=True, plain=True)
def _free(blocked, ax, ay, bx, by, step):
    """The segment a-b sampled every ``step`` lies on free cells of the grid (samples
    at i/n of the way, as numpy's linspace puts them, each rounded to its cell)."""
    n = max(1, int(math.ceil(math.hypot(bx - ax, by - ay) / step)))
    h, w = blocked.shape
    dt = 1.0 / n
    for i in range(n + 1):
        t = 1.0 if i == n else i * dt
        x = int(np.rint(ax + t * (bx - ax)))
        y = int(np.rint(ay + t * (by - ay)))
        if x < 0 or y < 0 or x >= w or y >= h or blocked[y, x]:
            return False
    return True


def smooth_path(problem, log_v, start, h=0.3, max_points=None) -> list:
    """Follow the interpolated gradient from the start's centre.  Where the
    interpolant is undefined (next to an obstacle) or a step would leave free space
    or fail to climb, take the discrete steepest step instead; so the path is
    collision-free and always arrives."""
    limit = max_points or 4 * problem.blocked.size
    pts = _smooth(log_v, problem.blocked, problem.goal, problem.moves_p,
                  float(start[0]), float(start[1]), h, limit)
    return pts.tolist()


@njit(cache=True, plain=True)
def _smooth(log_v, blocked, goal, moves_p, px, py, h, limit):
    # compiled: in Python this walk was half of a plan's time on ost003d (31 of 67 ms),
    # as much as the solve
    hh, ww = blocked.shape
    xs, ys = [px], [py]
    while len(xs) < limit:
        cx, cy = int(np.rint(px)), int(np.rint(py))
        if goal[cy, cx]:
            break
        moved = False
        ok, gx, gy = gradient_at(log_v, px, py)
        if ok and (gx != 0.0 or gy != 0.0):
            norm = math.hypot(gx, gy)
            qx, qy = px + h * gx / norm, py + h * gy / norm
            qcx, qcy = int(np.rint(qx)), int(np.rint(qy))
            if (_free(blocked, px, py, qx, qy, 0.1) and 0 <= qcx < ww and 0 <= qcy < hh
                    and log_v[qcy, qcx] >= log_v[cy, cx]):
                px, py, moved = qx, qy, True
        if not moved:
            k = best_step(log_v, moves_p[cy + 1, cx + 1], cy, cx)
            if k < 0:
                break
            tx, ty = float(cx + DJ[k]), float(cy + DI[k])
            if not _free(blocked, px, py, tx, ty, 0.1):
                tx, ty = float(cx), float(cy)          # back to the centre first
            px, py = tx, ty
        xs.append(px)
        ys.append(py)
    gx_, gy_ = int(np.rint(px)), int(np.rint(py))
    if goal[gy_, gx_] and (px != gx_ or py != gy_):
        xs.append(float(gx_))
        ys.append(float(gy_))
    out = np.empty((len(xs), 2))
    for i in range(len(xs)):
        out[i, 0], out[i, 1] = xs[i], ys[i]
    return out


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
