"""bench_anytime's ``estimates`` and ``seeding`` sections, how the finest level's field
starts: each initial estimate of log V on the shared maps (sweeps to converge, sweeps
until the trajectory vector agrees along the final path, the direct solve from it),
and coarse-to-fine seeding against none."""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from anytime_common import ESTIMATE_PAIR_DISTANCE, fmt, present_maps, warm_up_planner
from benchlib import log
from harmonic_mpi.scenarios import (AGREE_DEGREES, CHECK_EVERY, LEVELS, TOL, direct_from,
                                    gauss_seidel_agreement, path_vectors, pick_pair, place_obstacle)

ESTIMATE_MAPS = ["office", "maze-128-128-1", "room-64-64-8", "random-64-64-20", "den520d",
                 "ost003d", "Berlin_1_256"]
ESTIMATE_MAPS_QUICK = ["office", "room-64-64-8", "random-64-64-20"]
ESTIMATE_SWEEP_CAP = {False: 60_000, True: 20_000}
ESTIMATE_TIME_CAP_S = {False: 12.0, True: 5.0}   # per Gauss-Seidel run (sweeps only)
PREVIOUS_SIDE = 5

SEED_MAPS = ["office", "den520d", "ost003d"]
SEED_MAPS_QUICK = ["office", "room-64-64-8", "random-64-64-20"]
SEED_CAP_S = {False: 60.0, True: 20.0}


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
