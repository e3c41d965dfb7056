"""The discrete Dirichlet problem: which cells relax, and how they are coupled.

Built once per map and goal; every solver, backend and decomposition reads it.
A diagonal coupling needs both orthogonal neighbours free, exactly as a diagonal
step of the path does, so the field's connectivity is the path's: the potential
cannot leak through a pinch point, and every coupled neighbour is a legal move.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from .jit import njit

from .kernels.layout import DI, DJ, kernel_weights


def move_bits(free_padded: np.ndarray) -> np.ndarray:
    """Byte per cell: bit k set where a step to neighbour k is legal (both cells free;
    for a diagonal also both orthogonal neighbours, i.e. no corner cutting)."""
    return _move_bits(np.ascontiguousarray(free_padded, dtype=np.bool_))


@njit(cache=True)
def _move_bits(f):
    # one pass, not numpy's eight masked passes over the grid: 0.3 ms, not 1.5, on a
    # 512² window, paid by every goal or obstacle change before the first reply
    h, w = f.shape
    bits = np.zeros((h, w), dtype=np.uint8)
    for i in range(1, h - 1):
        for j in range(1, w - 1):
            if not f[i, j]:
                continue
            b = 0
            for k in range(4):
                if f[i + DI[k], j + DJ[k]]:
                    b |= 1 << k
            for k in range(4, 8):                # a diagonal: both orthogonal steps legal
                a, c = k - 4, (k - 3) % 4
                if (b >> a) & 1 and (b >> c) & 1 and f[i + DI[k], j + DJ[k]]:
                    b |= 1 << k
            bits[i, j] = b
    return bits


@njit(cache=True)
def _flood_moves(moves_p, seeds):
    """Cells connected to a seed by legal steps (``moves_p``: padded move bits)."""
    h, w = seeds.shape
    seen = seeds.copy()
    stack = np.empty(h * w, dtype=np.int64)
    n = 0
    for i in range(h):
        for j in range(w):
            if seen[i, j]:
                stack[n] = i * w + j
                n += 1
    while n > 0:
        n -= 1
        i, j = divmod(stack[n], w)
        bits = moves_p[i + 1, j + 1]
        for k in range(8):
            if (bits >> k) & 1:
                a, b = i + DI[k], j + DJ[k]
                if not seen[a, b]:
                    seen[a, b] = True
                    stack[n] = a * w + b
                    n += 1
    return seen


@_move_bits.numpy
def _move_bits_numpy(f):
    """``_move_bits`` in whole-array passes, one a direction (``jit.without_numba``)."""
    h, w = f.shape
    here = f[1:-1, 1:-1]
    inner = np.zeros((h - 2, w - 2), dtype=np.uint8)

    def toward(k):
        return f[1 + DI[k]:h - 1 + DI[k], 1 + DJ[k]:w - 1 + DJ[k]]
    for k in range(4):
        inner |= (here & toward(k)).astype(np.uint8) << k
    for k in range(4, 8):
        a, c = k - 4, (k - 3) % 4
        legal = here & toward(k) & ((inner >> a) & 1).astype(bool) & ((inner >> c) & 1).astype(bool)
        inner |= legal.astype(np.uint8) << k
    bits = np.zeros((h, w), dtype=np.uint8)
    bits[1:-1, 1:-1] = inner
    return bits


def move_steps(moves_p):
    """Every legal step, a direction at a time: (k, rows, cols, their rows and cols
    after step k), of the unpadded cells of ``moves_p`` (the twins' graphs)."""
    bits = moves_p[1:-1, 1:-1]
    for k in range(8):
        i, j = np.nonzero((bits >> k) & 1)
        yield k, i, j, i + DI[k], j + DJ[k]


@_flood_moves.numpy
def _flood_moves_numpy(moves_p, seeds):
    """``_flood_moves`` as scipy's breadth-first search from a node that steps to
    every seed (``jit.without_numba``)."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import breadth_first_order
    h, w = seeds.shape
    n = h * w
    src, dst = [], []
    for _, i, j, a, b in move_steps(moves_p):
        src.append(i * w + j)
        dst.append(a * w + b)
    src.append(np.full(np.count_nonzero(seeds), n))
    dst.append(np.flatnonzero(seeds))
    src, dst = np.concatenate(src), np.concatenate(dst)
    graph = csr_matrix((np.ones(len(src), dtype=np.int8), (src, dst)), shape=(n + 1, n + 1))
    seen = np.zeros(n + 1, dtype=bool)
    seen[breadth_first_order(graph, n, directed=True, return_predecessors=False)] = True
    return seen[:n].reshape(h, w)


def _padded(mask: np.ndarray) -> np.ndarray:
    out = np.zeros((mask.shape[0] + 2, mask.shape[1] + 2), dtype=bool)
    out[1:-1, 1:-1] = mask
    return out


def components(mask: np.ndarray):
    """The 4-connected components of ``mask``, one boolean array each, in scan order
    (legal steps join the same cells: a diagonal step needs both orthogonal cells)."""
    moves = move_bits(_padded(np.asarray(mask, dtype=bool)))
    seen = np.zeros_like(mask, dtype=bool)
    for y, x in zip(*np.nonzero(mask)):
        if seen[y, x]:
            continue
        seed = np.zeros_like(seen)
        seed[y, x] = True
        comp = _flood_moves(moves, seed)
        seen |= comp
        yield comp


@dataclass
class Problem:
    """Blocked cells and the outside high, goal cells low, on an H x W grid.

    Arrays ending in ``_p`` carry the ghost layer (shape H+2 x W+2)."""

    blocked: np.ndarray
    goal: np.ndarray
    kernel: int
    moves_p: np.ndarray     # legal steps of every free cell
    links_p: np.ndarray     # kernel couplings of the cells that relax
    reach: np.ndarray       # free cells connected to a goal

    @classmethod
    def build(cls, blocked: np.ndarray, goal_cells, kernel: int = 9, moves_p=None) -> "Problem":
        """``moves_p``: the legal steps, when they are not those of the free cells
        (a coarse level whose cells are split by a wall: ``anytime.coarse_level``);
        they must be symmetric and lie between free cells."""
        kernel_weights(kernel)
        blocked = np.asarray(blocked, dtype=bool)
        h, w = blocked.shape
        goal = np.zeros((h, w), dtype=bool)
        for x, y in goal_cells:
            if not (0 <= x < w and 0 <= y < h):
                raise ValueError(f"goal cell ({x}, {y}) is outside the {w}x{h} grid")
            goal[y, x] = True
        if not goal.any():
            raise ValueError("a problem needs at least one goal cell")
        if (goal & blocked).any():
            raise ValueError("a goal cell lies on a blocked cell")
        free_p = _padded(~blocked)
        if moves_p is None:
            moves_p = move_bits(free_p)
        else:
            moves_p = np.where(free_p, moves_p, 0).astype(np.uint8)
        reach = _flood_moves(moves_p, goal)
        active = np.zeros_like(free_p)
        active[1:-1, 1:-1] = reach & ~goal
        mask = 0xFF if kernel == 9 else 0x0F
        links_p = np.where(active, moves_p & mask, 0).astype(np.uint8)
        return cls(blocked, goal, int(kernel), moves_p, links_p, reach)

    @property
    def shape(self) -> tuple[int, int]:
        return self.blocked.shape

    @property
    def weights(self) -> tuple[float, float]:
        return kernel_weights(self.kernel)

    def reachable(self, x: int, y: int) -> bool:
        return bool(self.reach[y, x])
