"""The iterating core of the service: one anytime field over the map or a window
of it, behind the calls an MPI master would also answer (``step``, ``vector``,
``update_map``, ``set_robot``, ``field``, ``levels``).

It wraps ``WindowedPlanner``; without a window the window is the whole map, which
never slides, so it is the plain ``AnytimePlanner`` on the map.  A goal or map the
planner cannot use (a goal cell made blocked, no route in the room graph) is no
error of the request that caused it: the engine holds no field until a later
change makes one possible, and ``note`` says why.
"""
from __future__ import annotations

import math
import socket
import time
from collections import deque
from dataclasses import asdict, dataclass
from typing import NamedTuple, Optional

import numpy as np

from ..errors import UserError
from ..windowed import WindowedPlanner

# what the planner raises for a goal or map it cannot use (the room graph: UserError)
UNUSABLE = (ValueError, UserError)
IDLE_POLL_MS = 50          # converged or no goal: the service blocks this long for requests
WARM_STEPS = 20_000        # warm_up's bound on the steps of its scratch field (a few hundred do)


class Steer(NamedTuple):
    """What steers at the robot: the level (None without a field) and the unit
    vector in cells, x right and y down (None where there is none)."""
    level: Optional[int]
    direction: Optional[tuple]


class FieldView(NamedTuple):
    """The finest level's field: log V (None without a field), its blocked cells and
    the window's top-left cell (x0, y0) in the map."""
    log_v: Optional[np.ndarray]
    blocked: Optional[np.ndarray]
    origin: Optional[tuple]


@dataclass(frozen=True)
class LevelState:
    """One level as ``status`` shows it (residual None while not finite)."""
    level: int
    factor: int
    shape: list
    sweeps: int
    converged: bool
    residual: Optional[float]
    relaxed_by: str = "server"       # or "slaves": under mpiexec, who relaxes the level

    def as_dict(self) -> dict:
        return asdict(self)


