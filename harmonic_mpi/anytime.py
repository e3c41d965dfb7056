"""Anytime planning (single process): fields at several resolutions iterate together,
and a trajectory vector is always available from the finest level that can be
trusted.

Level 0 is the planning grid; level k merges 2^k x 2^k cells, built from level
k-1 so that walls and passages keep their topology (``coarse_level``: a one-cell
wall becomes a cut coupling instead of vanishing).  Every ``step`` gives each
unconverged level one sweep of four-colour Gauss-Seidel, so coarse levels, being small, converge first.  With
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
from numba import njit

from .estimate import ESTIMATES
from .field import ExtField
from .kernels import backend
from .kernels.layout import DI, DJ, LEVEL_BITS, LN2, STEP
from .paths import _bilinear_gradient
from .direct import solve_scaled
from .problem import Problem
from .convergence import log_gap

RULES = ("residual", "agreement")
LEVEL_SOLVERS = ("rbgs", "direct")
DIRECT_POLISH = 1000         # Gauss-Seidel sweeps at most after a direct solve above tol


def refine(log_v_coarse: np.ndarray, factor: int, shape, origin=(0, 0)) -> np.ndarray:
    """A coarse log V over the fine grid (or the ``shape`` window of it whose top-left
    fine cell is ``origin`` = (x0, y0)): bilinear between coarse cell centres where
    all four are finite, else the value of the coarse cell the fine cell lies in."""
    hc, wc = log_v_coarse.shape
    fy_idx = np.arange(shape[0]) + origin[1]
    fx_idx = np.arange(shape[1]) + origin[0]
    ys = (fy_idx + 0.5) / factor - 0.5
    xs = (fx_idx + 0.5) / factor - 0.5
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
    own = q[np.ix_(np.minimum(fy_idx // factor, hc - 1), np.minimum(fx_idx // factor, wc - 1))]
    ok = np.isfinite(a) & np.isfinite(b) & np.isfinite(c) & np.isfinite(d)
    return np.where(ok, bil, own)


@njit(cache=True)
def _coarse_moves(moves_p, free, keep):
    """One factor-2 coarsening that keeps the topology.  Each 2 x 2 block becomes one
    coarse cell holding one connected part of the block's free cells (the part with
    a ``keep`` cell, else the largest; none: blocked).  Two coarse cells are coupled
    where a legal fine step joins their parts, so a one-cell wall, which a share rule
    erases, stays a wall: the coupling across it is cut."""
    h, w = free.shape
    hc, wc = (h + 1) // 2, (w + 1) // 2
    kept = np.zeros((h, w), dtype=np.bool_)
    cfree = np.zeros((hc, wc), dtype=np.bool_)
    label = np.full(4, -1, dtype=np.int64)
    for ci in range(hc):
        for cj in range(wc):
            # the block's cells 0..3 = (0,0) (0,1) (1,0) (1,1); label its components
            label[:] = -1
            n = 0
            for c in range(4):
                i, j = 2 * ci + c // 2, 2 * cj + c % 2
                if i >= h or j >= w or not free[i, j] or label[c] >= 0:
                    continue
                label[c] = n
                changed = True
                while changed:               # grow over the block (4 cells: a few passes)
                    changed = False
                    for a in range(4):
                        if label[a] != n:
                            continue
                        ia, ja = 2 * ci + a // 2, 2 * cj + a % 2
                        for k in range(8):
                            if (moves_p[ia + 1, ja + 1] >> k) & 1:
                                ib, jb = ia + DI[k], ja + DJ[k]
                                if ib // 2 == ci and jb // 2 == cj:
                                    b = (ib - 2 * ci) * 2 + (jb - 2 * cj)
                                    if label[b] < 0:
                                        label[b] = n
                                        changed = True
                n += 1
            if n == 0:
                continue
            best, best_size, best_keep = 0, -1, False
            for comp in range(n):
                size, has_keep = 0, False
                for c in range(4):
                    if label[c] == comp:
                        size += 1
                        i, j = 2 * ci + c // 2, 2 * cj + c % 2
                        has_keep = has_keep or keep[i, j]
                if (has_keep and not best_keep) or (has_keep == best_keep and size > best_size):
                    best, best_size, best_keep = comp, size, has_keep
            cfree[ci, cj] = True
            for c in range(4):
                if label[c] == best:
                    kept[2 * ci + c // 2, 2 * cj + c % 2] = True
    cmoves = np.zeros((hc + 2, wc + 2), dtype=np.uint8)
    for i in range(h):
        for j in range(w):
            if not kept[i, j]:
                continue
            for k in range(8):
                if (moves_p[i + 1, j + 1] >> k) & 1:
                    a, b = i + DI[k], j + DJ[k]
                    if kept[a, b] and (a // 2 != i // 2 or b // 2 != j // 2):
                        di, dj = a // 2 - i // 2, b // 2 - j // 2
                        for kk in range(8):
                            if DI[kk] == di and DJ[kk] == dj:
                                cmoves[i // 2 + 1, j // 2 + 1] |= np.uint8(1 << kk)
    return ~cfree, cmoves


def coarse_level(fine: Problem, goals, keep=(), kernel: int = 9) -> Problem:
    """The next coarser level of ``fine`` (factor 2); ``goals`` are coarse cells and
    the fine cells in ``keep`` (goal, robot) choose their blocks' parts."""
    mask = np.zeros(fine.shape, dtype=bool)
    for x, y in keep:
        mask[y, x] = True
    blocked, moves = _coarse_moves(fine.moves_p, ~fine.blocked, mask)
    for x, y in goals:                          # a goal block with no free part is kept
        blocked[y, x] = False
    return Problem.build(blocked, goals, kernel=kernel, moves_p=moves)


