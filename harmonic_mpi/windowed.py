"""The anytime planner on a window that slides with the robot over a larger map.

The field covers W x W cells around the robot (``window.SlidingWindow``).  When the
robot leaves the window's central region, the window re-centres and the levels are
rebuilt; the finest starts from the old field where the windows overlap.  A goal
outside the window is projected onto its border along the room graph's route
(``rooms.project_goal``), and projected again after every slide.
Coordinates in and out are the global map's cells.
"""
from __future__ import annotations

import numpy as np

from .anytime import AnytimePlanner
from .window import SlidingWindow

ANCHOR_CELLS = 8       # how far from a blocked robot cell its route may start


def window_goals(window, blocked, graph, start, goal) -> list:
    """The global cells of a window's goal: the goal itself if inside, else the
    border cells where the room graph's route from ``start`` leaves the window; []
    when the graph has no route.  ``graph()`` gives the graph, asked for only when
    the goal lies outside."""
    if window.contains(*goal):
        return [tuple(goal)]
    from .rooms import project_goal
    (x0, y0), (w, h) = window.origin, window.extent
    return [tuple(c) for c in project_goal(graph(), blocked, (x0, y0, w, h), start, goal)]


class WindowedPlanner:
    def __init__(self, blocked, goal, robot, window: int, graph=None, margin: float = 0.25,
                 **anytime):
        self.blocked = np.asarray(blocked, dtype=bool)
        self.goal, self.robot = tuple(goal), tuple(robot)
        self.window = SlidingWindow(self.blocked.shape, window, margin)
        self.window.origin = self.window.centred_on(*self.robot)
        self._graph = graph
        self._extracted = graph is None
        self.slides = 0
        self.goals = self._local_goals()            # global cells of the local field's goal
        self.planner = AnytimePlanner(self.window.view(self.blocked), self._to_local(self.goals),
                                      self.window.to_local(*self.robot), **anytime)

    # -- coordinates and goals -----------------------------------------------------

    @property
    def graph(self):
        if self._graph is None:                     # extracted only once a goal lies outside
            from .rooms import extract_graph
            self._graph = extract_graph(self.blocked)
        return self._graph

    def _to_local(self, cells):
        return [self.window.to_local(x, y) for x, y in cells]

    def _local_goals(self):
        """The local field's goal cells (global); [] when the room graph has no route."""
        return window_goals(self.window, self.blocked, lambda: self.graph, self.anchor(), self.goal)

    def anchor(self) -> tuple:
        """Where the route starts: the robot's cell, or when that is blocked the nearest
        free cell within ANCHOR_CELLS.  A robot's centre lies in an obstacle's padding
        when sonar found the obstacle as it passed; routed from there, the route (no
        room holds a blocked cell) and with it the field would be lost, and the robot,
        given no direction, would stand for good."""
        x, y = self.robot
        if not self.blocked[y, x]:
            return self.robot
        r = ANCHOR_CELLS
        y0, x0 = max(y - r, 0), max(x - r, 0)
        ys, xs = np.nonzero(~self.blocked[y0:y + r + 1, x0:x + r + 1])
        if not len(ys):
            return self.robot
        i = int(np.argmin((ys + y0 - y) ** 2 + (xs + x0 - x) ** 2))
        return int(xs[i] + x0), int(ys[i] + y0)

    @property
    def goal_inside(self) -> bool:
        return self.window.contains(*self.goal)

    # -- the robot and the map -----------------------------------------------------

    def set_robot(self, x: int, y: int) -> bool:
        """The robot is at global (x, y); slides the window if it must.  True if it slid."""
        self.robot = (int(x), int(y))
        if not self.window.needs_slide(*self.robot):
            self.planner.robot = self.window.to_local(*self.robot)
            return False
        old_goals, old_log = self.goals, self.planner.known_log(0)
        dummy = np.full(self.window.extent[::-1], -np.inf)
        carried, _ = self.window.slide(*self.robot, old_log if old_log is not None else dummy, dummy)
        self.slides += 1
        self.goals = self._local_goals()
        if not self.goals:
            raise ValueError(f"no route from {self.robot} to the goal {self.goal} in the room graph")
        self.planner.robot = self.window.to_local(*self.robot)
        same = set(self.goals) == set(old_goals)     # a new local goal starts cold
        self.planner.reset(self.window.view(self.blocked), self._to_local(self.goals),
                           start_finest=carried if same else None)
        return True

    def update_map(self, blocked=None, goal=None):
        """New global obstacles or a new global goal: the local levels restart."""
        if blocked is not None:
            self.blocked = np.asarray(blocked, dtype=bool)
            if self._extracted:
                self._graph = None                  # extracted again from the new map
        if goal is not None:
            self.goal = tuple(goal)
        goals = self._local_goals()
        if not goals:
            raise ValueError(f"no route from {self.robot} to the goal {self.goal} in the room graph")
        self.goals = goals
        self.planner.update_map(blocked=self.window.view(self.blocked), goal=self._to_local(goals))

    # -- planning ------------------------------------------------------------------

    def step(self, n: int = 1):
        self.planner.step(n)

    @property
    def converged(self) -> bool:
        return self.planner.converged

    def vector(self):
        """(level, unit vector) at the robot, as ``AnytimePlanner.vector``."""
        return self.planner.vector(self.window.to_local(*self.robot))

    def known_log(self, k: int = 0):
        """The window's log V of level k as far as it is known (``AnytimePlanner.known_log``)."""
        return self.planner.known_log(k)

    @property
    def levels(self) -> list:
        """The local field's levels, finest first (``AnytimePlanner.levels``)."""
        return self.planner.levels

    @property
    def steered_by_focus(self) -> bool:
        """Whether the last ``vector`` came from the focus patch."""
        return self.planner.steered_by_focus

    def at_goal(self) -> bool:
        return self.robot == self.goal
