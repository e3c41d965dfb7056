"""The planner as a Python library (docs/api.md): load a map, plan a path, or solve
one field for a goal and descend it from as many starts as wanted.

Cells are (x, y), column then row from the top, as ``harmonic-plan --start`` takes
them; a grid is what ``load_map`` returns or a 2-D numpy array (True or 1 =
blocked).  Bad input raises ``UserError`` with the command line's one-line message.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional, Sequence, Tuple, Union

import numpy as np

from .errors import UserError
from .jit import without_numba
from .maps import OccupancyGrid, inflate
from .maps import load_map as _load_map
from .paths import plan as _descend
from .problem import Problem
from .solver_limits import direct_serves
from .solvers import DEFAULT_SOLVER, SOLVERS, SolveResult, solve

Cell = Tuple[int, int]
Point = Tuple[float, float]
GridLike = Union[OccupancyGrid, np.ndarray]

__all__ = ["Cell", "Field", "OccupancyGrid", "Plan", "UserError", "load_map", "place", "plan"]


def load_map(path, *, unknown_free: bool = False) -> OccupancyGrid:
    """A map file, by its extension: Moving AI ``.map``, ROS ``.yaml``, ``.png``/``.pgm``
    image (dark = blocked) or ``.npy`` (1 = blocked).  ``unknown_free``: the unknown
    cells of ROS and image maps are free (by default blocked)."""
    return _load_map(path, unknown_blocked=not unknown_free)


@dataclass(frozen=True)
class Plan:
    """A planned path.  ``reachable``: the start is connected to the goal (else the
    path is empty and nothing was solved); ``arrived``: descent ended on the goal."""
    reachable: bool
    arrived: bool
    path: list            # [(x, y), ...] cells, start first, goal last
    length: float         # 1 per straight step, sqrt(2) per diagonal
    smooth_path: list     # [(x, y), ...] points, in cells, down the field's gradient
    smooth_length: float
    log_v: np.ndarray = field(repr=False)   # log V: 0 at the goal, -inf where unreachable
    converged: bool = False
    solver: Optional[str] = None            # the solver that gave the field
    notes: list = field(default_factory=list)   # fallbacks taken, in order
    sweeps: int = 0
    seconds: float = 0.0


def _as_grid(grid: GridLike) -> OccupancyGrid:
    if isinstance(grid, OccupancyGrid):
        return grid
    arr = np.asarray(grid)
    if arr.ndim != 2 or 0 in arr.shape:
        raise UserError(f"grid: expected a non-empty 2-D array or an OccupancyGrid, "
                        f"got shape {arr.shape}")
    if arr.dtype != bool:
        if not np.issubdtype(arr.dtype, np.number) or not np.isin(arr, (0, 1)).all():
            raise UserError("grid: a numeric grid must hold only 0 (free) and 1 (blocked)")
        arr = arr.astype(bool)
    return OccupancyGrid(arr)


def _padded(grid: GridLike, radius: float) -> Tuple[OccupancyGrid, float]:
    g = _as_grid(grid)
    if not isinstance(radius, (int, float)) or isinstance(radius, bool):
        raise UserError(f"--radius {radius!r}: must be a non-negative number of metres")
    if not (math.isfinite(radius) and radius >= 0):
        raise UserError(f"--radius {radius:g}: must be a non-negative number of metres")
    padding = radius / g.resolution
    return (inflate(g, padding) if padding else g), padding


def place(grid: OccupancyGrid, xy: Sequence[float], what: str, padding: float = 0.0,
          world: bool = False) -> Cell:
    """The cell ``xy`` names (``world``: metres in the map's frame), checked to be inside
    and free; ``what`` ("start", "goal") leads the message."""
    try:
        a, b = (float(v) for v in xy)
    except (TypeError, ValueError):
        raise UserError(f"{what} {xy!r}: expected two numbers (x, y)") from None
    if world:
        x, y = grid.world_to_cell(a, b)
    else:
        if a != int(a) or b != int(b):
            raise UserError(f"{what} {a:g} {b:g}: cell coordinates must be integers")
        x, y = int(a), int(b)
    if not grid.inside(x, y):
        raise UserError(f"{what} ({x}, {y}) is outside the {grid.width}x{grid.height} map")
    if grid.blocked[y, x]:
        why = f" after padding by {padding:g} cells" if padding else ""
        raise UserError(f"{what} ({x}, {y}) is on a blocked cell{why}")
    return x, y


def _solver(name: Optional[str]) -> str:
    name = DEFAULT_SOLVER if name is None else name
    if name not in SOLVERS:
        raise UserError(f"--solver {name!r}: choose from {', '.join(sorted(SOLVERS))}")
    return name


class Field:
    """One harmonic field for ``goal`` on ``grid``, solved on first use; then
    ``path_from(start)`` for as many starts as wanted, with no solve between them.

    ``radius`` (metres, the grid's resolution) pads the obstacles; ``kernel`` 9 is
    the paper's nine-point kernel, 5 the five-point one; ``solver`` one of
    ``harmonic-plan --solver``'s (default multigrid), run to the residual ``tol``
    within ``max_sweeps``.  ``world``: goal and starts in metres."""

    def __init__(self, grid: GridLike, goal: Sequence[float], *, kernel: int = 9,
                 solver: Optional[str] = None, radius: float = 0.0, tol: float = 1e-6,
                 max_sweeps: int = 200_000, estimate: Optional[str] = None, world: bool = False):
        if kernel not in (5, 9):
            raise UserError(f"--kernel {kernel}: choose 9 (the paper's) or 5")
        if not isinstance(tol, (int, float)) or isinstance(tol, bool) or not tol >= 0:
            shown = f"{tol:g}" if isinstance(tol, (int, float)) else repr(tol)
            raise UserError(f"--tol {shown}: must be non-negative (0 runs --max-sweeps sweeps)")
        if not isinstance(max_sweeps, int) or max_sweeps < 0:
            raise UserError(f"--max-sweeps {max_sweeps}: must be non-negative")
        self.solver = _solver(solver)
        self.grid, self.padding = _padded(grid, radius)
        self.world = world
        self.goal = place(self.grid, goal, "goal", self.padding, world)
        # one LU serves: build and solve with numba's twins, whose load is most of the
        # time of a small plan (``jit.without_numba``); the paths use numba, which many
        # starts pay for, but for ``plan``'s one
        self.quick = direct_serves(self.grid.blocked, self.solver)
        with without_numba(self.quick):
            self.problem = Problem.build(self.grid.blocked, [self.goal], kernel=kernel)
        self._options = {"tol": tol, "max_sweeps": max_sweeps,
                         **({"estimate": estimate} if estimate else {}),
                         **({"backend": "numpy"} if self.quick else {})}
        self._result: Optional[SolveResult] = None

    @property
    def result(self) -> SolveResult:
        """The solve (made now if not yet)."""
        if self._result is None:
            try:
                with without_numba(self.quick):
                    self._result = solve(self.problem, self.solver, **self._options)
            except ValueError as e:             # an unknown estimate
                raise UserError(str(e)) from None
        return self._result

    @property
    def log_v(self) -> np.ndarray:
        return self.result.log_v

    @property
    def converged(self) -> bool:
        return self.result.converged

    def reachable(self, start: Sequence[float]) -> bool:
        x, y = place(self.grid, start, "start", self.padding, self.world)
        return bool(self.problem.reachable(x, y))

    def path_from(self, start: Sequence[float]) -> Plan:
        """Steepest descent from ``start`` down this field."""
        return self._path_from(start, plain=False)

    def _path_from(self, start: Sequence[float], plain: bool) -> Plan:
        """``plain``: the path's loops as numba's twins, for a field's one path (the
        load of numba would cost more than they save)."""
        x, y = place(self.grid, start, "start", self.padding, self.world)
        if not self.problem.reachable(x, y):          # nothing to solve for this start
            unreached = np.where(self.problem.goal, 0.0, -np.inf)
            log_v = self._result.log_v if self._result is not None else unreached
            return Plan(False, False, [], 0.0, [], 0.0, log_v)
        res = self.result
        with without_numba(plain):
            p = _descend(self.problem, res.log_v, (x, y))
        return Plan(True, p.arrived, [(int(a), int(b)) for a, b in p.path], p.length,
                    [(float(a), float(b)) for a, b in p.smooth_path], p.smooth_length,
                    res.log_v, bool(res.converged), res.solver, list(res.notes),
                    int(res.sweeps), float(res.seconds))


def plan(grid: GridLike, start: Sequence[float], goal: Sequence[float], *, kernel: int = 9,
         solver: Optional[str] = None, radius: float = 0.0, tol: float = 1e-6,
         max_sweeps: int = 200_000, estimate: Optional[str] = None, world: bool = False) -> Plan:
    """A path from ``start`` to ``goal`` down a harmonic field (``Field``'s options);
    a start not connected to the goal gives a ``Plan`` with ``reachable`` False, and
    costs no solve."""
    f = Field(grid, goal, kernel=kernel, solver=solver, radius=radius, tol=tol,
              max_sweeps=max_sweeps, estimate=estimate, world=world)
    return f._path_from(start, plain=f.quick)
