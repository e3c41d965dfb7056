"""The levels' grids: a factor-2 pyramid that keeps walls and passages (``coarse_level``:
a one-cell wall becomes a cut coupling instead of vanishing), and ``refine``, a coarse
log V read on the fine grid."""
from __future__ import annotations

import numpy as np

from ..jit import njit
from ..kernels.layout import DI, DJ
from ..problem import Problem


def refine(log_v_coarse: np.ndarray, factor: int, shape, origin=(0, 0)) -> np.ndarray:
    """A coarse log V over the fine grid (or the ``shape`` window of it whose top-left
    fine cell is ``origin`` = (x0, y0)): bilinear between coarse cell centres where
    all four are finite, else the value of the coarse cell the fine cell lies in."""
    hc, wc = log_v_coarse.shape
    fy_idx = np.arange(shape[0]) + origin[1]
    fx_idx = np.arange(shape[1]) + origin[0]
    ys = (fy_idx + 0.5) / factor - 0.5
    xs = (fx_idx + 0.5) / factor - 0.5
    y0 = np.clip(np.floor(ys).astype(int), 0, hc - 1)
    x0 = np.clip(np.floor(xs).astype(int), 0, wc - 1)
    y1, x1 = np.minimum(y0 + 1, hc - 1), np.minimum(x0 + 1, wc - 1)
    fy = np.clip(ys - y0, 0.0, 1.0)[:, None]
    fx = np.clip(xs - x0, 0.0, 1.0)[None, :]
    q = log_v_coarse
    a, b = q[np.ix_(y0, x0)], q[np.ix_(y0, x1)]
    c, d = q[np.ix_(y1, x0)], q[np.ix_(y1, x1)]
    with np.errstate(invalid="ignore"):
        bil = (1 - fy) * ((1 - fx) * a + fx * b) + fy * ((1 - fx) * c + fx * d)
    own = q[np.ix_(np.minimum(fy_idx // factor, hc - 1), np.minimum(fx_idx // factor, wc - 1))]
    ok = np.isfinite(a) & np.isfinite(b) & np.isfinite(c) & np.isfinite(d)
    return np.where(ok, bil, own)


@njit(cache=True)
def _coarse_moves(moves_p, free, keep):
    """One factor-2 coarsening that keeps the topology.  Each 2 x 2 block becomes one
    coarse cell holding one connected part of the block's free cells (the part with
    a ``keep`` cell, else the largest; none: blocked).  Two coarse cells are coupled
    where a legal fine step joins their parts, so a one-cell wall, which a share rule
    erases, stays a wall: the coupling across it is cut."""
    h, w = free.shape
    hc, wc = (h + 1) // 2, (w + 1) // 2
    kept = np.zeros((h, w), dtype=np.bool_)
    cfree = np.zeros((hc, wc), dtype=np.bool_)
    label = np.full(4, -1, dtype=np.int64)
    for ci in range(hc):
        for cj in range(wc):
            # the block's cells 0..3 = (0,0) (0,1) (1,0) (1,1); label its components
            label[:] = -1
            n = 0
            for c in range(4):
                i, j = 2 * ci + c // 2, 2 * cj + c % 2
                if i >= h or j >= w or not free[i, j] or label[c] >= 0:
                    continue
                label[c] = n
                changed = True
                while changed:               # grow over the block (4 cells: a few passes)
                    changed = False
                    for a in range(4):
                        if label[a] != n:
                            continue
                        ia, ja = 2 * ci + a // 2, 2 * cj + a % 2
                        for k in range(8):
                            if (moves_p[ia + 1, ja + 1] >> k) & 1:
                                ib, jb = ia + DI[k], ja + DJ[k]
                                if ib // 2 == ci and jb // 2 == cj:
                                    b = (ib - 2 * ci) * 2 + (jb - 2 * cj)
                                    if label[b] < 0:
                                        label[b] = n
                                        changed = True
                n += 1
            if n == 0:
                continue
            best, best_size, best_keep = 0, -1, False
            for comp in range(n):
                size, has_keep = 0, False
                for c in range(4):
                    if label[c] == comp:
                        size += 1
                        i, j = 2 * ci + c // 2, 2 * cj + c % 2
                        has_keep = has_keep or keep[i, j]
                if (has_keep and not best_keep) or (has_keep == best_keep and size > best_size):
                    best, best_size, best_keep = comp, size, has_keep
            cfree[ci, cj] = True
            for c in range(4):
                if label[c] == best:
                    kept[2 * ci + c // 2, 2 * cj + c % 2] = True
    cmoves = np.zeros((hc + 2, wc + 2), dtype=np.uint8)
    for i in range(h):
        for j in range(w):
            if not kept[i, j]:
                continue
            for k in range(8):
                if (moves_p[i + 1, j + 1] >> k) & 1:
                    a, b = i + DI[k], j + DJ[k]
                    if kept[a, b] and (a // 2 != i // 2 or b // 2 != j // 2):
                        di, dj = a // 2 - i // 2, b // 2 - j // 2
                        for kk in range(8):
                            if DI[kk] == di and DJ[kk] == dj:
                                cmoves[i // 2 + 1, j // 2 + 1] |= np.uint8(1 << kk)
    return ~cfree, cmoves


def coarse_level(fine: Problem, goals, keep=(), kernel: int = 9) -> Problem:
    """The next coarser level of ``fine`` (factor 2); ``goals`` are coarse cells and
    the fine cells in ``keep`` (goal, robot) choose their blocks' parts."""
    mask = np.zeros(fine.shape, dtype=bool)
    for x, y in keep:
        mask[y, x] = True
    blocked, moves = _coarse_moves(fine.moves_p, ~fine.blocked, mask)
    for x, y in goals:                          # a goal block with no free part is kept
        blocked[y, x] = False
    return Problem.build(blocked, goals, kernel=kernel, moves_p=moves)


def pyramid(blocked, goals, robot, levels: int, kernel: int = 9) -> list:
    """(factor, Problem) for each level: level k merges 2^k x 2^k cells, built from
    level k-1 by ``coarse_level``, so walls and passages keep their topology."""
    goals = [tuple(g) for g in goals]
    keep = goals + [tuple(robot)]
    p = Problem.build(blocked, goals, kernel=kernel)
    out = [(1, p)]
    for k in range(1, levels):
        f = 2 ** k
        coarse_goals = sorted({(x // f, y // f) for x, y in goals})
        p = coarse_level(p, coarse_goals, [(x // (f // 2), y // (f // 2)) for x, y in keep], kernel)
        out.append((f, p))
    return out
