"""Configuration-space padding: grow obstacles by a disk of the robot's radius.

A cell becomes blocked when its centre lies within ``radius`` cells (Euclidean,
inclusive) of the centre of a blocked cell.  The disk is applied row by row: for
each vertical offset ``dy`` the disk is a horizontal run of half-width
``floor(sqrt(r^2 - dy^2))``, and a run dilation is a window sum over a cumulative
sum.  That is exact and costs ``O((2r + 1) * H * W)``.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from harmonic_mpi.errors import UserError
from harmonic_mpi.maps.grid import OccupancyGrid

# A radius given as sqrt(k) may square to just under k; inclusion must not hinge on that.
_TOLERANCE = 1e-9


def inflate(grid: OccupancyGrid, radius_cells: float, border_blocked: bool = True) -> OccupancyGrid:
    """A new grid with obstacles (and the outside, if ``border_blocked``) grown by ``radius_cells``."""
    if not math.isfinite(radius_cells) or radius_cells < 0:
        raise UserError(f"padding radius must be a finite number >= 0 cells, got {radius_cells}")
    limit = radius_cells * radius_cells + _TOLERANCE
    reach = math.isqrt(math.floor(limit))
    blocked = grid.blocked
    if border_blocked and reach > 0:
        # Outside cells farther than `reach` cannot block anything, so a frame that wide is exact.
        blocked = np.pad(blocked, reach, constant_values=True)
    grown = _dilate_disk(blocked, limit, reach)
    if border_blocked and reach > 0:
        grown = grown[reach:-reach, reach:-reach]
    meta = {**grid.meta, "padding_cells": radius_cells}
    return dataclasses.replace(grid, blocked=grown, meta=meta)


def _dilate_disk(blocked: np.ndarray, limit: float, reach: int) -> np.ndarray:
    """Cells within sqrt(limit) of a True cell; outside the array counts as free."""
    height = blocked.shape[0]
    grown = blocked.copy()
    runs: dict[int, np.ndarray] = {}
    for dy in range(-reach, reach + 1):
        if abs(dy) >= height:
            continue
        half = math.isqrt(math.floor(limit - dy * dy))
        if half not in runs:
            runs[half] = _dilate_rows(blocked, half)
        run = runs[half]
        if dy >= 0:
            grown[: height - dy] |= run[dy:]
        else:
            grown[-dy:] |= run[: height + dy]
    return grown


def _dilate_rows(blocked: np.ndarray, half: int) -> np.ndarray:
    """Cells with a True cell at most ``half`` columns away in the same row."""
    width = blocked.shape[1]
    counts = np.zeros((blocked.shape[0], width + 1), dtype=np.int32)
    np.cumsum(blocked, axis=1, out=counts[:, 1:])
    columns = np.arange(width)
    lo = np.clip(columns - half, 0, width)
    hi = np.clip(columns + half + 1, 0, width)
    return counts[:, hi] > counts[:, lo]
