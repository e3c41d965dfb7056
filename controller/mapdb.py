"""The controller's map database: an occupancy grid updated from sonar.

Log-odds per cell, starting from the a-priori map (its obstacles are fixed and
never cleared).  Each sonar reading lowers the odds along its cone's axis up to
the echo and raises them at the echo (a reading at maximum range only clears).
Cells whose belief crosses the threshold are returned as changes, so that the
planner hears of every discovered (or vanished) obstacle exactly once.
"""
from __future__ import annotations

import math

import numpy as np

L_OCC, L_FREE = 0.85, -0.4        # log-odds added by one echo / one pass through a cell
L_MIN, L_MAX = -4.0, 4.0
THRESHOLD = 1.5                   # log-odds above which a cell counts as an obstacle


class MapDB:
    def __init__(self, blocked: np.ndarray, resolution: float, origin=(0.0, 0.0),
                 max_range: float = 6.5):
        self.prior = np.asarray(blocked, dtype=bool).copy()
        self.h, self.w = self.prior.shape
        self.res, self.origin = float(resolution), (float(origin[0]), float(origin[1]))
        self.max_range = max_range
        self.logodds = np.zeros(self.prior.shape)
        self.found = np.zeros(self.prior.shape, dtype=bool)   # obstacles discovered by sonar
        self.updates = 0

    @property
    def blocked(self) -> np.ndarray:
        return self.prior | self.found

    def cell(self, wx: float, wy: float):
        """The grid cell (x, y) holding world point (wx, wy) (y up), as OccupancyGrid."""
        x = int(math.floor((wx - self.origin[0]) / self.res))
        y = self.h - 1 - int(math.floor((wy - self.origin[1]) / self.res))
        return x, y

    def integrate(self, pose, ranges, bearings, mount_radius: float = 0.23, clear=()):
        """One ring of readings from ``pose`` = (x, y, theta) in world metres; ``clear``
        holds, per bearing, a range that only clears (NaN: none), as the readings the
        a-priori map explains: they echo off a known wall, yet say that nothing stands
        nearer on their axis.  Returns (new obstacle cells, cleared cells), lists of (x, y)."""
        px, py, th = pose
        step = self.res / 2
        readings = [(r, b, r < self.max_range - 1e-6) for r, b in zip(ranges, bearings)]
        readings += [(r, b, False) for r, b in zip(clear, bearings)]
        for r, b, echo in readings:
            if not (math.isfinite(r) and r > 0):
                continue
            a = th + b
            ca, sa = math.cos(a), math.sin(a)
            end = r if r < self.max_range - 1e-6 else self.max_range
            # ranges count from the transducer on the robot's surface: free along the
            # axis from there up to just before the echo
            for d in np.arange(mount_radius, mount_radius + max(0.0, end - self.res), step):
                self._add(self.cell(px + d * ca, py + d * sa), L_FREE)
            if echo:
                self._add(self.cell(px + (r + mount_radius) * ca, py + (r + mount_radius) * sa), L_OCC)
        self.updates += 1
        now = self.logodds > THRESHOLD
        now &= ~self.prior
        added = np.argwhere(now & ~self.found)
        cleared = np.argwhere(~now & self.found)
        self.found = now
        return [(int(x), int(y)) for y, x in added], [(int(x), int(y)) for y, x in cleared]

    def _add(self, xy, delta):
        x, y = xy
        if 0 <= x < self.w and 0 <= y < self.h and not self.prior[y, x]:
            self.logodds[y, x] = min(L_MAX, max(L_MIN, self.logodds[y, x] + delta))
