"""Benchmark of the anytime planner (``harmonic_mpi.anytime``): how soon after a map
change the trajectory vector is right, and how soon the finest level has converged.

    python scripts/bench_anytime.py [--quick] --json FILE [--png FILE] [--maps DIR]
                                    [--service-ranks P] [--only service]

Writes one JSON object with these sections:

``machine``    CPU model, cores, caches, library versions, date (as bench_solvers).
``events``     map changes replayed on 256 x 256 and 512 x 512 planning windows with
               ``AnytimePlanner(levels=3)`` and each level solver (``multigrid``, the
               default, ``direct``, ``rbgs``)
               side by side: the planner built from scratch, obstacles appearing on the
               path ahead of the moving robot, the goal moving.  Per event: the time
               from the change (``update_map`` included) to the first trajectory vector
               within 10 degrees of the converged finest field's, to the time after
               which every vector agreed, and to the finest level's convergence; per
               window and solver their max and median over the changes, against the
               targets (0.020 s and 0.250 s).  Per window, ``coarse_agreement``: the
               share of the initial path's cells where each solved coarse level's
               vector lies within 10 degrees of the finest level's.
``targets``    the 512 x 512 windows with the default (multigrid) level solver:
               pass/fail of both targets, the direct and rbgs figures beside them.
``service``    the same events on the 512 x 512 windows replayed against the planner
               service over its socket (``scripts/service_replay.py``), side by side in
               one process and under ``mpiexec -n P harmonic-planner`` (--service-ranks,
               default 3; 0 skips): the first get_command within 10 degrees of the
               converged reply and the first converged reply, client wall time from the
               change request (add_obstacles, or set_goal: a cold restart), per event;
               max and median over the changes and over the goal changes alone, against
               the same targets.  ``--only service`` runs this section alone.
``estimates``  for each initial estimate of log V (``estimate.ESTIMATES``, the factor-2
               coarse level solved and refined, the previous map's converged field)
               on the shared maps: single-level Gauss-Seidel sweeps to convergence,
               sweeps until the trajectory vector agrees with the converged field's
               (10 degrees) at every cell of the final path, seconds, and the direct
               solve from the same estimate.
``seeding``    coarse-to-fine seeding (``seed=True``) against none: sweeps of the
               finest level to convergence and wall time.
``figure4``    which planner state the PNG (``--png``) shows: the levels side by side,
               each level's field, descent path and vector at the robot (the paper's
               Figure 4), drawn by ``harmonic_mpi.render.levels_png``.

A benchmark, not a test: the numbers depend on the machine and on its load.  Times
are wall-clock in one process, numba compiled before timing.  Non-finite floats are
written as null.
"""
from __future__ import annotations

import argparse
import copy
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from benchlib import DEFAULT_MAPS, add_common_args, check_outputs, log, machine_info, write_outputs
from benchlib import warm_up as warm_up_solvers
from harmonic_mpi.scenarios import (  # the scenarios and their replay, as the tests use them
    AGREE_DEGREES, CHECK_EVERY, CONVERGED_TARGET_S, CORRECT_TARGET_S, GOAL_MOVE_DISTANCE,
    GOAL_ROBOT_DISTANCE, LEVELS, OBSTACLE_SIDE, ROBOT_ADVANCE, TOL, direct_from,
    gauss_seidel_agreement, make_scenario, path_vectors, pick_pair, place_obstacle, replay,
    summarise_events)

PROG = "bench_anytime"
OFFICE = Path(__file__).resolve().parents[1] / "harmonic_mpi" / "data" / "office.map"

SOLVERS = ("multigrid", "direct", "rbgs")

# planning windows: (name, map, size, rows, cols); cropped to rows x cols, then padded
# with blocked cells to size x size
WINDOWS = [
    {"name": "den520d-256", "map": "den520d", "size": 256, "rows": 256, "cols": 256},
    {"name": "Berlin_1_256", "map": "Berlin_1_256", "size": 256, "rows": 256, "cols": 256},
    {"name": "AR0603SR", "map": "AR0603SR", "size": 512, "rows": 512, "cols": 512},
    {"name": "brc202d-512", "map": "brc202d", "size": 512, "rows": 481, "cols": 512},
]
QUICK_WINDOWS = ("den520d-256", "AR0603SR")
FIGURE_WINDOW = "den520d-256"
PAIR_DISTANCE = 150.0              # robot to goal at the start, cells (Euclidean)
EVENTS_FULL = {"obstacle": 3, "goal": 2}
EVENTS_QUICK = {"obstacle": 2, "goal": 1}
RBGS_CAP_S = {False: 60.0, True: 20.0}       # wall cap per event, by --quick
DIRECT_CAP_S = 20.0

