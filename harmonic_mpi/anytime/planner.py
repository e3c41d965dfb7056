"""``AnytimePlanner``: the levels iterate together, and a trajectory vector is always
available from the finest level that can be trusted (see the package's docstring)."""
from __future__ import annotations

import math
import time
from importlib import import_module

import numpy as np

from ..convergence import StopRule, true_residual
from ..estimate import ESTIMATES
from ..field import ExtField
from ..kernels import backend
from ..problem import Problem
from ..solver_limits import DIRECT_POLISH, LEVEL_DIRECT_BELOW, LEVEL_RESTART_CYCLES
from .level import Focus, Level
from .pyramid import pyramid, refine
from .switching import RULES, switch_level

LEVEL_SOLVERS = ("multigrid", "rbgs", "direct")
EXACT = ("multigrid", "direct")   # one level at a time, coarsest first


def _goal_list(goal):
    """One (x, y) cell or a list of them."""
    goal = list(goal)
    if len(goal) == 2 and all(np.isscalar(v) for v in goal):
        return [(int(goal[0]), int(goal[1]))]
    return [(int(x), int(y)) for x, y in goal]


class AnytimePlanner:
    def __init__(self, blocked, goal, robot, levels: int = 3, tol: float = 1e-6,
                 rule: str = "residual", agree_degrees: float = 10.0, estimate: str = "corridor",
                 seed: bool = False, solver: str = "multigrid", warm: bool = True, kernel: int = 9,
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
        if solver in EXACT or focus:
            import_module("..direct", __package__)     # scipy: imported before any timing
        if solver == "multigrid":
            import_module("..multigrid", __package__)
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
            if self.solver in EXACT and k < n - 1:
                # kept as log V until solved: no field conversions on the big levels
                self.levels.append(Level(f, p, None, start=start))
            else:
                self.levels.append(Level(f, p, None if start is None else ExtField.from_log(start),
                                         start=start if self.solver in EXACT else None))
        self.control = n - 1
        self.focus = None
        self.steered_by_focus = False

    def _start_log(self, p, prev, direct_fine):
        """log V to start from: the previous field where still reachable (the estimate
        on newly reachable cells), else the estimate.  Direct solves of the finer
        levels start from the coarser solution instead (set in ``step``): None, and
        no estimate is computed for them."""
        if prev is None and self.solver in EXACT and direct_fine:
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

    def known_log(self, k: int = 0):
        """log V of level k as far as it is known: its field or start, else the nearest
        coarser level's refined onto it (a level that waits for the coarser ones to be
        solved first), else None."""
        log_v = self.levels[k].known_log()
        if log_v is not None or k + 1 >= len(self.levels):
            return log_v
        coarse = self.known_log(k + 1)
        if coarse is None:
            return None
        p = self.levels[k].problem
        ratio = self.levels[k + 1].factor // self.levels[k].factor
        return np.where(p.reach, refine(coarse, ratio, p.shape), -np.inf)

    @property
    def goal(self):
        return self.goals[0]

    @property
    def converged(self) -> bool:
        return self.levels[0].converged

    # -- iterating -----------------------------------------------------------------

    def step(self, sweeps: int = 1):
        """rbgs: ``sweeps`` sweeps of every unconverged level, coarse ones first.
        multigrid, direct: solve the coarsest unsolved level (``sweeps`` of them)."""
        for _ in range(sweeps):
            if self.solver == "direct":
                self._direct_step()
                continue
            if self.solver == "multigrid":
                self._multigrid_step()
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
                stop = self._stop_rule(lev)
                done = stop.check(gap)
                lev.residual = stop.residual
                if done or not p.links_p.any():
                    lev.converged = True
                    if self.seed:
                        self._seed_finer(k)
                lev.seconds += time.perf_counter() - t0

    def _multigrid_step(self):
        """One multigrid cycle of the coarsest unconverged level.  A level starts from
        the previous field (warm), else from the coarser solution refined (the estimate
        where that has no value); a level that has not converged in LEVEL_RESTART_CYCLES starts
        again from the estimate, and after that is solved directly."""
        k = self._coarsest_unconverged()
        if k is None:
            return
        lev = self.levels[k]
        p = lev.problem
        if lev.mg is None and np.count_nonzero(p.links_p) <= LEVEL_DIRECT_BELOW:
            self._direct_step()              # a small level is its own coarsest level
            return
        t0 = time.perf_counter()
        if lev.mg is None:                   # its own step: a request may come between
            self._mg_start(k, from_estimate=False)
            lev.seconds += time.perf_counter() - t0
            return
        gap = lev.mg.step(lev.field)
        lev.sweeps += 1
        lev.cycles += 1
        lev.changed()
        stop = self._stop_rule(lev)
        done = stop.check(gap)
        lev.residual = stop.residual
        lev.converged = done or not p.links_p.any()
        if not lev.converged and lev.cycles >= LEVEL_RESTART_CYCLES:
            if not lev.restarted:
                self._mg_start(k, from_estimate=True)
            else:                               # the last resort: the direct solve
                lev.start, lev.mg = lev.log_v(), None
                self._direct_step()
        lev.seconds += time.perf_counter() - t0

    def _mg_start(self, k, from_estimate):
        from ..multigrid import Multigrid
        lev = self.levels[k]
        p = lev.problem
        if from_estimate:
            phi = ESTIMATES[self.estimate](p)
        elif lev.start is not None or lev.field is None:
            phi = self.start_of(k)
        else:
            phi = lev.field.to_log()
        phi = np.where(p.reach, phi, -np.inf)
        phi[p.goal] = 0.0
        lev.field, lev.start = ExtField.from_log(phi), None
        lev.mg = Multigrid(p, self.kb)
        lev.mg.set_order(lev.field)
        lev.cycles, lev.restarted = 0, lev.restarted or from_estimate
        lev.changed()

    def _from_coarser(self, k):
        """(log V, estimate or None): level k+1's solution refined onto level k, the
        estimate (computed only then) where that has no value."""
        lev, coarse = self.levels[k], self.levels[k + 1]
        p = lev.problem
        phi = refine(coarse.log_v(), coarse.factor // lev.factor, p.shape)
        bad = p.reach & ~np.isfinite(phi)
        if not bad.any():
            return phi, None
        estimate = ESTIMATES[self.estimate](p)
        return np.where(bad, estimate, phi), estimate

    def start_of(self, k: int):
        """The log V that level k, not yet solved, starts from when another solver
        relaxes it (the MPI service's slaves): its start (a warm restart), else the
        coarser solution refined, with the estimate where that has no value; goal
        cells 0 and unreachable ones -inf, as every start."""
        lev = self.levels[k]
        p = lev.problem
        phi = lev.start if lev.start is not None else self._from_coarser(k)[0]
        phi = np.where(p.reach, phi, -np.inf)
        phi[p.goal] = 0.0
        return phi

    def _coarsest_unconverged(self):
        todo = [k for k, lev in enumerate(self.levels) if not lev.converged]
        return todo[-1] if todo else None

    def solve_coarsest(self):
        """Solve the coarsest unconverged level directly, whatever the level solver
        (the MPI service's rank 0 keeps the small coarse levels so)."""
        self._direct_step()

    def _direct_step(self):
        k = self._coarsest_unconverged()
        if k is None:
            return
        lev = self.levels[k]
        t0 = time.perf_counter()
        p = lev.problem
        estimate = None
        if lev.start is not None:               # warm: the previous field
            phi = lev.start
        elif lev.field is None:                 # start from the coarser solution
            phi, estimate = self._from_coarser(k)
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
        stop = self._stop_rule(lev)
        while not r < self.tol and polish < DIRECT_POLISH:   # Gauss-Seidel polish, as solve_direct
            gap = self.kb.sweep(lev.field.m, lev.field.lev, p.links_p, we, wd, 1.0, 0, 0)
            polish += 1
            stop.check(gap)
            r = stop.residual
        if polish:
            lev.changed()
        lev.residual = r
        # unconverged after the polish (never seen): the next step solves again from here
        lev.converged = r < self.tol or not p.links_p.any()
        lev.sweeps += rounds + polish   # LU solves or cycles (+ polish sweeps)
        lev.seconds += time.perf_counter() - t0

    def _stop_rule(self, lev):
        """The stop rule on a level's field (read when asked: a direct solve replaces it)."""
        return StopRule(self.tol, lambda: true_residual(self.kb, lev.field, lev.problem))

    def _lu(self, p, phi, fixed=None):
        """(field, log V, LU solves, residual) of the scaled direct solve from ``phi``;
        field and log V are None where the factorisation failed."""
        from ..direct import solve_scaled       # scipy: only for direct solves
        try:
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                log_v, rounds = solve_scaled(p, phi, fixed=fixed)
        except RuntimeError:                    # SuperLU: "Factor is exactly singular"
            return None, None, 1, math.inf
        f = ExtField.from_log(log_v)
        if not p.links_p.any():
            return f, log_v, rounds, 0.0
        return f, log_v, rounds, true_residual(self.kb, f, p)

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
