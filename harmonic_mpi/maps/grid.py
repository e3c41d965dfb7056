"""The occupancy grid: one type for every map format."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class OccupancyGrid:
    """A boolean grid of blocked cells with a world frame.

    ``blocked[y, x]``: row ``y`` counted from the top, column ``x`` from the left
    (the Moving AI convention, also how images are stored).  World frame as in ROS:
    ``origin`` is the world position (metres) of the lower-left corner of the
    lower-left cell, world y grows upwards, ``resolution`` is metres per cell.
    """

    blocked: np.ndarray
    resolution: float = 1.0
    origin: tuple[float, float] = (0.0, 0.0)
    name: str = ""
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.blocked = np.ascontiguousarray(self.blocked, dtype=bool)
        if self.blocked.ndim != 2 or 0 in self.blocked.shape:
            raise ValueError("an occupancy grid needs a non-empty 2-D array")

    @property
    def height(self) -> int:
        return self.blocked.shape[0]

    @property
    def width(self) -> int:
        return self.blocked.shape[1]

    def inside(self, x: int, y: int) -> bool:
        return 0 <= x < self.width and 0 <= y < self.height

    def is_free(self, x: int, y: int) -> bool:
        return self.inside(x, y) and not self.blocked[y, x]

    def cell_to_world(self, x: float, y: float) -> tuple[float, float]:
        """Centre of cell (x, y) (fractional cells allowed) in metres."""
        wx = self.origin[0] + (x + 0.5) * self.resolution
        wy = self.origin[1] + (self.height - 1 - y + 0.5) * self.resolution
        return wx, wy

    def world_to_cell(self, wx: float, wy: float) -> tuple[int, int]:
        """The cell containing world point (wx, wy); may lie outside the grid."""
        x = int(np.floor((wx - self.origin[0]) / self.resolution))
        y = self.height - 1 - int(np.floor((wy - self.origin[1]) / self.resolution))
        return x, y