ESTIMATE_MAPS = ["office", "maze-128-128-1", "room-64-64-8", "random-64-64-20", "den520d",
                 "ost003d", "Berlin_1_256"]
ESTIMATE_MAPS_QUICK = ["office", "room-64-64-8", "random-64-64-20"]
ESTIMATE_PAIR_DISTANCE = 40.0
ESTIMATE_SWEEP_CAP = {False: 60_000, True: 20_000}
ESTIMATE_TIME_CAP_S = {False: 12.0, True: 5.0}   # per Gauss-Seidel run (sweeps only)
PREVIOUS_SIDE = 5

SEED_MAPS = ["office", "den520d", "ost003d"]
SEED_MAPS_QUICK = ["office", "room-64-64-8", "random-64-64-20"]
SEED_CAP_S = {False: 60.0, True: 20.0}


class Parser(argparse.ArgumentParser):
    """Bad arguments: one line on stderr and exit status 1 (argparse's own: usage, 2)."""

    def error(self, message):
        print(f"{PROG}: {message}", file=sys.stderr)
        sys.exit(1)


# ---------------------------------------------------------------------------- maps

def load_blocked(maps_dir: Path, name: str):
    """A shared map's blocked array (``office``: the repository's), or None if missing."""
    from harmonic_mpi.maps import load_map
    path = OFFICE if name == "office" else Path(maps_dir) / f"{name}.map"
    return (load_map(path).blocked, str(path)) if path.exists() else (None, str(path))


def present_maps(maps_dir: Path, names, out: dict):
    """(name, blocked, path) of each map that is there; each missing one goes into
    ``out["maps"]`` as skipped, with the reason."""
    for name in names:
        blocked, path = load_blocked(maps_dir, name)
        if blocked is None:
            out["maps"].append({"map": name, "available": False, "reason": f"{path} missing: skipped"})
            log(f"  {name}: skipped ({path} missing)")
            continue
        yield name, blocked, path


def load_window(maps_dir: Path, spec: dict):
    """The window's blocked array (crop, then pad with blocked cells), or None."""
    b, path = load_blocked(maps_dir, spec["map"])
    if b is None:
        return None, path
    b = b[:spec["rows"], :spec["cols"]]
    n = spec["size"]
    out = np.ones((n, n), dtype=bool)
    out[:b.shape[0], :b.shape[1]] = b[:n, :n]
    return out, path


# ---------------------------------------------------------------------------- vectors

# ---------------------------------------------------------------------------- events

def snapshot(planner):
    """A copy of the planner's levels (fields copied) for drawing later."""
    snap = copy.copy(planner)
    snap.levels = [dataclasses.replace(lev, field=None if lev.field is None else lev.field.copy())
                   for lev in planner.levels]
    return snap


def coarse_agreement(blocked, robot, goal) -> dict:
    """How often a converged coarse level would steer right: at every cell of the
    initial descent path, the angle between each coarse level's vector and the
    finest level's (all levels solved exactly)."""
    from harmonic_mpi.anytime import AnytimePlanner, angle
    from harmonic_mpi.paths import plan
    ap = AnytimePlanner(blocked, goal, robot, levels=LEVELS, solver="direct")
    ap.step(LEVELS)
    fine = ap.levels[0]
    cells = [c for c in plan(fine.problem, fine.log_v(), robot).path if not fine.problem.goal[c[1], c[0]]]
    out = {"path_cells": len(cells), "levels": []}
    for k, lev in enumerate(ap.levels[1:], start=1):
        ang = []
        for x, y in cells:
            v, ref = lev.vector(x, y), fine.vector(x, y)
            ang.append(angle(v, ref) if v is not None and ref is not None else 180.0)
        ang = np.array(ang)
        out["levels"].append({"level": k, "factor": lev.factor,
                              "share": float((ang <= AGREE_DEGREES).mean()) if len(ang) else None,
                              "median_degrees": float(np.median(ang)) if len(ang) else None,
                              "at_robot_degrees": float(ang[0]) if len(ang) else None})
    return out


def warm_up_planner():
    """Compile / load every numba function the planner and this script use."""
    from harmonic_mpi.paths import plan
    from harmonic_mpi.estimate import ESTIMATES
    warm_up_solvers()
    b = np.zeros((40, 40), dtype=bool)
    b[10:30, 20] = True
    states, _ = make_scenario(b, (3, 20), (36, 20), 1, 1, side=3)
    for s in SOLVERS:
        replay(states, s, 10.0)
    plan(states[0]["problem"], states[0]["log_v"], (3, 20))
    for est in ESTIMATES.values():
        est(states[0]["problem"])