class FieldEngine:
    def __init__(self, blocked, window=None, levels: int = 3, solver: str = "multigrid",
                 tol: float = 1e-6):
        self.blocked = np.asarray(blocked, dtype=bool)
        h, w = self.blocked.shape
        self.windowed = window is not None      # without --window the window never slides
        self.window = window or max(h, w, 3)
        self.options = {"levels": levels, "solver": solver, "tol": tol}
        self.goal = self.robot = self.planner = None
        self.note = "no goal yet (set_goal)"
        self._steps = 0                         # steps since start (every level one sweep)
        self.restarts = 0
        self.restarted_at = time.monotonic()
        self.step_times = deque()               # monotonic end of each step in the last second

    # -- changes ------------------------------------------------------------------

    def update_map(self, blocked=None, goal=None):
        """A new map and/or goal cell (global): the field restarts (warm where the
        planner can).  ``None`` keeps the current one."""
        if blocked is not None:
            self.blocked = np.asarray(blocked, dtype=bool)
        if goal is not None:
            self.goal = tuple(goal)
        if self.planner is None:
            self._build()
            return
        try:
            self.planner.update_map(blocked=blocked, goal=goal)
        except UNUSABLE as e:
            self.drop_field(e)
            return
        self._restarted()

    def clear_goal(self):
        self.goal = self.planner = None
        self.note = "no goal (set_goal)"

    def set_robot(self, cell):
        cell = tuple(cell)
        moved, self.robot = cell != self.robot, cell
        if self.planner is None:
            if moved:                           # a new start may give a route
                self._build()
            return
        try:
            if self.planner.set_robot(*cell):   # the window slid: the levels restarted
                self._restarted()
        except UNUSABLE as e:
            self.drop_field(e)

    def _build(self):
        if self.goal is None or self.robot is None:
            self.note = "no goal yet (set_goal)" if self.goal is None else \
                "no robot position yet (set_robot)"
            return
        try:
            self.planner = WindowedPlanner(self.blocked, self.goal, self.robot,
                                           window=self.window, **self.options)
        except UNUSABLE as e:
            self.drop_field(e)
            return
        self._restarted()

    def drop_field(self, e):
        self.planner, self.note = None, f"no field: {e}"

    def _restarted(self):
        self.note = None
        self.restarts += 1
        self.restarted_at = time.monotonic()

    # -- iterating ------------------------------------------------------------------

    @property
    def converged(self) -> bool:
        return self.planner is not None and self.planner.converged

    @property
    def iterating(self) -> bool:
        return self.planner is not None and not self.planner.converged

    def poll_ms(self) -> int:
        """How long the service may wait for a request before the next ``tick``."""
        return 0 if self.iterating else IDLE_POLL_MS

    def tick(self):
        """The service's turn between requests: one step while the field iterates."""
        if self.iterating:
            self.step()

    def step(self):
        self.planner.step()
        self._steps += 1
        now = time.monotonic()
        self.step_times.append(now)
        self._trim(now)

    @property
    def steps(self) -> int:
        """Steps since the service started."""
        return self._steps

    def sweeps_per_second(self) -> float:
        self._trim(time.monotonic())
        return float(len(self.step_times))

    def _trim(self, now):
        while self.step_times and self.step_times[0] < now - 1.0:
            self.step_times.popleft()

    def close(self):
        """The service is stopping (nothing to release in one process)."""

    def hosts(self) -> list:
        """The host of each rank (one process: this one)."""
        return [socket.gethostname()]

    def vector(self) -> Steer:
        """What steers at the robot; ``Steer(None, None)`` without a field."""
        if self.planner is None:
            return Steer(None, None)
        return Steer(*self.planner.vector())

    @property
    def focus(self) -> bool:
        return self.planner is not None and self.planner.steered_by_focus

    def why_none(self) -> str:
        """Why ``vector`` gives no direction."""
        if self.planner is None:
            return self.note
        if self.robot == self.goal:
            return "at the goal"
        lev = self.planner.levels[0]
        x, y = self.planner.window.to_local(*self.robot)
        if lev.problem.blocked[y, x]:
            return "the robot's cell is blocked"
        if not lev.problem.reach[y, x]:
            return "the robot is not connected to the goal"
        return "no level has a direction at the robot yet"

    def escape(self, near: tuple, reach: int):
        """The cell a robot whose own cell is blocked is led to: the free cell within
        ``reach`` cells that the finest level connects to the goal, nearest to ``near``
        (the robot's position in fractional map cells); None without one.  A robot's
        centre ends up inside an obstacle's padding when sonar finds the obstacle as
        the robot passes it, and no level has a direction there."""
        if self.planner is None or self.robot is None:
            return None
        prob = self.planner.levels[0].problem
        lx, ly = self.planner.window.to_local(*self.robot)
        h, w = prob.blocked.shape
        y0, y1, x0, x1 = max(ly - reach, 0), min(ly + reach + 1, h), max(lx - reach, 0), min(lx + reach + 1, w)
        ys, xs = np.nonzero(~prob.blocked[y0:y1, x0:x1] & prob.reach[y0:y1, x0:x1])
        if not len(ys):
            return None
        ys, xs = ys + y0, xs + x0
        gx, gy = self.planner.window.to_global(xs, ys)
        dist = np.round((gx + 0.5 - near[0]) ** 2 + (gy + 0.5 - near[1]) ** 2, 9)
        log_v = self.planner.known_log(0)
        # of cells as near, the one nearer the goal (descent climbs log V)
        up = -log_v[ys, xs] if log_v is not None else np.zeros(len(ys))
        i = int(np.lexsort((up, dist))[0])
        return int(gx[i]), int(gy[i])

    # -- reading --------------------------------------------------------------------

    def window_origin(self):
        """The window's top-left cell (x0, y0) in the map; None without ``window``
        (the field is the whole map) or without a field."""
        if not self.windowed or self.planner is None:
            return None
        return tuple(self.planner.window.origin)

    def field(self, level: int = 0) -> FieldView:
        """Level ``level``'s log V (0 the finest), its blocked cells and the window's
        origin; Nones without a field.  The caller checks ``level`` < len(levels())."""
        if self.planner is None:
            return FieldView(None, None, None)
        lev = self.planner.levels[level]
        return FieldView(self.planner.known_log(level), lev.problem.blocked,
                         tuple(self.planner.window.origin))

    def levels(self) -> list:
        """A ``LevelState`` for each level, finest first; [] without a field."""
        if self.planner is None:
            return []
        return [LevelState(k, lev.factor, list(lev.problem.shape), lev.sweeps, lev.converged,
                           lev.residual if math.isfinite(lev.residual) else None,
                           self._relaxed_by(k))
                for k, lev in enumerate(self.planner.levels)]

    def _relaxed_by(self, k: int) -> str:
        return "server"

    def balance_status(self):
        """status.balance: None in one process (nothing to balance)."""
        return None

    def round_count(self):
        """status.rounds: None in one process (no rounds: the server relaxes between
        requests)."""
        return None

    # -- start-up -------------------------------------------------------------------

    def warm_up(self, sweep: bool = True):
        """Load now what the first goal would load on the request path (numba's
        cached kernels for the pyramid, the estimate and the sweep; scipy for the
        focus patch and direct solves; the room graph for a goal outside a window):
        a scratch field of two rooms and a door, with these options, built, stepped
        until converged and asked for its vector and field.  ``sweep=False`` (rank 0
        under mpiexec, which never sweeps) builds it and asks it only.  Measured on
        the office map under load: the first set_goal took 2.1-3.2 s without it,
        10-21 ms with it."""
        b = np.zeros((16, 40), dtype=bool)
        b[0, :] = b[-1, :] = b[:, 0] = b[:, -1] = True
        b[:, 20] = True
        b[7:9, 20] = False                          # the door
        scratch = FieldEngine(b, window=12 if self.windowed else None, **self.options)
        scratch.set_robot((3, 8))
        scratch.update_map(goal=(36, 8))            # outside a window: projected on its border
        for _ in range(WARM_STEPS if sweep else 0):
            if not scratch.iterating:
                break
            scratch.step()
            scratch.vector()
        scratch.vector()
        scratch.field()
