"""Map-change scenarios for the anytime planner and their replay: what
``scripts/bench_anytime.py`` measures and the tests check.

A scenario (``make_scenario``) is a list of states, each a map, goal and robot cell
with the converged field it ends at: the initial map, obstacles appearing on the path
ahead of the moving robot, the goal moving.  ``replay`` runs one ``AnytimePlanner``
through them and records, per change, when its trajectory vector first agreed with
the converged field's and when the finest level converged.  ``gauss_seidel_agreement``
and ``direct_from`` measure one initial estimate.  Times are wall-clock; the caps in
seconds are the benchmark's, the caps in steps or sweeps bound a test.
"""
from __future__ import annotations

import math
import statistics
import time

import numpy as np

from .anytime import AnytimePlanner, Level, angle
from .convergence import true_residual
from .field import log_of
from .direct import solve_scaled
from .field import ExtField
from .kernels import backend
from .kernels.layout import DI, DJ, STEP
from .paths import plan
from .problem import Problem, components
from .solvers import initial_field, solve

TOL = 1e-6
LEVELS = 3
AGREE_DEGREES = 10.0
CORRECT_TARGET_S = 0.020           # a correct vector this soon after a change (512 windows)
CONVERGED_TARGET_S = 0.250         # the finest level converged this soon
GOAL_MOVE_DISTANCE = 100.0         # new goal from the old one
GOAL_ROBOT_DISTANCE = 40.0         # new goal from the robot
OBSTACLE_SIDE = 7
ROBOT_ADVANCE = 10                 # cells along the path before an obstacle appears
OBSTACLE_FRACTIONS = (1 / 3, 0.30, 0.37, 0.27, 0.40, 0.23, 0.45, 0.20, 0.50)
CHECK_EVERY = 4                    # sweeps between path-vector checks


def largest_component(blocked: np.ndarray) -> np.ndarray:
    return max(components(~blocked), key=lambda c: int(c.sum()))     # the first of the largest


def pick_pair(blocked: np.ndarray, min_distance: float, seed: int, tries: int = 10_000):
    """(start, goal, component): two cells (x, y) of the largest free component at
    least ``min_distance`` apart (Euclidean), drawn with default_rng(seed)."""
    comp = largest_component(blocked)
    ys, xs = np.nonzero(comp)
    rng = np.random.default_rng(seed)
    for _ in range(tries):
        i, j = rng.integers(len(xs), size=2)
        if math.hypot(xs[i] - xs[j], ys[i] - ys[j]) >= min_distance:
            return (int(xs[i]), int(ys[i])), (int(xs[j]), int(ys[j])), comp
    raise ValueError(f"no two cells {min_distance:g} apart in the largest component")


def path_vectors(field, problem, xs, ys) -> np.ndarray:
    """``anytime.Level.vector`` (factor 1) at many cells at once: an (n, 2) array of
    unit vectors, NaN where there is none (goal, unreachable, no better neighbour)."""
    xs, ys = np.asarray(xs, dtype=np.int64), np.asarray(ys, dtype=np.int64)
    i, j = ys + 1, xs + 1                                  # padded indices

    def lg(a, b):
        return log_of(field.m[a, b], field.lev[a, b])

    q00, q01, q10, q11 = lg(i, j), lg(i, j + 1), lg(i + 1, j), lg(i + 1, j + 1)
    with np.errstate(invalid="ignore"):
        gx, gy = q01 - q00, q10 - q00                      # the bilinear gradient at the corner
    ok = np.isfinite(q00) & np.isfinite(q01) & np.isfinite(q10) & np.isfinite(q11) \
        & ((gx != 0) | (gy != 0))
    out = np.full((len(xs), 2), np.nan)
    out[ok, 0], out[ok, 1] = gx[ok], gy[ok]
    rest = np.nonzero(~ok)[0]
    if len(rest):                                          # the steepest legal step instead
        bits = problem.moves_p[i[rest], j[rest]]
        best = np.zeros(len(rest))
        best_k = np.full(len(rest), -1)
        for k in range(8):
            on = ((bits >> k) & 1).astype(bool)
            with np.errstate(invalid="ignore"):
                slope = (lg(i[rest] + DI[k], j[rest] + DJ[k]) - q00[rest]) / STEP[k]
            better = on & (slope > best)
            best[better], best_k[better] = slope[better], k
        has = best_k >= 0
        out[rest[has], 0] = DJ[best_k[has]]
        out[rest[has], 1] = DI[best_k[has]]
    out /= np.hypot(out[:, 0], out[:, 1])[:, None]
    none = ~problem.reach[ys, xs] | problem.goal[ys, xs]
    out[none] = np.nan
    return out


def angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Degrees between rows of two arrays of unit vectors (NaN where either is none)."""
    with np.errstate(invalid="ignore"):
        return np.degrees(np.arccos(np.clip((a * b).sum(axis=1), -1.0, 1.0)))


def field_vector(problem, log_v, cell):
    """The trajectory vector of a whole log V field at ``cell``, as a level gives it."""
    return Level(1, problem, ExtField.from_log(log_v)).vector(*cell)


def agrees(v, ref) -> bool:
    return v is not None and ref is not None and angle(v, ref) <= AGREE_DEGREES


def reference(blocked, goal):
    """The converged field of a state: the single-level direct solver."""
    p = Problem.build(blocked, [goal])
    return p, solve(p, "direct", tol=TOL).log_v


def place_obstacle(blocked, goal, robot, centres, side):
    """A side x side block centred on the first of ``centres`` (x, y) that covers
    neither robot nor goal (nor touches them) and leaves the robot connected to the
    goal; (new blocked, centre, index in centres) or None."""
    r, h, w = side // 2, blocked.shape[0], blocked.shape[1]
    for n, (cx, cy) in enumerate(centres):
        if max(abs(cx - robot[0]), abs(cy - robot[1])) <= r + 1 \
                or max(abs(cx - goal[0]), abs(cy - goal[1])) <= r + 1:
            continue
        b = blocked.copy()
        b[max(cy - r, 0):min(cy + r + 1, h), max(cx - r, 0):min(cx + r + 1, w)] = True
        if Problem.build(b, [goal]).reach[robot[1], robot[0]]:
            return b, (int(cx), int(cy)), n
    return None


def make_scenario(blocked, robot, goal, n_obstacles, n_goals, seed=5, side=OBSTACLE_SIDE,
                  goal_distance=GOAL_MOVE_DISTANCE, robot_distance=GOAL_ROBOT_DISTANCE):
    """The states to replay, each with the converged field it ends at: the initial map,
    then ``n_obstacles`` obstacles (the robot moves ROBOT_ADVANCE cells along the path
    of the previous converged field, then a side x side block appears on that path a
    third of the way on), then ``n_goals`` goal moves (another cell of the robot's
    component, far from the old goal and from the robot)."""
    rng = np.random.default_rng(seed)
    p, lv = reference(blocked, goal)
    states = [{"kind": "initial", "blocked": blocked, "goal": goal, "robot": robot,
               "problem": p, "log_v": lv, "detail": {}}]
    notes = []
    for n in range(n_obstacles):
        cur = states[-1]
        path = plan(cur["problem"], cur["log_v"], cur["robot"]).path
        adv = min(ROBOT_ADVANCE, max(len(path) - 2, 0))
        rob, ahead = tuple(path[adv]), path[adv:]
        centres = [ahead[int(round(f * (len(ahead) - 1)))] for f in OBSTACLE_FRACTIONS]
        placed = place_obstacle(cur["blocked"], cur["goal"], rob, centres, side) \
            if len(ahead) > 2 * side else None
        if placed is None:
            notes.append(f"obstacle {n + 1}: no place on the path (length {len(path)}) "
                         "that keeps the robot connected; skipped")
            continue
        b, centre, which = placed
        frac = OBSTACLE_FRACTIONS[which]
        p, lv = reference(b, cur["goal"])
        states.append({"kind": "obstacle", "blocked": b, "goal": cur["goal"], "robot": rob,
                       "problem": p, "log_v": lv,
                       "detail": {"centre": list(centre), "side": side, "fraction_of_path": frac,
                                  "path_cells_before": len(path), "robot_moved_cells": adv}})
    for n in range(n_goals):
        cur = states[-1]
        ys, xs = np.nonzero(cur["problem"].reach)
        gx, gy = cur["goal"]
        rx, ry = cur["robot"]
        ok = (np.hypot(xs - gx, ys - gy) >= goal_distance) & (np.hypot(xs - rx, ys - ry) >= robot_distance)
        if not ok.any():
            notes.append(f"goal move {n + 1}: no cell {goal_distance:g} from the goal and "
                         f"{robot_distance:g} from the robot; skipped")
            continue
        k = int(rng.choice(np.nonzero(ok)[0]))
        g = (int(xs[k]), int(ys[k]))
        p, lv = reference(cur["blocked"], g)
        states.append({"kind": "goal", "blocked": cur["blocked"], "goal": g, "robot": cur["robot"],
                       "problem": p, "log_v": lv, "detail": {"old_goal": [gx, gy]}})
    return states, notes


def run_event(planner, robot, t0, cap_s, hook=None, max_steps=None) -> dict:
    """From ``t0`` (just before the change): one vector query, then step and query
    until the finest level converges, ``cap_s`` seconds pass (None: no wall cap) or
    ``max_steps`` steps ran (None: no step cap).  ``finest_converged_s``: when
    the query after the step that converged the finest level returned (its vector is
    the reference, so the first correct vector comes no later); ``..._step_s``: when
    that step returned.  ``hook(planner, t)`` may look at the planner after a query;
    the time it takes is not counted."""
    reset_s = time.perf_counter() - t0
    queries = []
    k, v = planner.vector()
    queries.append((time.perf_counter() - t0, k, v))
    steps, conv_s, conv_step_s = 0, None, None
    while not planner.converged and (cap_s is None or time.perf_counter() - t0 < cap_s) \
            and (max_steps is None or steps < max_steps):
        planner.step()
        steps += 1
        if planner.converged:
            conv_step_s = time.perf_counter() - t0
        k, v = planner.vector()
        queries.append((time.perf_counter() - t0, k, v))
        if planner.converged:
            conv_s = queries[-1][0]
        if hook is not None:
            h0 = time.perf_counter()
            hook(planner, queries[-1][0])
            t0 += time.perf_counter() - h0
    return {"reset_s": reset_s, "queries": queries, "steps": steps, "finest_converged_s": conv_s,
            "finest_converged_step_s": conv_step_s}


def score_event(run: dict, ref, planner) -> dict:
    """First / lasting agreement of the queried vectors with ``ref``."""
    q = run["queries"]
    ok = [agrees(v, ref) for _, _, v in q]
    first = next((i for i, a in enumerate(ok) if a), None)
    last_bad = max((i for i, a in enumerate(ok) if not a), default=-1)
    stays = last_bad + 1 if last_bad + 1 < len(q) else None
    timeline, prev = [], None
    for (t, k, v), a in zip(q, ok):                       # only where level or agreement changes
        if (k, a) != prev:
            timeline.append([t, k, a])
            prev = (k, a)
    n = len(planner.levels)
    return {"first_correct_s": q[first][0] if first is not None else None,
            "first_correct_level": q[first][1] if first is not None else None,
            "first_correct_query": first,
            "stays_correct_s": q[stays][0] if stays is not None else None,
            "stays_correct_level": q[stays][1] if stays is not None else None,
            "queries": len(q), "last_query_s": q[-1][0],
            "levels_in_range": all(0 <= k < n for _, k, _ in q),
            "timeline": timeline}


def replay(states, solver, cap_s, levels=LEVELS, hook=None, window="", max_steps=None) -> list:
    """Replay ``states`` (``make_scenario``) on one AnytimePlanner; one record each.
    Each event runs until the finest level converges or a cap (``run_event``)."""
    records, planner = [], None
    for n, st in enumerate(states):
        robot = tuple(st["robot"])
        if planner is None:
            t0 = time.perf_counter()
            planner = AnytimePlanner(st["blocked"], st["goal"], robot, levels=levels, tol=TOL,
                                     solver=solver)
        else:
            planner.vector(robot=robot)                   # the robot has moved (not timed)
            t0 = time.perf_counter()
            planner.update_map(blocked=st["blocked"], goal=st["goal"])
        ev = {"event": n, "kind": st["kind"], "solver": solver, "window": window,
              "robot": list(robot), "goal": list(st["goal"]), "detail": st["detail"]}
        run = run_event(planner, robot, t0, cap_s,
                        None if hook is None else (lambda ap, t: hook(ap, t, ev)), max_steps)
        direct_ref = field_vector(st["problem"], st["log_v"], robot)
        if planner.converged:
            ref, source = planner.levels[0].vector(*robot), "planner finest level (converged)"
        else:
            ref, source = direct_ref, "single-level direct solve (the planner was capped)"
        ev.update(score_event(run, ref, planner))
        fin = planner.levels[0].vector(*robot)
        ev.update({"reset_s": run["reset_s"], "steps": run["steps"],
                   "finest_converged_s": run["finest_converged_s"],
                   "finest_converged_step_s": run["finest_converged_step_s"],
                   "converged": bool(planner.converged), "capped": not planner.converged,
                   "cap_s": cap_s, "reference": source,
                   "finest_vs_direct_solve_degrees":
                       angle(fin, direct_ref) if fin is not None and direct_ref is not None else None,
                   "levels": [{"factor": lev.factor, "shape": list(lev.problem.shape),
                               "sweeps": lev.sweeps, "seconds": lev.seconds,
                               "converged": bool(lev.converged), "residual": lev.residual}
                              for lev in planner.levels]})
        records.append(ev)
    return records


def _stat(values, fn):
    vals = [v for v in values if v is not None]
    return fn(vals) if vals and len(vals) == len(values) else None


def summarise_events(records) -> dict:
    """Max and median over the changes (not the initial build) and the targets."""
    ch = [r for r in records if r["kind"] != "initial"]
    fc = [r["first_correct_s"] for r in ch]
    conv = [r["finest_converged_s"] for r in ch]
    init = next((r for r in records if r["kind"] == "initial"), None)
    out = {"changes": len(ch), "capped": sum(r["capped"] for r in ch),
           "first_correct_max_s": _stat(fc, max), "first_correct_median_s": _stat(fc, statistics.median),
           "finest_converged_max_s": _stat(conv, max),
           "finest_converged_median_s": _stat(conv, statistics.median),
           "stays_correct_max_s": _stat([r["stays_correct_s"] for r in ch], max),
           "reset_max_s": max((r["reset_s"] for r in ch), default=None),
           "initial": None if init is None else {k: init[k] for k in (
               "first_correct_s", "stays_correct_s", "finest_converged_s", "reset_s", "capped")}}
    out["first_correct_pass"] = bool(ch) and out["first_correct_max_s"] is not None \
        and out["first_correct_max_s"] <= CORRECT_TARGET_S
    out["finest_converged_pass"] = bool(ch) and out["finest_converged_max_s"] is not None \
        and out["finest_converged_max_s"] <= CONVERGED_TARGET_S
    return out


def gauss_seidel_agreement(blocked, goal, start, initial, ref_vecs, xs, ys, sweep_cap, time_cap):
    """Single-level four-colour Gauss-Seidel from ``initial`` (log V) with the planner's
    own step (``AnytimePlanner(levels=1).step``: tol on the log residual, a true
    residual pass to confirm), checking the vectors on the path every CHECK_EVERY
    sweeps.  The checks are not timed.  ``time_cap``: seconds of sweeps at most (None:
    only ``sweep_cap`` bounds it)."""
    ap = AnytimePlanner(blocked, goal, start, levels=1, tol=TOL, estimate="flat", solver="rbgs")
    lev = ap.levels[0]
    lev.field = initial_field(lev.problem, initial)
    lev.changed()
    checks = []                                           # (sweeps, every path vector agrees)

    def check():
        ang = angles(path_vectors(lev.field, lev.problem, xs, ys), ref_vecs)
        checks.append((lev.sweeps, bool(np.all(ang <= AGREE_DEGREES))))   # NaN never agrees

    check()
    while not lev.converged and lev.sweeps < sweep_cap and (time_cap is None or lev.seconds < time_cap):
        ap.step(min(CHECK_EVERY, sweep_cap - lev.sweeps))
        check()
    capped_by = None if lev.converged else ("sweeps" if lev.sweeps >= sweep_cap else f"time ({time_cap:g} s)")
    first = next((n for n, ok in checks if ok), None)
    bad = [i for i, (_, ok) in enumerate(checks) if not ok]
    for_good = None if not checks[-1][1] else (checks[bad[-1] + 1][0] if bad else 0)
    return {"sweeps_to_converge": lev.sweeps if lev.converged else None,
            "sweeps_run": lev.sweeps, "converged": bool(lev.converged), "capped_by": capped_by,
            "residual": lev.residual, "sweep_seconds": lev.seconds,
            "sweeps_to_agree": first, "sweeps_agreed_for_good": for_good, "checks": len(checks)}


def direct_from(problem, initial) -> dict:
    """The scaled direct solve from ``initial`` (``direct.solve_scaled``), timed."""
    t0 = time.perf_counter()
    try:
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            log_v, rounds = solve_scaled(problem, np.where(problem.reach, initial, -np.inf))
    except RuntimeError as e:
        return {"seconds": time.perf_counter() - t0, "ok": False, "error": str(e)}
    secs = time.perf_counter() - t0
    r = true_residual(backend("numba"), ExtField.from_log(log_v), problem)
    return {"seconds": secs, "ok": bool(r < TOL), "lu_solves": rounds, "residual": r}