def bench_events(maps_dir: Path, quick: bool, figure: dict) -> dict:
    counts = EVENTS_QUICK if quick else EVENTS_FULL
    cap = RBGS_CAP_S[quick]
    windows = [w for w in WINDOWS if w["name"] in QUICK_WINDOWS] if quick else WINDOWS
    out = {"levels": LEVELS, "tol": TOL, "agree_degrees": AGREE_DEGREES,
           "events": {"initial": 1, **counts}, "rbgs_cap_s": cap, "direct_cap_s": DIRECT_CAP_S,
           "targets_s": {"first_correct": CORRECT_TARGET_S, "finest_converged": CONVERGED_TARGET_S},
           "rules": {
               "pair": f"robot and goal: default_rng(3), two cells of the largest 4-connected free "
                       f"component at least {PAIR_DISTANCE:g} cells apart (Euclidean)",
               "obstacle": f"the robot moves {ROBOT_ADVANCE} cells along the descent path of the "
                           f"previous converged field (paths.plan on the single-level direct solve), "
                           f"then a {OBSTACLE_SIDE}x{OBSTACLE_SIDE} block appears centred on that path "
                           "1/3 of the way from the robot (else the nearest fraction that keeps the "
                           "robot connected)",
               "goal": f"the goal moves to a reachable cell >= {GOAL_MOVE_DISTANCE:g} from the old "
                       f"goal and >= {GOAL_ROBOT_DISTANCE:g} from the robot (default_rng(5))",
               "timing": "t = 0 just before AnytimePlanner(...) (initial) or update_map(...); one "
                         "vector() query after it, then step() and vector() alternately until the "
                         "finest level converges or the cap passes; the queries are timed too",
               "reference": "the finest level's vector at the robot once converged (capped: the "
                            "single-level direct solve's); correct = within agree_degrees",
               "summary": "max and median over the changes (obstacle and goal events); the initial "
                          "build is reported beside"},
           "windows": []}
    warm_up_planner()
    for spec in windows:
        blocked, path = load_window(maps_dir, spec)
        entry = {"window": spec["name"], "map": spec["map"], "path": path, "size": spec["size"],
                 "crop": [spec["rows"], spec["cols"]], "targets_apply": spec["size"] == 512}
        if blocked is None:
            entry.update(available=False, reason=f"{path} missing: window skipped")
            log(f"  {spec['name']}: skipped ({path} missing)")
            out["windows"].append(entry)
            continue
        robot, goal, comp = pick_pair(blocked, PAIR_DISTANCE, seed=3)
        states, notes = make_scenario(blocked, robot, goal, counts["obstacle"], counts["goal"])
        entry.update(available=True, component_cells=int(comp.sum()), robot=list(robot),
                     goal=list(goal), notes=notes, results={}, summary={})
        entry["coarse_agreement"] = coarse_agreement(blocked, robot, goal)
        log(f"  {spec['name']:13s} coarse levels within {AGREE_DEGREES:g} deg of the finest along "
            f"the path: " + ", ".join(f"level {a['level']} {a['share']:.2f}"
                                      for a in entry["coarse_agreement"]["levels"]))
        for solver in SOLVERS:
            hook = figure_hook(figure) if solver == "rbgs" and spec["name"] == FIGURE_WINDOW \
                and "planner" not in figure else None
            recs = replay(states, solver, cap if solver == "rbgs" else DIRECT_CAP_S, hook=hook,
                          window=spec["name"])
            entry["results"][solver] = recs
            s = summarise_events(recs)
            entry["summary"][solver] = s
            log(f"  {spec['name']:13s} {solver:6s}: first correct max {fmt(s['first_correct_max_s'])} "
                f"median {fmt(s['first_correct_median_s'])} s, finest converged max "
                f"{fmt(s['finest_converged_max_s'])} median {fmt(s['finest_converged_median_s'])} s"
                + (f" ({s['capped']} capped)" if s["capped"] else ""))
        out["windows"].append(entry)
    return out


def figure_hook(figure: dict):
    """Keep the rbgs planner of the figure window at the first moment its coarse levels
    have converged and its finest has not (else: just after all converged)."""
    def hook(ap, t, ev):
        if "planner" in figure:
            return
        coarse_done = all(lev.converged for lev in ap.levels[1:])
        if (coarse_done and not ap.converged) or ap.converged:
            figure.update(planner=snapshot(ap), robot=tuple(ev["robot"]), t_s=t,
                          event=ev["event"], kind=ev["kind"], window=ev["window"],
                          solver=ev["solver"],
                          moment="coarse levels converged, finest not" if not ap.converged
                          else "just after all levels converged")
    return hook


