"""What the clients have told the service, in the map's cells: the obstacles they
added over the a-priori map, the task goal, the intermediate goals and the robot.

The field's goal is the first intermediate goal still set (in the order they were
first set), else the task goal.  Points are world metres (ROS frame: y up), each
standing for the cell that contains it; a point outside the map is an error.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from ..geometry import wrap_angle
from .protocol import ProtocolError

MAX_INTERMEDIATE = 64           # status lists their names: at most 16 KiB


class ServiceState:
    def __init__(self, grid, radius_cells: float = 0.0):
        self.grid = grid                                    # OccupancyGrid, a priori (padded)
        self.radius_cells = float(radius_cells)             # padding of the added cells
        self.added = np.zeros_like(grid.blocked)            # cells the clients blocked
        self.grown = self.added.copy()                      # added, padded by radius_cells
        self.robot = None                                   # (cell, (x, y, theta) metres)
        self.goal = None                                    # (cell, (x, y) metres)
        self.intermediates = {}                             # name -> (cell, (x, y)), ordered
        self.version = 0                                    # map_version: obstacles and goals

    # -- coordinates --------------------------------------------------------------

    def cell(self, x: float, y: float, what: str = "point") -> tuple:
        """The cell containing world point (x, y); ProtocolError outside the map."""
        g = self.grid
        (ox, oy), r = g.origin, g.resolution
        if not (ox <= x < ox + g.width * r and oy <= y < oy + g.height * r):
            raise ProtocolError("outside_map", f"{what} ({x:g}, {y:g}) m is outside the map "
                                               f"[{ox:g}, {ox + g.width * r:g}) x [{oy:g}, "
                                               f"{oy + g.height * r:g}) m")
        cx, cy = g.world_to_cell(x, y)
        # rounding at the far edges may land one cell out
        return min(max(cx, 0), g.width - 1), min(max(cy, 0), g.height - 1)

    def blocked(self) -> np.ndarray:
        """The map the field plans on: a priori plus added (a new array)."""
        return self.grid.blocked | self.grown

    def _regrow(self):
        if self.radius_cells > 0 and self.added.any():
            from ..maps.padding import inflate
            self.grown = inflate(dataclasses.replace(self.grid, blocked=self.added),
                                 self.radius_cells, border_blocked=False).blocked
        else:
            self.grown = self.added.copy()

    def _free_goal(self, x, y, what):
        c = self.cell(x, y, what)
        if self.grid.blocked[c[1], c[0]] or self.grown[c[1], c[0]]:
            raise ProtocolError("blocked_cell", f"{what} ({x:g}, {y:g}) m lies on blocked cell {c}")
        return c

    # -- goals ----------------------------------------------------------------------

    def active_goal(self):
        """(name or None, cell, (x, y) metres) of the field's goal, or None."""
        for key, (c, xy) in self.intermediates.items():
            return key, c, xy
        return (None, *self.goal) if self.goal else None

    def set_goal(self, x, y) -> bool:
        c = self._free_goal(x, y, "goal")
        return self._changed(self.goal is None or self.goal[0] != c, "goal", (c, (x, y)))

    def unset_goal(self) -> bool:
        return self._changed(self.goal is not None, "goal", None)

    def set_intermediate(self, key, x, y) -> bool:
        c = self._free_goal(x, y, f"intermediate goal {key!r}")
        old = self.intermediates.get(key)
        if old is None and len(self.intermediates) >= MAX_INTERMEDIATE:
            raise ProtocolError("bad_value", f"at most {MAX_INTERMEDIATE} intermediate goals")
        self.intermediates[key] = (c, (x, y))              # a known name keeps its place
        return self._bump(old is None or old[0] != c)

    def unset_intermediate(self, key) -> bool:
        # a name not set is no error: a retried request must not fail
        return self._bump(self.intermediates.pop(key, None) is not None)

    def _changed(self, changed, attr, value):
        if changed:
            setattr(self, attr, value)
        return self._bump(changed)

    def _bump(self, changed):
        self.version += changed
        return changed

    # -- obstacles ------------------------------------------------------------------

    def mask(self, cells=(), rects=()) -> np.ndarray:
        """The cells named: each point's cell, and every cell a closed rectangle
        [x0, y0, x1, y1] touches.  All are checked before any is used."""
        m = np.zeros_like(self.added)
        for i, (x, y) in enumerate(cells):
            cx, cy = self.cell(x, y, f"cells[{i}]")
            m[cy, cx] = True
        for i, (x0, y0, x1, y1) in enumerate(rects):
            # world y grows up, rows down: the top-left cell holds (min x, max y)
            ax, ay = self.cell(min(x0, x1), max(y0, y1), f"rects[{i}] corner")
            bx, by = self.cell(max(x0, x1), min(y0, y1), f"rects[{i}] corner")
            m[ay:by + 1, ax:bx + 1] = True
        return m

    def add_obstacles(self, m) -> bool:
        self.added |= m
        old = self.grown
        self._regrow()
        return self._bump(bool((self.grown & ~old & ~self.grid.blocked).any()))

    def remove_obstacles(self, m) -> bool:
        self.added &= ~m                       # never the a-priori map
        old = self.grown
        self._regrow()
        return self._bump(bool((old & ~self.grown & ~self.grid.blocked).any()))

    # -- the robot --------------------------------------------------------------------

    def robot_blocked(self) -> bool:
        """Whether the robot's cell is blocked: a priori, added, or their padding."""
        if self.robot is None:
            return False
        x, y = self.robot[0]
        return bool(self.grid.blocked[y, x] or self.grown[y, x])

    def set_robot(self, x, y, theta) -> tuple:
        c = self.cell(x, y, "robot")
        self.robot = (c, (x, y, wrap_angle(theta)))
        return c
