"""The local window: the field covers W x W cells of a larger map around the robot.

The window re-centres on the robot once it leaves the central region (a margin on
each side), and the part of the old field that the new window still covers is
carried over as the warm start; the rest comes from an estimate.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class SlidingWindow:
    shape: tuple            # (H, W) of the global map
    size: int               # window side W (clipped to the map)
    margin: float = 0.25    # the robot may wander this share of W from each side
    origin: tuple = (0, 0)  # global (x0, y0) of the window's top-left cell

    def __post_init__(self):
        if self.size < 3:
            raise ValueError(f"window size {self.size}: must be at least 3 cells")
        if not 0 <= self.margin < 0.5:
            raise ValueError(f"window margin {self.margin}: must be in [0, 0.5)")

    @property
    def extent(self) -> tuple:
        """(width, height) of the window: the size, or the map where it is smaller."""
        return min(self.size, self.shape[1]), min(self.size, self.shape[0])

    def centred_on(self, x: int, y: int) -> tuple:
        w, h = self.extent
        x0 = int(np.clip(x - w // 2, 0, self.shape[1] - w))
        y0 = int(np.clip(y - h // 2, 0, self.shape[0] - h))
        return x0, y0

    def contains(self, x: int, y: int) -> bool:
        (x0, y0), (w, h) = self.origin, self.extent
        return x0 <= x < x0 + w and y0 <= y < y0 + h

    def needs_slide(self, x: int, y: int) -> bool:
        """The robot has left the central region (and re-centring would move the window)."""
        (x0, y0), (w, h) = self.origin, self.extent
        mx, my = int(self.margin * w), int(self.margin * h)
        inside = x0 + mx <= x < x0 + w - mx and y0 + my <= y < y0 + h - my
        return not inside and self.centred_on(x, y) != self.origin

    def view(self, arr: np.ndarray) -> np.ndarray:
        (x0, y0), (w, h) = self.origin, self.extent
        return arr[y0:y0 + h, x0:x0 + w]

    def to_local(self, x: int, y: int) -> tuple:
        return x - self.origin[0], y - self.origin[1]

    def to_global(self, x: int, y: int) -> tuple:
        return x + self.origin[0], y + self.origin[1]

    def slide(self, x: int, y: int, log_v: np.ndarray, fill: np.ndarray):
        """Re-centre on (x, y).  Returns the warm start for the new window: the old
        window's ``log_v`` where the windows overlap, ``fill`` (the new window's
        estimate) elsewhere; and the mask of carried cells."""
        old = self.origin
        self.origin = self.centred_on(x, y)
        w, h = self.extent
        warm = np.array(fill, dtype=float, copy=True)
        carried = np.zeros((h, w), dtype=bool)
        dx, dy = self.origin[0] - old[0], self.origin[1] - old[1]
        xs = slice(max(0, -dx), min(w, w - dx))         # new-window columns also in the old
        ys = slice(max(0, -dy), min(h, h - dy))
        if xs.start < xs.stop and ys.start < ys.stop:
            warm[ys, xs] = log_v[ys.start + dy:ys.stop + dy, xs.start + dx:xs.stop + dx]
            carried[ys, xs] = True
        return warm, carried