def figure_from_office(figure: dict) -> None:
    """The figure's planner state from the office map, when its window is missing."""
    blocked, _ = load_blocked(DEFAULT_MAPS, "office")
    robot, goal, _ = pick_pair(blocked, ESTIMATE_PAIR_DISTANCE, seed=3)
    states, _ = make_scenario(blocked, robot, goal, 0, 0)
    replay(states, "rbgs", RBGS_CAP_S[True], hook=figure_hook(figure), window="office")


def event_targets(events: dict) -> dict:
    """The 512 windows, the default (multigrid) level solver: overall pass/fail; the
    others beside."""
    big = [w for w in events["windows"] if w.get("available") and w["size"] == 512]
    out = {"windows": [w["window"] for w in big],
           "missing": [w["window"] for w in events["windows"] if w["size"] == 512 and not w.get("available")],
           "first_correct_limit_s": CORRECT_TARGET_S, "finest_converged_limit_s": CONVERGED_TARGET_S}
    for solver in SOLVERS:
        recs = [r for w in big for r in w["results"][solver]]
        s = summarise_events(recs) if recs else None
        out[solver] = None if s is None else {
            "changes": s["changes"], "capped": s["capped"],
            "first_correct_max_s": s["first_correct_max_s"],
            "first_correct_median_s": s["first_correct_median_s"],
            "finest_converged_max_s": s["finest_converged_max_s"],
            "finest_converged_median_s": s["finest_converged_median_s"],
            "first_correct_pass": s["first_correct_pass"],
            "finest_converged_pass": s["finest_converged_pass"]}
    d = out["multigrid"]
    out["measured"] = bool(big)
    out["pass"] = bool(d and d["first_correct_pass"] and d["finest_converged_pass"] and not out["missing"])
    return out


# ---------------------------------------------------------------------------- service

def bench_service(maps_dir: Path, quick: bool, ranks: int) -> dict:
    """bench_events' states on the 512 windows, against harmonic-planner in one process
    and under mpiexec -n ``ranks``."""
    from service_replay import replay_service
    counts = EVENTS_QUICK if quick else EVENTS_FULL
    out = {"ranks": [1] + ([ranks] if ranks > 1 else []), "events": {"initial": 1, **counts},
           "targets_s": {"first_correct": CORRECT_TARGET_S, "finest_converged": CONVERGED_TARGET_S},
           "windows": []}
    for spec in WINDOWS:
        if spec["size"] != 512 or (quick and spec["name"] not in QUICK_WINDOWS):
            continue
        blocked, path = load_window(maps_dir, spec)
        if blocked is None:
            out["windows"].append({"window": spec["name"], "available": False,
                                   "reason": f"{path} missing: window skipped"})
            continue
        robot, goal, _ = pick_pair(blocked, PAIR_DISTANCE, seed=3)
        states, notes = make_scenario(blocked, robot, goal, counts["obstacle"], counts["goal"])
        entry = {"window": spec["name"], "available": True, "notes": notes, "runs": {}}
        for p in out["ranks"]:
            run = replay_service(states, p)
            entry["runs"][str(p)] = run
            s = run.get("summary")
            log(f"  {spec['name']:13s} ranks {p}: " + (run["error"] if s is None else
                f"first correct max {fmt(s['first_correct']['max_s'])} s (cold goal "
                f"{fmt(s['cold_goal_first_correct']['max_s'])} s), finest converged max "
                f"{fmt(s['finest_converged']['max_s'])} s"))
        out["windows"].append(entry)
    out["targets"] = {}
    for p in out["ranks"]:
        runs = [w["runs"][str(p)] for w in out["windows"] if w.get("available")]
        evs = [e for r in runs for e in r.get("events", [])]
        if not evs or any("error" in r for r in runs):
            out["targets"][str(p)] = {"measured": False}
            continue
        from service_replay import summarise
        s = summarise(evs)
        fc, fv, cg = (s[k]["max_s"] for k in ("first_correct", "finest_converged", "cold_goal_first_correct"))
        out["targets"][str(p)] = {
            "measured": True, "first_correct_max_s": fc, "finest_converged_max_s": fv,
            "cold_goal_first_correct_max_s": cg,
            "first_correct_pass": fc is not None and fc <= CORRECT_TARGET_S,
            "finest_converged_pass": fv is not None and fv <= CONVERGED_TARGET_S,
            "cold_goal_first_correct_pass": cg is not None and cg <= CORRECT_TARGET_S}
    return out


