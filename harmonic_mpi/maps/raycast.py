"""Ray casting on an occupancy grid: the distance from world points to the first blocked
cell along given bearings, everything outside the map counting as blocked.

World metres, x right, y up, angles in radians counter-clockwise from the x axis. Used by
the simulated robot's sonar (``sim_robot.robot.World``) and by the controller, which
casts the a-priori map to tell known walls from new echoes.
"""
from __future__ import annotations

import math

import numpy as np

from harmonic_mpi.maps.grid import OccupancyGrid

__all__ = ["Raycaster", "cast"]

REFINE = 6                     # bisections of the first hit: res / 2**(REFINE + 1)


class Raycaster:
    """Blocked square cells prepared for casting; build it once, cast many times.

    Stored bottom-up (index j = row from the bottom) with a one-cell blocked border,
    so world-to-index is a floor and out-of-map points clamp onto the border.
    ``cells`` is that padded array; writing to it changes what later casts see.
    """

    def __init__(self, blocked: np.ndarray, resolution: float, origin=(0.0, 0.0)):
        blocked = np.asarray(blocked, dtype=bool)
        if blocked.ndim != 2 or 0 in blocked.shape:
            raise ValueError("a grid needs a non-empty 2-D array of blocked cells")
        if not (math.isfinite(resolution) and resolution > 0):
            raise ValueError(f"resolution {resolution!r}: must be a positive number of metres")
        self.resolution = float(resolution)
        self.origin = (float(origin[0]), float(origin[1]))
        self.height, self.width = blocked.shape
        self.cells = np.pad(blocked[::-1], 1, constant_values=True)

    @classmethod
    def from_grid(cls, grid: OccupancyGrid, resolution: float | None = None):
        """The grid's cells; ``resolution`` (metres per cell) replaces the grid's, origin kept."""
        return cls(grid.blocked, grid.resolution if resolution is None else resolution, grid.origin)

    def index(self, wx, wy):
        """Padded (column, row-from-bottom) indices of world points, clamped to the border."""
        i = np.floor((np.asarray(wx) - self.origin[0]) / self.resolution).astype(np.int64) + 1
        j = np.floor((np.asarray(wy) - self.origin[1]) / self.resolution).astype(np.int64) + 1
        return np.clip(i, 0, self.width + 1), np.clip(j, 0, self.height + 1)

    def blocked_at(self, wx, wy) -> np.ndarray:
        """Whether the world points lie in blocked cells (or outside the map)."""
        i, j = self.index(wx, wy)
        return self.cells[j, i]

    def cast(self, x0, y0, angles, max_range: float, refine: int = REFINE) -> np.ndarray:
        """Distance along each ray to the first blocked cell; inf when none within max_range.

        ``x0``, ``y0`` broadcast to the shape of the 1-D ``angles``. Vectorised: every
        ray is sampled every half cell, then the free/blocked interval of the first hit
        is bisected ``refine`` times (res/2^(refine+1)). A ray that only clips the
        corner of a cell between two samples may miss it.
        """
        angles = np.asarray(angles, dtype=float)
        x0 = np.broadcast_to(np.asarray(x0, dtype=float), angles.shape)[:, None]
        y0 = np.broadcast_to(np.asarray(y0, dtype=float), angles.shape)[:, None]
        c, s = np.cos(angles)[:, None], np.sin(angles)[:, None]
        step = self.resolution / 2
        t = np.arange(1, int(math.ceil(max_range / step)) + 1) * step
        hit = self.blocked_at(x0 + c * t, y0 + s * t)
        any_hit = hit.any(axis=1)
        first = hit.argmax(axis=1)
        hi = t[first]
        lo = np.where(first > 0, t[np.maximum(first - 1, 0)], 0.0)
        for _ in range(refine):
            mid = (lo + hi) / 2
            b = self.blocked_at(x0[:, 0] + c[:, 0] * mid, y0[:, 0] + s[:, 0] * mid)
            hi, lo = np.where(b, mid, hi), np.where(b, lo, mid)
        return np.where(any_hit & (hi <= max_range), hi, np.inf)


def cast(blocked, resolution: float, origin, x0, y0, angles, max_range: float,
         refine: int = REFINE) -> np.ndarray:
    """One-off :meth:`Raycaster.cast` on ``blocked`` ([y, x], row 0 at the top, as
    ``OccupancyGrid.blocked``); to cast the same grid again, keep a ``Raycaster``."""
    return Raycaster(blocked, resolution, origin).cast(x0, y0, angles, max_range, refine)
