"""What the sonar teaches the controller, and what of it the planner was told.

``MapDB`` holds the belief (log-odds over the a-priori map); ``SonarFilter`` keeps
out the readings the a-priori map explains, though they still clear along their
axis.  ``SonarMap`` joins the two and keeps ``sent``, the cells told to the
planner, so that each discovered (or vanished) obstacle is told exactly once, and
all of them again after a reconnect (``Controller._send_state``).
"""
from __future__ import annotations

import numpy as np

from .mapdb import MapDB
from .sonar_filter import BEARINGS, MOUNT_RADIUS, SonarFilter

ECHO_DEPTH = 1.0            # cells: an echo is put this far behind the surface it came from,
#                             so that it lands in the obstacle's cell, not the free one in front
SEND_LOGODDS = 3.0          # a discovered cell is sent once its log-odds reach this (3 echoes)


def _cells(mask) -> list:
    return [(int(x), int(y)) for y, x in zip(*mask.nonzero())]


class SonarMap:
    def __init__(self, grid):
        self.db = MapDB(grid.blocked, grid.resolution, grid.origin)
        self.filter = SonarFilter(grid, self.db.max_range)
        self.sent = np.zeros_like(self.db.prior)          # cells the planner was told of
        self.echoes = [False] * len(BEARINGS)             # the last ring's unexplained readings
        # a cell next to the a-priori map is an echo of a known wall, already inside
        # the planner's padding: never sent
        p = np.pad(self.db.prior, 1)
        self.near_prior = np.zeros_like(self.db.prior)
        for dy in (0, 1, 2):
            for dx in (0, 1, 2):
                self.near_prior |= p[dy:dy + self.db.h, dx:dx + self.db.w]

    def learn(self, pose, sonar):
        """One ring of sonar: (cells to add, cells to clear) at the planner, lists of (x, y)."""
        ranges, bearings, self.echoes, clear = self.filter.unexplained(pose, sonar)
        self.db.integrate(pose, ranges, bearings,
                          mount_radius=MOUNT_RADIUS + self.db.res * ECHO_DEPTH, clear=clear)
        return self._changes()

    def _changes(self):
        """Discovered cells that are confident (log-odds >= SEND_LOGODDS) and not near
        the a-priori map, kept while still found."""
        db = self.db
        want = (self.sent & db.found) | (db.found & (db.logodds >= SEND_LOGODDS) & ~self.near_prior)
        added, cleared = _cells(want & ~self.sent), _cells(self.sent & ~want)
        self.sent = want
        return added, cleared

    def sent_cells(self, rect=None) -> list:
        """The cells the planner holds from the sonar, (x, y); within ``rect`` (world
        [x0, y0, x1, y1]) only, when given."""
        if rect is None:
            return _cells(self.sent)
        (cx0, cy0), (cx1, cy1) = self.db.cell(rect[0], rect[1]), self.db.cell(rect[2], rect[3])
        inside = np.zeros_like(self.sent)
        inside[min(cy0, cy1):max(cy0, cy1) + 1, min(cx0, cx1):max(cx0, cx1) + 1] = True
        return _cells(self.sent & inside)

    def found_cells(self) -> list:
        return _cells(self.db.found)

    def to_world(self, cells) -> list:
        """Cells (x, y) as world points [x, y] (their centres, m)."""
        (ox, oy), r, h = self.db.origin, self.db.res, self.db.h
        return [[round(ox + (x + 0.5) * r, 6), round(oy + (h - 1 - y + 0.5) * r, 6)] for x, y in cells]
