"""A level of the anytime planner (one resolution's problem and field, and the
trajectory vector it gives), and the focus patch solved on a converged level."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..descent import best_step, bilinear_gradient
from ..field import ExtField, log_of
from ..kernels.layout import DI, DJ
from ..problem import Problem


@dataclass
class Level:
    factor: int
    problem: Problem
    field: ExtField
    sweeps: int = 0
    residual: float = math.inf
    converged: bool = False
    seeded: bool = False
    seconds: float = 0.0            # time spent solving this level since the last reset
    version: int = 0                # bumped whenever the field changes
    start: np.ndarray = None        # log V to start a direct solve from (no field yet)
    mg: object = None               # multigrid: the level's hierarchy, once it iterates
    cycles: int = 0                 # multigrid cycles since it (re)started
    restarted: bool = False         # multigrid: started again from the estimate
    _log: tuple = (-1, None)        # (version, log V) cached between changes

    def known_log(self):
        """log V of the field, or of the start it waits to be solved from, or None."""
        return self.log_v() if self.field is not None else self.start

    def changed(self):
        self.version += 1

    def log_v(self) -> np.ndarray:
        if self._log[0] != self.version:
            self._log = (self.version, self.field.to_log())
        return self._log[1]

    def vector(self, x: int, y: int):
        """Unit steepest-descent direction (of U) at fine cell (x, y), or None.  Reads
        only the cells around (x, y), so asking costs nothing next to a sweep."""
        cx, cy = x // self.factor, y // self.factor
        p = self.problem
        if self.field is None:                   # a direct level not yet solved
            return None
        if not (0 <= cy < p.shape[0] and 0 <= cx < p.shape[1]) or not p.reach[cy, cx] \
                or p.goal[cy, cx]:
            return None
        # a 5x5 patch of log V around the cell (padded arrays: the ghost ring is V=0)
        lo_i, lo_j = max(cy - 1, 0), max(cx - 1, 0)
        m = self.field.m[lo_i:cy + 4, lo_j:cx + 4]
        lev = self.field.lev[lo_i:cy + 4, lo_j:cx + 4]
        patch = log_of(m, lev)
        oy, ox = cy + 1 - lo_i, cx + 1 - lo_j    # the cell in the patch
        mv = p.moves_p
        # interpolate only over a square whose four sides are couplings: across a cut
        # coupling (a wall between coarse cells) the values on both sides are finite
        square = mv[cy + 1, cx + 1] & 0b1001 == 0b1001 and mv[cy + 2, cx + 1] & 1 \
            and mv[cy + 1, cx + 2] & 0b1000
        g = bilinear_gradient(patch, ox, oy) if square else None
        if g is None or not (g[0] or g[1]):
            k = best_step(patch, p.moves_p[cy + 1, cx + 1], oy, ox)
            if k < 0:
                return None
            g = (float(DJ[k]), float(DI[k]))
        n = math.hypot(*g)
        return g[0] / n, g[1] / n


@dataclass
class Focus:
    """A fine patch around the robot, solved exactly with its border held at a
    converged coarse level's field (refined): the coarse level's far field with the
    fine geometry near the robot.  Its vector is the coarse level's answer at fine
    resolution (measured on 512 x 512 windows: within 10 degrees of the converged
    finest field at 94-99% of the path's cells, against 14-62% for the coarsest
    level's own vector)."""
    source: int                 # the level whose field holds the border
    version: int                # that level's field version
    origin: tuple               # fine (x0, y0) of the patch's top-left cell
    level: Level                # the patch as a level of factor 1
    centre: tuple               # the robot cell it was solved for
    seconds: float = 0.0