def print_service(sv: dict) -> None:
    for p, t in sv["targets"].items():
        if not t.get("measured"):
            print(f"service, ranks {p}: not measured")
            continue
        ok = lambda b: "PASS" if b else "MISS"    # noqa: E731
        print(f"service, ranks {p}: first correct max {fmt(t['first_correct_max_s'], '.4f')} s "
              f"({ok(t['first_correct_pass'])}), cold goal {fmt(t['cold_goal_first_correct_max_s'], '.4f')} s "
              f"({ok(t['cold_goal_first_correct_pass'])}), finest converged max "
              f"{fmt(t['finest_converged_max_s'], '.3f')} s ({ok(t['finest_converged_pass'])})")


# ---------------------------------------------------------------------------- estimates

def coarse_estimate(problem, goal, start):
    """The factor-2 coarse level solved exactly and refined, as the direct planner's
    finer level starts (holes filled with the corridor estimate)."""
    from harmonic_mpi.anytime import coarse_level, refine
    from harmonic_mpi.estimate import corridor
    from harmonic_mpi.solvers import solve
    cp = coarse_level(problem, [(goal[0] // 2, goal[1] // 2)], keep=[goal, start])
    phi = refine(solve(cp, "direct", tol=TOL).log_v, 2, problem.shape)
    bad = problem.reach & ~np.isfinite(phi)
    if bad.any():
        phi = np.where(bad, corridor(problem), phi)
    return np.where(problem.reach, phi, -np.inf)


def estimate_row(name, problem, blocked, goal, start, make, ref_vecs, xs, ys, caps) -> dict:
    t0 = time.perf_counter()
    initial = make()
    est_s = time.perf_counter() - t0
    row = {"estimate": name, "estimate_seconds": est_s}
    row.update(gauss_seidel_agreement(blocked, goal, start, initial, ref_vecs, xs, ys, *caps))
    row["seconds"] = est_s + row["sweep_seconds"]
    d = direct_from(problem, initial)
    row["direct"] = {**d, "seconds_with_estimate": est_s + d["seconds"]}
    return row


def converged_reference(problem, start):
    """The converged field (direct), its descent path from ``start``, the path's
    non-goal cells (xs, ys) and the field's vectors there."""
    from harmonic_mpi.field import ExtField
    from harmonic_mpi.paths import plan
    from harmonic_mpi.solvers import solve
    ref = solve(problem, "direct", tol=TOL).log_v
    path = plan(problem, ref, start).path
    cells = np.array([c for c in path if not problem.goal[c[1], c[0]]])
    xs, ys = cells[:, 0], cells[:, 1]
    return ref, path, xs, ys, path_vectors(ExtField.from_log(ref), problem, xs, ys)


def bench_estimates_map(blocked, name, quick) -> dict:
    from harmonic_mpi.estimate import ESTIMATES, corridor
    from harmonic_mpi.problem import Problem
    caps = (ESTIMATE_SWEEP_CAP[quick], ESTIMATE_TIME_CAP_S[quick])
    start, goal, comp = pick_pair(blocked, ESTIMATE_PAIR_DISTANCE, seed=4)
    p = Problem.build(blocked, [goal])
    ref, path, xs, ys, ref_vecs = converged_reference(p, start)
    rows = []
    for est in ESTIMATES:
        rows.append(estimate_row(est, p, blocked, goal, start,
                                 lambda est=est: ESTIMATES[est](p), ref_vecs, xs, ys, caps))
    rows.append(estimate_row("coarse", p, blocked, goal, start,
                             lambda: coarse_estimate(p, goal, start), ref_vecs, xs, ys, caps))
    # previous: the converged field of this map before a 5x5 obstacle appeared on the path
    out = {"map": name, "shape": list(blocked.shape), "component_cells": int(comp.sum()),
           "start": list(start), "goal": list(goal), "path_cells": len(path), "rows": rows}
    mid = len(path) // 2                                  # the middle first, then outwards
    order = sorted(range(len(path) // 4, 3 * len(path) // 4 + 1), key=lambda i: (abs(i - mid), i))
    placed = place_obstacle(blocked, goal, start, [path[i] for i in order], PREVIOUS_SIDE) \
        if len(path) > 4 * PREVIOUS_SIDE else None
    if placed is None:
        out["previous_note"] = (f"no {PREVIOUS_SIDE}x{PREVIOUS_SIDE} obstacle on the middle half of the "
                                "path leaves the start connected to the goal: 'previous' skipped")
        return out
    b2, centre, _ = placed
    p2 = Problem.build(b2, [goal])
    _, path2, xs2, ys2, ref_vecs2 = converged_reference(p2, start)

    def previous():
        hole = p2.reach & ~np.isfinite(ref)
        return np.where(hole, corridor(p2), ref) if hole.any() else np.where(p2.reach, ref, -np.inf)

    row = estimate_row("previous", p2, b2, goal, start, previous, ref_vecs2, xs2, ys2, caps)
    base = estimate_row("corridor", p2, b2, goal, start, lambda: corridor(p2), ref_vecs2, xs2, ys2, caps)
    row["problem"] = (f"this map with a {PREVIOUS_SIDE}x{PREVIOUS_SIDE} obstacle centred at {list(centre)} "
                      f"on the path near its middle; the start is the field of the map without it "
                      f"(cells cut off: -inf, newly reachable: corridor)")
    row["path_cells"] = len(path2)
    row["same_problem_corridor"] = {k: base[k] for k in ("sweeps_to_converge", "sweeps_to_agree",
                                                          "seconds", "converged", "capped_by")}
    row["same_problem_corridor"]["direct_seconds"] = base["direct"]["seconds"]
    rows.append(row)
    return out


def bench_estimates(maps_dir: Path, quick: bool) -> dict:
    from harmonic_mpi.estimate import ESTIMATES
    names = ESTIMATE_MAPS_QUICK if quick else ESTIMATE_MAPS
    out = {"tol": TOL, "agree_degrees": AGREE_DEGREES, "check_every_sweeps": CHECK_EVERY,
           "sweep_cap": ESTIMATE_SWEEP_CAP[quick], "time_cap_s": ESTIMATE_TIME_CAP_S[quick],
           "estimates": list(ESTIMATES) + ["coarse", "previous"],
           "rules": {
               "pair": f"start and goal: default_rng(4), two cells of the largest component "
                       f">= {ESTIMATE_PAIR_DISTANCE:g} apart",
               "reference": "solvers.solve(problem, 'direct'); final path: paths.plan(problem, "
                            "reference log V, start).path (goal cell excluded)",
               "sweeps": "AnytimePlanner(levels=1, solver='rbgs').step with its field set to the "
                         "estimate: four-colour Gauss-Seidel, converged when the log residual < tol",
               "sweeps_to_agree": f"first sweep count (checked every {CHECK_EVERY}) at which the "
                                  f"vector at every path cell is within the agree angle of the "
                                  "reference field's; sweeps_agreed_for_good: after the last check "
                                  "that failed",
               "seconds": "estimate + sweeps (the checks not timed); direct: solve_scaled from the "
                          "estimate, its residual checked",
               "coarse": "anytime.coarse_level(problem) solved by the direct solver, anytime.refine "
                         "to the fine grid, holes filled with the corridor estimate",
               "previous": "see the row's 'problem'"},
           "maps": []}
    warm_up_planner()
    for name, blocked, path in present_maps(maps_dir, names, out):
        t0 = time.perf_counter()
        entry = bench_estimates_map(blocked, name, quick)
        entry.update(available=True, path=path)
        out["maps"].append(entry)
        log(f"  {name}: {time.perf_counter() - t0:.1f} s")
    print_estimates(out, sys.stderr)
    return out


# ---------------------------------------------------------------------------- seeding

def seeding_run(blocked, goal, start, seed, cap_s) -> dict:
    from harmonic_mpi.anytime import AnytimePlanner
    t0 = time.perf_counter()
    ap = AnytimePlanner(blocked, goal, start, levels=LEVELS, tol=TOL, solver="rbgs", seed=seed)
    seeded_at = None
    while not ap.converged and time.perf_counter() - t0 < cap_s:
        ap.step()
        if seeded_at is None and ap.levels[0].seeded:
            seeded_at = ap.levels[0].sweeps
    wall = time.perf_counter() - t0
    return {"seed": seed, "converged": bool(ap.converged), "wall_s": wall,
            "finest_sweeps": ap.levels[0].sweeps, "finest_seconds": ap.levels[0].seconds,
            "finest_sweeps_before_seed": seeded_at,
            "levels": [{"factor": lev.factor, "sweeps": lev.sweeps, "seconds": lev.seconds,
                        "converged": bool(lev.converged), "seeded": bool(lev.seeded)}
                       for lev in ap.levels], "planner": ap}


def bench_seeding(maps_dir: Path, quick: bool) -> dict:
    from harmonic_mpi.problem import Problem
    from harmonic_mpi.solvers import solve
    names = SEED_MAPS_QUICK if quick else SEED_MAPS
    cap = SEED_CAP_S[quick]
    out = {"levels": LEVELS, "solver": "rbgs", "tol": TOL, "cap_s": cap,
           "pair": f"default_rng(4), largest component, >= {ESTIMATE_PAIR_DISTANCE:g} apart",
           "note": "finest_sweeps counts every sweep of the finest level, before and after its "
                   "seed; wall_s: construction and every step of all levels",
           "maps": []}
    warm_up_planner()
    for name, blocked, _ in present_maps(maps_dir, names, out):
        start, goal, _ = pick_pair(blocked, ESTIMATE_PAIR_DISTANCE, seed=4)
        p = Problem.build(blocked, [goal])
        ref = solve(p, "direct", tol=TOL).log_v
        runs = {}
        for seed in (False, True):
            r = seeding_run(blocked, goal, start, seed, cap)
            ap = r.pop("planner")
            r["max_log_v_error"] = float(np.abs(ap.levels[0].log_v()[p.reach] - ref[p.reach]).max())
            runs["seeded" if seed else "unseeded"] = r
        u, s = runs["unseeded"], runs["seeded"]
        both = u["converged"] and s["converged"]
        e = {"map": name, "available": True, "start": list(start), "goal": list(goal), **runs,
             "finest_sweeps_saved": u["finest_sweeps"] - s["finest_sweeps"] if both else None,
             "wall_s_saved": u["wall_s"] - s["wall_s"] if both else None}
        out["maps"].append(e)
        log(f"  {name}: finest sweeps unseeded {u['finest_sweeps']} seeded {s['finest_sweeps']}, "
            f"wall {u['wall_s']:.2f} / {s['wall_s']:.2f} s")
    return out


# ---------------------------------------------------------------------------- report

def fmt(x, spec=".3f"):
    return "n/a" if x is None else format(x, spec)


def print_estimates(est: dict, out=sys.stdout) -> None:
    print(f"{'map':16s} {'estimate':18s} {'converge':>9} {'agree':>8} {'seconds':>8} "
          f"{'direct s':>9}   (sweeps; * capped, ! direct solve failed)", file=out)
    for m in est["maps"]:
        if not m.get("available"):
            print(f"{m['map']:16s} skipped: {m['reason']}", file=out)
            continue
        for r in m["rows"]:
            conv = "*" + str(r["sweeps_run"]) if r["sweeps_to_converge"] is None else str(r["sweeps_to_converge"])
            d = r["direct"]
            print(f"{m['map']:16s} {r['estimate']:18s} {conv:>9} {fmt(r['sweeps_to_agree'], 'd'):>8} "
                  f"{r['seconds']:8.3f} {d['seconds_with_estimate']:9.4f}{'' if d['ok'] else '!'}", file=out)
            if r["estimate"] == "previous":
                b = r["same_problem_corridor"]
                c = "*" if b["sweeps_to_converge"] is None else str(b["sweeps_to_converge"])
                print(f"{'':16s} {'(corridor, same)':18s} {c:>9} {fmt(b['sweeps_to_agree'], 'd'):>8} "
                      f"{b['seconds']:8.3f}", file=out)
        if m.get("previous_note"):
            print(f"{m['map']:16s} {'previous':18s} {m['previous_note']}", file=out)


def print_summary(result) -> None:
    m = result["machine"]
    print(f"machine: {m['cpu_model']}, {m['cores']} cores, python {m['python']}, numpy {m['numpy']}, "
          f"numba {m['numba']}, {m['date']}")
    ev = result["events"]
    print()
    print(f"{'window':14s} {'solver':6s} {'1st correct max/med s':>22} {'converged max/med s':>22}  "
          f"targets ({CORRECT_TARGET_S} s, {CONVERGED_TARGET_S} s)")
    for w in ev["windows"]:
        if not w.get("available"):
            print(f"{w['window']:14s} skipped: {w['reason']}")
            continue
        for solver in SOLVERS:
            s = w["summary"][solver]
            a = f"{fmt(s['first_correct_max_s'], '.4f')}/{fmt(s['first_correct_median_s'], '.4f')}"
            b = f"{fmt(s['finest_converged_max_s'], '.3f')}/{fmt(s['finest_converged_median_s'], '.3f')}"
            cap = f"  {s['capped']} capped" if s["capped"] else ""
            print(f"{w['window']:14s} {solver:6s} {a:>22} {b:>22}  "
                  f"{'PASS' if s['first_correct_pass'] else 'MISS'} "
                  f"{'PASS' if s['finest_converged_pass'] else 'MISS'}{cap}")
    t = result["targets"]
    for solver in SOLVERS:
        s = t.get(solver)
        if s:
            print(f"512 windows, {solver:6s}: first correct max {fmt(s['first_correct_max_s'], '.4f')} s "
                  f"({'PASS' if s['first_correct_pass'] else 'MISS'}), finest converged max "
                  f"{fmt(s['finest_converged_max_s'], '.3f')} s ({'PASS' if s['finest_converged_pass'] else 'MISS'})")
    verdict = "PASS" if t["pass"] else "MISS" if t["measured"] else "not measured"
    missing = f" ({', '.join(t['missing'])} missing)" if t["missing"] else ""
    print(f"targets (512, multigrid): {verdict}{missing}")
    print_service(result["service"])
    print()
    print_estimates(result["estimates"])
    print()
    print(f"{'map':16s} {'finest sweeps unseeded/seeded':>30} {'wall s unseeded/seeded':>24}")
    for e in result["seeding"]["maps"]:
        if not e.get("available"):
            print(f"{e['map']:16s} skipped: {e['reason']}")
            continue
        u, s = e["unseeded"], e["seeded"]
        print(f"{e['map']:16s} {str(u['finest_sweeps']) + '/' + str(s['finest_sweeps']):>30} "
              f"{u['wall_s']:11.2f}/{s['wall_s']:<11.2f}")
    print(f"\ntotal benchmark time {result['total_seconds']:.0f} s")


def draw_figure(figure: dict, path: str) -> None:
    from harmonic_mpi.render import levels_png
    if "planner" not in figure:
        raise OSError("no planner state was kept for the figure (its window was skipped)")
    levels_png(path, figure["planner"], figure["robot"],
               title=f"{figure['window']}, {figure['solver']}, event {figure['event']} ({figure['kind']}), "
                     f"t = {figure['t_s']:.3f} s: {figure['moment']}")


def main(argv=None) -> int:
    ap = Parser(prog=PROG, description="Benchmark the anytime planner.")
    add_common_args(ap, "fewer windows, events and maps (about 2 minutes)", "draw the levels (Figure 4) here", DEFAULT_MAPS)
    ap.add_argument("--service-ranks", type=int, default=3, metavar="P",
                    help="the service section also under mpiexec -n P (default 3; 0: one process only)")
    ap.add_argument("--only", choices=("service",), help="run this section alone")
    args = ap.parse_args(argv)
    if args.service_ranks < 0 or args.service_ranks == 1 or args.service_ranks > 4:
        ap.error(f"--service-ranks {args.service_ranks}: give 0 or 2 to 4")
    check_outputs(PROG, args)

    t_start = time.perf_counter()
    quick, maps_dir = args.quick, Path(args.maps)
    result = {"config": {"quick": quick, "maps_dir": str(maps_dir), "maps_dir_exists": maps_dir.is_dir(),
                         "tol": TOL, "levels": LEVELS}}
    result["machine"] = machine_info()
    figure = {}
    if args.only == "service":
        log("service ...")
        result["service"] = bench_service(maps_dir, quick, args.service_ranks)
        result["total_seconds"] = time.perf_counter() - t_start
        if write_outputs(PROG, result, args.json, None, None):
            return 1
        print_service(result["service"])
        return 0
    log("events ...")
    result["events"] = bench_events(maps_dir, quick, figure)
    result["targets"] = event_targets(result["events"])
    if args.png and "planner" not in figure:
        log(f"  figure: window {FIGURE_WINDOW} missing, drawn from the office map")
        figure_from_office(figure)
    log("service ...")
    result["service"] = bench_service(maps_dir, quick, args.service_ranks)
    log("estimates ...")
    result["estimates"] = bench_estimates(maps_dir, quick)
    log("seeding ...")
    result["seeding"] = bench_seeding(maps_dir, quick)
    result["figure4"] = {k: v for k, v in figure.items() if k != "planner"} if figure else \
        {"available": False, "reason": "no --png" if not args.png else f"window {FIGURE_WINDOW} skipped"}
    if figure:
        result["figure4"]["levels"] = [{"factor": lev.factor, "sweeps": lev.sweeps,
                                        "converged": bool(lev.converged)} for lev in figure["planner"].levels]
    result["total_seconds"] = time.perf_counter() - t_start
    if write_outputs(PROG, result, args.json, args.png, lambda path: draw_figure(figure, path)):
        return 1
    print_summary(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