def pyramid(blocked, goals, robot, levels: int, kernel: int = 9) -> list:
    """(factor, Problem) for each level: level k merges 2^k x 2^k cells, built from
    level k-1 by ``coarse_level``, so walls and passages keep their topology."""
    goals = [tuple(g) for g in goals]
    keep = goals + [tuple(robot)]
    p = Problem.build(blocked, goals, kernel=kernel)
    out = [(1, p)]
    for k in range(1, levels):
        f = 2 ** k
        coarse_goals = sorted({(x // f, y // f) for x, y in goals})
        p = coarse_level(p, coarse_goals, [(x // (f // 2), y // (f // 2)) for x, y in keep], kernel)
        out.append((f, p))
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
    start: np.ndarray = None        # log V to start a direct solve from (no field yet)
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
        with np.errstate(divide="ignore"):
            patch = np.log(m) + lev * (LEVEL_BITS * LN2)
        oy, ox = cy + 1 - lo_i, cx + 1 - lo_j    # the cell in the patch
        mv = p.moves_p
        # interpolate only over a square whose four sides are couplings: across a cut
        # coupling (a wall between coarse cells) the values on both sides are finite
        square = mv[cy + 1, cx + 1] & 0b1001 == 0b1001 and mv[cy + 2, cx + 1] & 1 \
            and mv[cy + 1, cx + 2] & 0b1000
        g = _bilinear_gradient(patch, ox, oy) if square else None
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


def angle(a, b) -> float:
    """Degrees between two unit vectors."""
    return math.degrees(math.acos(max(-1.0, min(1.0, a[0] * b[0] + a[1] * b[1]))))


def switch_level(rule: str, converged, vecs, control: int, agree: float = 10.0) -> int:
    """The paper's switching rules: the level that steers next, given the one that
    steers now (``control``; control only climbs towards level 0) and each level's
    converged flag and unit vector at the robot (None: no direction).
    ``residual``: the finest converged level with a direction.  ``agreement``:
    climb while the next finer level's vector is within ``agree`` degrees."""
    if rule == "residual":
        return next((k for k in range(control) if converged[k] and vecs[k] is not None), control)
    k = control
    while k > 0 and vecs[k] is not None and vecs[k - 1] is not None \
            and angle(vecs[k], vecs[k - 1]) <= agree:
        k -= 1
    return k


def _goal_list(goal):
    """One (x, y) cell or a list of them."""
    goal = list(goal)
    if len(goal) == 2 and all(np.isscalar(v) for v in goal):
        return [(int(goal[0]), int(goal[1]))]
    return [(int(x), int(y)) for x, y in goal]


class AnytimePlanner:
    def __init__(self, blocked, goal, robot, levels: int = 3, tol: float = 1e-6,
                 rule: str = "residual", agree_degrees: float = 10.0, estimate: str = "corridor",
                 seed: bool = False, solver: str = "rbgs", warm: bool = True, kernel: int = 9,
                 focus: int = 16):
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
        if focus < 0:
            raise ValueError(f"focus {focus}: a patch radius in cells, 0 for none")
        self.focus_radius = focus
        self.focus = None
        self.kb = backend("numba")
        self.robot = tuple(robot)
        self.levels = []
        self.reset(np.asarray(blocked, dtype=bool), goal, levels)

    # -- the map -------------------------------------------------------------------

    def reset(self, blocked, goal, levels=None, warm_from=None, start_finest=None):
        """Rebuild every level for a new map or goal; control drops to the coarsest.
        ``warm_from``: the old levels, whose fields start the new ones;
        ``start_finest``: a log V to start the finest level from (a slid window's
        carried field)."""
        self.blocked, self.goals = blocked, _goal_list(goal)
        n = levels or len(self.levels)
        old = warm_from or []
        self.levels = []
        for k, (f, p) in enumerate(pyramid(blocked, self.goals, self.robot, n, self.kernel)):
            prev = old[k].known_log() if k < len(old) and old[k].problem.shape == p.shape else None
            if k == 0 and start_finest is not None:
                prev = start_finest
            start = self._start_log(p, prev, direct_fine=k < n - 1)
            if self.solver == "direct" and k < n - 1:
                # kept as log V until solved: no field conversions on the big levels
                self.levels.append(Level(f, p, None, start=start))
            else:
                self.levels.append(Level(f, p, None if start is None else ExtField.from_log(start),
                                         start=start if self.solver == "direct" else None))
        self.control = n - 1
        self.focus = None
        self.steered_by_focus = False

    def _start_log(self, p, prev, direct_fine):
        """log V to start from: the previous field where still reachable (the estimate
        on newly reachable cells), else the estimate.  Direct solves of the finer
        levels start from the coarser solution instead (set in ``step``): None, and
        no estimate is computed for them."""
        if prev is None and self.solver == "direct" and direct_fine:
            return None
        if prev is None:
            log_v = ESTIMATES[self.estimate](p)
        else:
            hole = p.reach & ~np.isfinite(prev)
            log_v = np.where(hole, ESTIMATES[self.estimate](p), prev) if hole.any() else prev
        log_v = np.where(p.reach, log_v, -np.inf)
        log_v[p.goal] = 0.0
        return log_v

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
                r = log_gap(gap)
                if r < self.tol:
                    r = log_gap(self.kb.residual(lev.field.m, lev.field.lev, p.links_p, we, wd))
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
        if lev.start is not None:               # warm: the previous field
            phi = lev.start
        elif lev.field is None:                 # start from the coarser solution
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
        lev.field, lev.start = fld, None
        lev.changed()
        lev._log = (lev.version, log_v)
        we, wd = p.weights
        polish = 0
        while not r < self.tol and polish < DIRECT_POLISH:   # Gauss-Seidel polish, as solve_direct
            gap = self.kb.sweep(lev.field.m, lev.field.lev, p.links_p, we, wd, 1.0, 0, 0)
            polish += 1
            r = log_gap(gap)
            if r < self.tol:
                r = log_gap(self.kb.residual(lev.field.m, lev.field.lev, p.links_p, we, wd))
        if polish:
            lev.changed()
        lev.residual = r
        # unconverged after the polish (never seen): the next step solves again from here
        lev.converged = r < self.tol or not p.links_p.any()
        lev.sweeps += rounds + polish             # direct: LU solves (+ polish sweeps)
        lev.seconds += time.perf_counter() - t0

    def _lu(self, p, phi, fixed=None):
        """(field, log V, LU solves, residual) of the scaled direct solve from ``phi``;
        field and log V are None where the factorisation failed."""
        try:
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                log_v, rounds = solve_scaled(p, phi, fixed=fixed)
        except RuntimeError:                    # SuperLU: "Factor is exactly singular"
            return None, None, 1, math.inf
        f = ExtField.from_log(log_v)
        if not p.links_p.any():
            return f, log_v, rounds, 0.0
        we, wd = p.weights
        return f, log_v, rounds, log_gap(self.kb.residual(f.m, f.lev, p.links_p, we, wd))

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
        self.control = switch_level(self.rule, [lev.converged for lev in self.levels], vecs,
                                    self.control, self.agree)
        self.steered_by_focus = False
        for k in range(self.control, len(self.levels)):      # a usable level, finest first
            if vecs[k] is not None:
                if k > 0 and self.levels[k].converged:
                    v = self._focus_vector(k)
                    if v is not None:
                        self.steered_by_focus = True
                        return k, v
                return k, vecs[k]
        return self.control, None

    # -- the focus patch -------------------------------------------------------------

    def _focus_vector(self, k: int):
        """The vector of a focus patch on level k's field, solved now if there is none
        for this field or the robot has left the patch's central half."""
        if not self.focus_radius:
            return None
        f, lev, (x, y) = self.focus, self.levels[k], self.robot
        r = self.focus_radius
        if f is None or f.source != k or f.version != lev.version \
                or max(abs(x - f.centre[0]), abs(y - f.centre[1])) > r // 2:
            f = self.focus = self._solve_focus(k)
        if f is None:
            return None
        return f.level.vector(x - f.origin[0], y - f.origin[1])

    def _solve_focus(self, k: int):
        t0 = time.perf_counter()
        fine, src, (x, y), r = self.levels[0].problem, self.levels[k], self.robot, self.focus_radius
        h, w = fine.shape
        x0, x1, y0, y1 = max(0, x - r), min(w, x + r + 1), max(0, y - r), min(h, y + r + 1)
        sub = fine.blocked[y0:y1, x0:x1]
        psi = refine(src.log_v(), src.factor, sub.shape, origin=(x0, y0))
        # the ring: the patch's sides that cut the map (at the map's edge, the edge is the wall)
        ring = np.zeros(sub.shape, dtype=bool)
        ring[0, :], ring[-1, :] = y0 > 0, y1 < h
        ring[:, 0] |= x0 > 0
        ring[:, -1] |= x1 < w
        reach = fine.reach[y0:y1, x0:x1]
        goal = fine.goal[y0:y1, x0:x1]
        held = (ring & reach & np.isfinite(psi)) | goal
        if not held.any():
            return None
        # free ring cells without a value are closed: the patch sees nothing beyond them
        blocked = sub | (ring & ~held)
        cells = [(int(c), int(rw)) for rw, c in zip(*np.nonzero(held))]
        p = Problem.build(blocked, cells, kernel=self.kernel, moves_p=None)
        if not p.reach[y - y0, x - x0]:
            return None
        fixed = np.where(goal, 0.0, psi)
        finite = np.isfinite(psi) & reach
        low = psi[finite].min() if finite.any() else 0.0
        phi = np.where(finite, psi, low)
        fld, log_v, _, _ = self._lu(p, phi, fixed)
        if log_v is None:
            return None
        return Focus(k, src.version, (x0, y0), Level(1, p, fld), (x, y),
                     seconds=time.perf_counter() - t0)

