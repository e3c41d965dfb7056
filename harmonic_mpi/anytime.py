"""Anytime planning (single process): fields at several resolutions iterate together,
and a trajectory vector is always available from the finest level that can be
trusted.

Level 0 is the planning grid; level k merges 2^k x 2^k cells (a coarse cell is
blocked when more than half of its cells are, and the goal's and robot's coarse
cells are kept free).  Every ``step`` gives each unconverged level one sweep of
four-colour Gauss-Seidel, so coarse levels, being small, converge first.  With
``seed``, a level that converges restarts the next finer one from its field,
interpolated.  Measured on the office map, that costs sweeps rather than saving
them (a 2x2 goal block holds far more potential than the one goal cell, so the
coarse field is no close estimate of the fine one); it is off by default.
Control climbs from coarse to fine by one of the paper's rules, and an update of
the map or the goal drops it back to the coarsest level.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .estimate import ESTIMATES
from .field import ExtField
from .kernels import backend
from .paths import _best_step, _bilinear_gradient
from .kernels.layout import DI, DJ
from .problem import Problem
from .solvers import _log_gap

RULES = ("residual", "agreement")


def coarsen(blocked: np.ndarray, factor: int, keep_free=()) -> np.ndarray:
    """Blocked where more than half of a factor x factor block is (edge blocks count
    the missing cells as blocked); the coarse cells of ``keep_free`` (x, y) stay free."""
    h, w = blocked.shape
    hc, wc = -(-h // factor), -(-w // factor)
    pad = np.ones((hc * factor, wc * factor), dtype=bool)
    pad[:h, :w] = blocked
    share = pad.reshape(hc, factor, wc, factor).mean(axis=(1, 3))
    coarse = share > 0.5
    for x, y in keep_free:
        coarse[y // factor, x // factor] = False
    return coarse


def refine(log_v_coarse: np.ndarray, factor: int, shape) -> np.ndarray:
    """A coarse log V over the fine grid: bilinear between coarse cell centres where
    all four are finite, else the value of the coarse cell the fine cell lies in."""
    hc, wc = log_v_coarse.shape
    ys = (np.arange(shape[0]) + 0.5) / factor - 0.5
    xs = (np.arange(shape[1]) + 0.5) / factor - 0.5
    y0 = np.clip(np.floor(ys).astype(int), 0, hc - 1)
    x0 = np.clip(np.floor(xs).astype(int), 0, wc - 1)
    y1, x1 = np.minimum(y0 + 1, hc - 1), np.minimum(x0 + 1, wc - 1)
    fy = np.clip(ys - y0, 0.0, 1.0)[:, None]
    fx = np.clip(xs - x0, 0.0, 1.0)[None, :]
    q = log_v_coarse
    a, b = q[np.ix_(y0, x0)], q[np.ix_(y0, x1)]
    c, d = q[np.ix_(y1, x0)], q[np.ix_(y1, x1)]
    with np.errstate(invalid="ignore"):
        bil = (1 - fy) * ((1 - fx) * a + fx * b) + fy * ((1 - fx) * c + fx * d)
    own = q[np.ix_(np.minimum(np.arange(shape[0]) // factor, hc - 1),
                   np.minimum(np.arange(shape[1]) // factor, wc - 1))]
    ok = np.isfinite(a) & np.isfinite(b) & np.isfinite(c) & np.isfinite(d)
    return np.where(ok, bil, own)


@dataclass
class Level:
    factor: int
    problem: Problem
    field: ExtField
    sweeps: int = 0
    residual: float = math.inf
    converged: bool = False
    seeded: bool = False
    _log: tuple = (-1, None)        # (sweeps, log V) cached between sweeps

    def log_v(self) -> np.ndarray:
        if self._log[0] != self.sweeps:           # reset to -1 when the field is replaced
            self._log = (self.sweeps, self.field.to_log())
        return self._log[1]

    def vector(self, x: int, y: int):
        """Unit steepest-descent direction (of U) at fine cell (x, y), or None."""
        cx, cy = x // self.factor, y // self.factor
        lv = self.log_v()
        if not self.problem.reach[cy, cx] or self.problem.goal[cy, cx]:
            return None
        g = _bilinear_gradient(lv, cx, cy)
        if g is None or not (g[0] or g[1]):
            k = _best_step(lv, self.problem.moves_p, cy, cx)
            if k < 0:
                return None
            g = (float(DJ[k]), float(DI[k]))
        n = math.hypot(*g)
        return g[0] / n, g[1] / n


def angle(a, b) -> float:
    """Degrees between two unit vectors."""
    return math.degrees(math.acos(max(-1.0, min(1.0, a[0] * b[0] + a[1] * b[1]))))


class AnytimePlanner:
    def __init__(self, blocked, goal, robot, levels: int = 3, tol: float = 1e-6,
                 rule: str = "residual", agree_degrees: float = 10.0, estimate: str = "corridor",
                 seed: bool = False):
        if rule not in RULES:
            raise ValueError(f"unknown switching rule {rule!r}: choose {', '.join(RULES)}")
        if levels < 1:
            raise ValueError(f"levels {levels}: at least 1")
        self.tol, self.rule, self.agree = tol, rule, agree_degrees
        self.estimate, self.seed = estimate, seed
        self.kb = backend("numba")
        self.robot = tuple(robot)
        self.reset(np.asarray(blocked, dtype=bool), tuple(goal), levels)

    # -- the map -------------------------------------------------------------------

    def reset(self, blocked, goal, levels=None):
        """Rebuild every level for a new map or goal; control drops to the coarsest."""
        self.blocked, self.goal = blocked, goal
        n = levels or len(self.levels)
        self.levels = []
        for k in range(n):
            f = 2 ** k
            b = blocked if f == 1 else coarsen(blocked, f, keep_free=[goal, self.robot])
            p = Problem.build(b, [(goal[0] // f, goal[1] // f)])
            est = ESTIMATES[self.estimate](p)
            self.levels.append(Level(f, p, ExtField.from_log(est)))
        self.control = n - 1

    def update_map(self, blocked=None, goal=None):
        self.reset(self.blocked if blocked is None else np.asarray(blocked, dtype=bool),
                   self.goal if goal is None else tuple(goal))

    # -- iterating -----------------------------------------------------------------

    def step(self, sweeps: int = 1):
        """``sweeps`` sweeps of every unconverged level, coarse ones first."""
        for _ in range(sweeps):
            for k in range(len(self.levels) - 1, -1, -1):
                lev = self.levels[k]
                if lev.converged:
                    continue
                p = lev.problem
                we, wd = p.weights
                gap = self.kb.sweep(lev.field.m, lev.field.lev, p.links_p, we, wd, 1.0, 0, 0)
                lev.sweeps += 1
                r = _log_gap(gap)
                if r < self.tol:
                    r = _log_gap(self.kb.residual(lev.field.m, lev.field.lev, p.links_p, we, wd))
                lev.residual = r
                if r < self.tol or not p.links_p.any():
                    lev.converged = True
                    if self.seed:
                        self._seed_finer(k)

    def _seed_finer(self, k: int):
        """Start the next finer level, if unconverged and unseeded, from this level's
        field: a cascade, each level seeded by its nearest coarser one."""
        coarse = self.levels[k]
        for j in range(k - 1, max(k - 2, -1), -1):
            fine = self.levels[j]
            if fine.converged or fine.seeded:
                continue
            ratio = coarse.factor // fine.factor
            est = refine(coarse.log_v(), ratio, fine.problem.shape)
            est = np.where(fine.problem.reach, np.where(np.isfinite(est), est,
                                                        ESTIMATES[self.estimate](fine.problem)), -np.inf)
            est[fine.problem.goal] = 0.0
            fine.field = ExtField.from_log(est)
            fine.seeded = True
            fine._log = (-1, None)

    # -- the trajectory vector -----------------------------------------------------

    def vector(self, robot=None):
        """(level index, unit vector) that steers now, climbing the control level
        from coarse to fine by the chosen rule.  Never None while any level
        has a direction at the robot."""
        if robot is not None:
            self.robot = tuple(robot)
        x, y = self.robot
        vecs = [lev.vector(x, y) for lev in self.levels]
        if self.rule == "residual":
            for k, lev in enumerate(self.levels):
                if lev.converged and vecs[k] is not None and k < self.control:
                    self.control = k
                    break
        else:
            k = self.control
            while k > 0 and vecs[k] is not None and vecs[k - 1] is not None \
                    and angle(vecs[k], vecs[k - 1]) <= self.agree:
                k -= 1
            self.control = k
        for k in range(self.control, len(self.levels)):      # a usable level, finest first
            if vecs[k] is not None:
                return k, vecs[k]
        return self.control, None
