"""Ownership of the grid: strips of rows or a 2-D grid of blocks.

Ranges come from this one place.  Rows (and, for blocks, columns) are split so that
each part holds about the same number of relaxing cells, not the same number of rows.
Global padded arrays (H+2 x W+2) hold interior cell (y, x) at [y+1, x+1]; the block of
part s with interior rows [r0, r1) and columns [c0, c1) is ``arr_p[r0:r1+2, c0:c1+2]``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def balanced_split(weights, parts: int) -> list:
    """Split indices 0..n-1 into ``parts`` contiguous non-empty ranges of near-equal weight."""
    from .balance import weighted_split
    n = len(weights)
    if not 1 <= parts <= n:
        raise ValueError(f"cannot split {n} rows or columns into {parts} parts")
    return weighted_split(weights, np.ones(parts))


def _split(weights, parts, lines, what, align=1):
    """``balanced_split`` of whole groups of ``align`` lines (0..align-1, ...): every
    cut on a multiple of ``align``."""
    if align == 1:
        return balanced_split(weights, parts)
    n = len(weights)
    groups = np.add.reduceat(weights, np.arange(0, n, align)) if n else weights
    if parts > len(groups):
        unit = f"{lines[:-1]} pairs" if align == 2 else f"groups of {align} {lines}"
        raise ValueError(f"cannot split {n} {lines} into {parts} {what} of whole {unit}")
    return [(align * a, min(align * b, n)) for a, b in balanced_split(groups, parts)]


@dataclass
class Decomposition:
    shape: tuple          # (H, W) of the interior grid
    dims: tuple           # (block rows, block columns); (parts, 1) for strips
    row_ranges: list
    col_ranges: list

    @classmethod
    def strips(cls, active: np.ndarray, parts: int, even: bool = False, shares=None,
               align: int = 1) -> "Decomposition":
        """``align``: every boundary on a multiple of it (multigrid: 2^(k+1), so a
        strip holds whole blocks of the nodes of levels 1 to k+1, see
        ``multigrid.partition``); ``even``: an ``align`` of 2.  ``shares``: the parts'
        relative speeds; each strip's relaxing cells follow them (``balance``)."""
        h, w = active.shape
        rows = active.sum(axis=1)
        align = max(align, 2 if even else 1)
        if shares is not None and len(shares) == parts and len(set(shares)) > 1:
            from .balance import weighted_split
            try:
                return cls((h, w), (parts, 1), weighted_split(rows, shares, step=align), [(0, w)])
            except ValueError:
                pass                                       # too few rows: the even split says why
        return cls((h, w), (parts, 1), _split(rows, parts, "rows", "strips", align), [(0, w)])

    @classmethod
    def blocks(cls, active: np.ndarray, parts: int, dims=None, even: bool = False,
               shares=None, align: int = 1) -> "Decomposition":
        """``align``, ``even``: every boundary on such a row and column (multigrid, as
        for strips).  ``shares``: the parts' speeds, row-major over the block grid;
        a block row's cells follow the sum of its parts' speeds, and a block
        column's the sum of its parts' (the grid's cuts are shared, so one slow
        part slows its row and column: the best a grid of cuts can do)."""
        from mpi4py import MPI
        h, w = active.shape
        py, px = dims or MPI.Compute_dims(parts, 2)
        if py * px != parts:
            raise ValueError(f"block grid {py}x{px} does not hold {parts} parts")
        align = max(align, 2 if even else 1)
        rows = _split(active.sum(axis=1), py, "rows", "block rows", align)
        cols = _split(active.sum(axis=0), px, "columns", "block columns", align)
        if shares is not None and len(shares) == parts and len(set(shares)) > 1:
            from .balance import weighted_split
            grid = np.asarray(shares, dtype=float).reshape(py, px)
            try:
                rows = weighted_split(active.sum(axis=1), grid.sum(axis=1), step=align)
                cols = weighted_split(active.sum(axis=0), grid.sum(axis=0), step=align)
            except ValueError:
                pass                                       # too few lines: the even split
        return cls((h, w), (py, px), rows, cols)

    @property
    def parts(self) -> int:
        return self.dims[0] * self.dims[1]

    def coords(self, s: int) -> tuple:
        return divmod(s, self.dims[1])

    def extent(self, s: int) -> tuple:
        """Interior rows [r0, r1) and columns [c0, c1) owned by part s."""
        r, c = self.coords(s)
        return self.row_ranges[r] + self.col_ranges[c]

    def neighbour(self, s: int, di: int, dj: int):
        r, c = self.coords(s)
        r, c = r + di, c + dj
        if 0 <= r < self.dims[0] and 0 <= c < self.dims[1]:
            return r * self.dims[1] + c
        return None

    def owner(self, x: int, y: int) -> int:
        r = next(i for i, (a, b) in enumerate(self.row_ranges) if a <= y < b)
        c = next(i for i, (a, b) in enumerate(self.col_ranges) if a <= x < b)
        return r * self.dims[1] + c

    def block(self, arr_p: np.ndarray, s: int, depth: int = 1) -> np.ndarray:
        """Part s's block of a global padded array with ``depth`` ghost rows above and
        below (one ghost column each side), a copy; rows beyond the grid are 0.  Axes
        after the first two (multigrid's 8 slots a cell) are kept whole."""
        r0, r1, c0, c1 = self.extent(s)
        out = np.zeros((r1 - r0 + 2 * depth, c1 - c0 + 2) + arr_p.shape[2:], dtype=arr_p.dtype)
        lo, hi = r0 + 1 - depth, r1 + 1 + depth          # padded rows wanted
        a, b = max(lo, 0), min(hi, arr_p.shape[0])
        out[a - lo:b - lo] = arr_p[a:b, c0:c1 + 2]
        return out

    def min_rows(self) -> int:
        return min(b - a for a, b in self.row_ranges)

    def describe(self) -> dict:
        return {"dims": list(self.dims), "rows": [list(r) for r in self.row_ranges],
                "cols": [list(c) for c in self.col_ranges]}
