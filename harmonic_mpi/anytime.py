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

``solver="direct"`` solves one level exactly per ``step`` instead, coarsest first,
each starting from the next coarser solution (the scaled LU needs only a fair
estimate of log V, and interpolating a solved coarse level is cheaper than the
corridor estimate on large windows).  With ``warm`` (default), a map update with the
same goal starts every level from its previous field where the cell is still
reachable; a new goal starts cold.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .estimate import ESTIMATES
from .field import ExtField
from .kernels import backend
from .kernels.layout import DI, DJ, LEVEL_BITS, LN2, STEP
from .paths import _bilinear_gradient
from .direct import solve_scaled
from .problem import Problem
from .solvers import _log_gap

RULES = ("residual", "agreement")
LEVEL_SOLVERS = ("rbgs", "direct")
DIRECT_POLISH = 1000         # Gauss-Seidel sweeps at most after a direct solve above tol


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


def pyramid(blocked, goals, robot, levels: int, kernel: int = 9) -> list:
    """(factor, Problem) for each level: level k merges 2^k x 2^k cells; the goal
    cells and the robot's cell stay free on every level."""
    out = []
    for k in range(levels):
        f = 2 ** k
        b = blocked if f == 1 else coarsen(blocked, f, keep_free=list(goals) + [tuple(robot)])
        out.append((f, Problem.build(b, sorted({(x // f, y // f) for x, y in goals}), kernel=kernel)))
    return out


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
    _log: tuple = (-1, None)        # (version, log V) cached between changes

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
        with np.errstate(divide="ignore"):
            patch = np.log(m) + lev * (LEVEL_BITS * LN2)
        oy, ox = cy + 1 - lo_i, cx + 1 - lo_j    # the cell in the patch
        g = _bilinear_gradient(patch, ox, oy)
        if g is None or not (g[0] or g[1]):
            k = _best_step_local(patch, p.moves_p[cy + 1, cx + 1], oy, ox)
            if k < 0:
                return None
            g = (float(DJ[k]), float(DI[k]))
        n = math.hypot(*g)
        return g[0] / n, g[1] / n


def _best_step_local(log_v, bits, y, x):
    """``paths._best_step`` on a patch, with the cell's move bits given."""
    here, best, best_k = log_v[y, x], 0.0, -1
    for k in range(8):
        if (bits >> k) & 1:
            slope = (log_v[y + DI[k], x + DJ[k]] - here) / STEP[k]
            if slope > best:
                best, best_k = slope, k
    return best_k


def angle(a, b) -> float:
    """Degrees between two unit vectors."""
    return math.degrees(math.acos(max(-1.0, min(1.0, a[0] * b[0] + a[1] * b[1]))))


def _goal_list(goal):
    """One (x, y) cell or a list of them."""
    goal = list(goal)
    if len(goal) == 2 and all(np.isscalar(v) for v in goal):
        return [(int(goal[0]), int(goal[1]))]
    return [(int(x), int(y)) for x, y in goal]


class AnytimePlanner:
    def __init__(self, blocked, goal, robot, levels: int = 3, tol: float = 1e-6,
                 rule: str = "residual", agree_degrees: float = 10.0, estimate: str = "corridor",
                 seed: bool = False, solver: str = "rbgs", warm: bool = True, kernel: int = 9):
        if rule not in RULES:
            raise ValueError(f"unknown switching rule {rule!r}: choose {', '.join(RULES)}")
        if solver not in LEVEL_SOLVERS:
            raise ValueError(f"solver {solver!r} cannot drive the levels: choose "
                             f"{', '.join(LEVEL_SOLVERS)}")
        if estimate not in ESTIMATES:
            raise ValueError(f"unknown estimate {estimate!r}: choose {', '.join(ESTIMATES)}")
        if levels < 1:
            raise ValueError(f"levels {levels}: at least 1")
        self.tol, self.rule, self.agree = tol, rule, agree_degrees
        self.estimate, self.seed, self.solver, self.warm = estimate, seed, solver, warm
        self.kernel = kernel
        self.kb = backend("numba")
        self.robot = tuple(robot)
        self.levels = []
        self.reset(np.asarray(blocked, dtype=bool), goal, levels)

    # -- the map -------------------------------------------------------------------

    def reset(self, blocked, goal, levels=None, warm_from=None):
        """Rebuild every level for a new map or goal; control drops to the coarsest.
        ``warm_from``: the old levels, whose fields start the new ones."""
        self.blocked, self.goals = blocked, _goal_list(goal)
        n = levels or len(self.levels)
        old = warm_from or []
        self.levels = []
        for k in range(n):
            f = 2 ** k
            b = blocked if f == 1 else coarsen(blocked, f, keep_free=self.goals + [self.robot])
            p = Problem.build(b, sorted({(x // f, y // f) for x, y in self.goals}), kernel=self.kernel)
            # a direct level not yet solved has no field to start from
            prev = old[k].log_v() if k < len(old) and old[k].problem.shape == p.shape \
                and old[k].field is not None else None
            self.levels.append(Level(f, p, self._start_field(p, prev, direct_fine=k < n - 1)))
        self.control = n - 1

    def _start_field(self, p, prev, direct_fine):
        """The previous field where still reachable (the estimate on newly reachable
        cells), else the estimate.  Direct solves of the finer levels start from the
        coarser solution instead (set in ``step``): no estimate is computed for them."""
        if prev is None and self.solver == "direct" and direct_fine:
            return None
        if prev is None:
            log_v = ESTIMATES[self.estimate](p)
        else:
            hole = p.reach & ~np.isfinite(prev)
            log_v = np.where(hole, ESTIMATES[self.estimate](p), prev) if hole.any() else prev
        log_v = np.where(p.reach, log_v, -np.inf)
        log_v[p.goal] = 0.0
        return ExtField.from_log(log_v)

    def update_map(self, blocked=None, goal=None):
        """New obstacles or a new goal: every level restarts, and control drops to the
        coarsest level.  With ``warm`` and the same goal cells, from the old fields; a
        new goal starts from the estimate, as a new planner would (the field of the old
        goal is a far worse start: measured on 512 x 512 windows, Gauss-Seidel took 2 to
        over 10 times the sweeps of a cold start, and the direct solve of a maze failed
        from it)."""
        goals = self.goals if goal is None else _goal_list(goal)
        same = sorted(set(goals)) == sorted(set(self.goals))
        self.reset(self.blocked if blocked is None else np.asarray(blocked, dtype=bool),
                   goals, warm_from=self.levels if self.warm and same else None)

    @property
    def goal(self):
        return self.goals[0]

    @property
    def converged(self) -> bool:
        return self.levels[0].converged

    # -- iterating -----------------------------------------------------------------

    def step(self, sweeps: int = 1):
        """rbgs: ``sweeps`` sweeps of every unconverged level, coarse ones first.
        direct: solve the coarsest unsolved level (``sweeps`` of them)."""
        for _ in range(sweeps):
            if self.solver == "direct":
                self._direct_step()
                continue
            for k in range(len(self.levels) - 1, -1, -1):
                lev = self.levels[k]
                if lev.converged:
                    continue
                t0 = time.perf_counter()
                p = lev.problem
                we, wd = p.weights
                gap = self.kb.sweep(lev.field.m, lev.field.lev, p.links_p, we, wd, 1.0, 0, 0)
                lev.sweeps += 1
                lev.changed()
                r = _log_gap(gap)
                if r < self.tol:
                    r = _log_gap(self.kb.residual(lev.field.m, lev.field.lev, p.links_p, we, wd))
                lev.residual = r
                if r < self.tol or not p.links_p.any():
                    lev.converged = True
                    if self.seed:
                        self._seed_finer(k)
                lev.seconds += time.perf_counter() - t0

    def _direct_step(self):
        todo = [k for k, lev in enumerate(self.levels) if not lev.converged]
        if not todo:
            return
        k = todo[-1]
        lev = self.levels[k]
        t0 = time.perf_counter()
        p = lev.problem
        estimate = None
        if lev.field is None:                   # start from the coarser solution
            coarse = self.levels[k + 1]
            phi = refine(coarse.log_v(), coarse.factor // lev.factor, p.shape)
            bad = p.reach & ~np.isfinite(phi)
            if bad.any():
                estimate = ESTIMATES[self.estimate](p)
                phi = np.where(bad, estimate, phi)
        else:
            phi = lev.field.to_log()
        fld, log_v, rounds, r = self._lu(p, phi)
        if not r < self.tol:
            # The start was no fair estimate: a coarse level whose topology differs
            # from this one's (a maze's one-cell corridors merge or close when 2x2
            # cells merge), or the field of the previous goal, can be off by
            # thousands in log V; the scaled system then overflows or is singular.
            # Solve again from the estimate, as the single-level direct solver does.
            if estimate is None:
                estimate = ESTIMATES[self.estimate](p)
            fld2, log_v2, rounds2, r2 = self._lu(p, np.where(p.reach, estimate, -np.inf))
            rounds += rounds2
            if log_v is None or r2 <= r:
                fld, log_v, r = fld2, log_v2, r2
        if log_v is None:                       # no usable solve: relax from the estimate
            log_v = np.where(p.reach, estimate, -np.inf)
            log_v[p.goal] = 0.0
            fld = ExtField.from_log(log_v)
        lev.field = fld
        lev.changed()
        lev._log = (lev.version, log_v)
        we, wd = p.weights
        polish = 0
        while not r < self.tol and polish < DIRECT_POLISH:   # Gauss-Seidel polish, as solve_direct
            gap = self.kb.sweep(lev.field.m, lev.field.lev, p.links_p, we, wd, 1.0, 0, 0)
            polish += 1
            r = _log_gap(gap)
            if r < self.tol:
                r = _log_gap(self.kb.residual(lev.field.m, lev.field.lev, p.links_p, we, wd))
        if polish:
            lev.changed()
        lev.residual = r
        # unconverged after the polish (never seen): the next step solves again from here
        lev.converged = r < self.tol or not p.links_p.any()
        lev.sweeps += rounds + polish             # direct: LU solves (+ polish sweeps)
        lev.seconds += time.perf_counter() - t0

    def _lu(self, p, phi):
        """(field, log V, LU solves, residual) of the scaled direct solve from ``phi``;
        field and log V are None where the factorisation failed."""
        try:
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                log_v, rounds = solve_scaled(p, phi)
        except RuntimeError:                    # SuperLU: "Factor is exactly singular"
            return None, None, 1, math.inf
        f = ExtField.from_log(log_v)
        if not p.links_p.any():
            return f, log_v, rounds, 0.0
        we, wd = p.weights
        return f, log_v, rounds, _log_gap(self.kb.residual(f.m, f.lev, p.links_p, we, wd))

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
            fine.changed()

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
