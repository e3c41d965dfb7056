"""bench_solvers' ``maps`` and ``ost003d`` sections: every solver on every Moving AI map
of the maps folder, the reference (Gauss-Seidel from a flat start) against ``direct``;
and start/goal pairs on ost003d, the time per plan and the path length over the
optimum.  ``capped_solve`` (a solve with a sweep and a time cap) serves the other
sections too."""
from __future__ import annotations

import math
import statistics
import time
from pathlib import Path

import numpy as np

from harmonic_mpi.solvers import DEFAULT_SOLVER
from benchlib import log, warm_up

MAP_SOLVERS = ["multigrid", "direct", "sor", "rbgs", "jacobi"]
SLOW_SOLVERS = ("rbgs", "jacobi")
TOL = 1e-6
REFERENCE_CAP = 20_000
MAP_TARGETS = {"den520d": 0.25, "maze-128-128-1": 0.1}   # seconds, converged
PLAN_TARGET_SECONDS = 0.1
PLAN_TARGET_RATIO = 1.06
MIN_PAIR_DISTANCE = 40.0


# ---------------------------------------------------------------------------- solving

def solver_entry(res, problem, estimate, sweep_cap, capped_by, seconds_override=None) -> dict:
    from harmonic_mpi.paths import stuck_cells
    stuck = int(stuck_cells(problem, res.log_v).sum())
    return {"sweeps": res.sweeps, "seconds": res.seconds if seconds_override is None else seconds_override,
            "residual": res.residual, "converged": bool(res.converged),
            "descent_ok": stuck == 0, "stuck_cells": stuck, "estimate": estimate,
            "sweep_cap": sweep_cap, "capped_by": None if res.converged else capped_by,
            "factorisations": res.factorisations, "omega": res.omega}


def capped_solve(problem, solver, max_sweeps, time_cap, estimate=None, probe=200):
    """``solve`` with a sweep cap and a wall-clock cap.  The time cap is turned into a
    sweep cap from the time per sweep of a short probe solve (discarded unless it
    already converged or is the whole budget)."""
    from harmonic_mpi.solvers import solve
    kw = {"tol": TOL}
    if estimate is not None:
        kw["estimate"] = estimate
    if solver in ("direct", "multigrid"):
        return solve(problem, solver, **kw), None, "sweeps"
    first = min(probe, max_sweeps)
    res = solve(problem, solver, max_sweeps=first, **kw)
    if res.converged or first >= max_sweeps:
        return res, first, "sweeps"
    per_sweep = res.seconds / max(res.sweeps, 1)
    by_time = max(first, int(time_cap / per_sweep)) if per_sweep > 0 else max_sweeps
    cap, why = (max_sweeps, "sweeps") if by_time >= max_sweeps else (by_time, f"time ({time_cap:g} s)")
    return solve(problem, solver, max_sweeps=cap, **kw), cap, why


def largest_component(blocked: np.ndarray) -> np.ndarray:
    from scipy import ndimage
    lab, k = ndimage.label(~blocked)          # 4-connectivity (cross structure)
    if k == 0:
        return np.zeros_like(blocked)
    sizes = np.bincount(lab.ravel())
    sizes[0] = 0
    return lab == int(np.argmax(sizes))


def pick_goal(blocked: np.ndarray):
    comp = largest_component(blocked)
    ys, xs = np.nonzero(comp)
    i = int(np.random.default_rng(1).integers(len(ys)))
    return (int(xs[i]), int(ys[i])), int(len(ys))


def bench_maps(maps_dir: Path, quick: bool, time_cap: float) -> dict:
    from harmonic_mpi.maps import load_map
    from harmonic_mpi.problem import Problem
    from harmonic_mpi.solvers import solve

    files = sorted(maps_dir.glob("*.map"))
    slow_cap = 2000 if quick else 20_000
    out = {"dir": str(maps_dir), "available": True, "tol": TOL,
           "slow_solver_sweep_cap": slow_cap, "time_cap_seconds": time_cap,
           "goal_rule": "free cell of the largest 4-connected component, "
                        "index numpy.random.default_rng(1).integers(count) in row-major order "
                        "(a fresh generator per map)",
           "estimates": "each solver's default (direct, sor: corridor; rbgs, jacobi: flat)",
           "results": []}
    if not files:
        out.update(available=False, reason=f"no .map files in {maps_dir}")
        return out
    warm_up()
    for f in files:
        blocked = load_map(f).blocked
        goal, comp = pick_goal(blocked)
        p = Problem.build(blocked, [goal])
        entry = {"map": f.stem, "height": blocked.shape[0], "width": blocked.shape[1],
                 "free_cells": int((~blocked).sum()), "component_cells": comp,
                 "reach_cells": int(p.reach.sum()), "goal": list(goal), "solvers": {}}
        line = []
        for s in MAP_SOLVERS:
            cap = slow_cap if s in SLOW_SOLVERS else 200_000
            res, used, why = capped_solve(p, s, cap, time_cap)
            est = "corridor" if s in ("multigrid", "direct", "sor") else "flat"
            entry["solvers"][s] = solver_entry(res, p, est, used, why)
            line.append(f"{s} {res.seconds:6.2f}s{'' if res.converged else '*'}")
        out["results"].append(entry)
        log(f"  map {f.stem:18s} " + "  ".join(line))

    # the reference (plain Gauss-Seidel in log space from a flat start) vs the default
    ref, targets = {}, []
    for name, limit in MAP_TARGETS.items():
        f = maps_dir / f"{name}.map"
        if not f.exists():
            targets.append({"map": name, "limit_seconds": limit, "measured": False,
                            "reason": "map file missing", "pass": False})
            continue
        blocked = load_map(f).blocked
        goal, _ = pick_goal(blocked)
        p = Problem.build(blocked, [goal])
        runs = [solve(p, "direct", tol=TOL) for _ in range(3)]
        secs = [r.seconds for r in runs]
        med = statistics.median(secs)
        d_entry = solver_entry(runs[0], p, "corridor", None, "sweeps", seconds_override=med)
        d_entry.update(runs_seconds=secs)
        r_res, r_cap, r_why = capped_solve(p, "rbgs", REFERENCE_CAP, time_cap, estimate="flat")
        r_entry = solver_entry(r_res, p, "flat", r_cap, r_why)
        ref[name] = {"goal": list(goal), "direct": d_entry, "reference_rbgs_flat": r_entry}
        ok = d_entry["converged"] and med <= limit
        targets.append({"map": name, "limit_seconds": limit, "measured": True,
                        "direct_seconds_median_of_3": med, "direct_converged": d_entry["converged"],
                        "direct_descent_ok": d_entry["descent_ok"],
                        "reference_seconds": r_entry["seconds"],
                        "reference_sweeps": r_entry["sweeps"],
                        "reference_converged": r_entry["converged"],
                        "speedup_reference_over_direct": r_entry["seconds"] / med if med > 0 else None,
                        "speedup_is_lower_bound": not r_entry["converged"],
                        "pass": bool(ok)})
        log(f"  target {name}: direct {med:.3f}s, reference {r_entry['seconds']:.2f}s "
            f"({r_entry['sweeps']} sweeps{'' if r_entry['converged'] else ', not converged'})")
    out["reference"] = {"solver": "rbgs", "estimate": "flat", "tol": TOL, "sweep_cap": REFERENCE_CAP,
                        "direct_timing": "median of 3 runs", "maps": ref}
    out["targets"] = targets
    return out


# ---------------------------------------------------------------------------- ost003d

def octile(a, b) -> float:
    dx, dy = abs(a[0] - b[0]), abs(a[1] - b[1])
    return max(dx, dy) + (math.sqrt(2.0) - 1.0) * min(dx, dy)


def draw_pairs(comp: np.ndarray, count: int, seed: int = 2):
    ys, xs = np.nonzero(comp)
    rng = np.random.default_rng(seed)
    pairs, tries = [], 0
    while len(pairs) < count and tries < 100_000:
        tries += 1
        i, j = rng.integers(len(ys), size=2)
        s, g = (int(xs[i]), int(ys[i])), (int(xs[j]), int(ys[j]))
        if octile(s, g) >= MIN_PAIR_DISTANCE:
            pairs.append((s, g))
    return pairs


def run_pairs(blocked, pairs, solver, estimate, time_cap):
    from harmonic_mpi.estimate import _weighted_geodesic
    from harmonic_mpi.paths import plan
    from harmonic_mpi.problem import Problem
    from harmonic_mpi.solvers import solve
    rows = []
    for start, goal in pairs:
        t0 = time.perf_counter()
        p = Problem.build(blocked, [goal])
        t_build = time.perf_counter() - t0
        if solver in ("direct", "multigrid"):
            t0 = time.perf_counter()
            res = solve(p, solver)                           # tol 1e-6
            pl = plan(p, res.log_v, start)
            secs = time.perf_counter() - t0
        else:
            res, _, _ = capped_solve(p, solver, REFERENCE_CAP, time_cap, estimate=estimate)
            t1 = time.perf_counter()
            pl = plan(p, res.log_v, start)
            secs = res.seconds + (time.perf_counter() - t1)  # without the discarded probe
        opt = float(_weighted_geodesic(np.ones(blocked.shape), p.moves_p, p.goal)[start[1], start[0]])
        ok = bool(pl.arrived)
        rows.append({"start": list(start), "goal": list(goal), "optimal": opt,
                     "seconds": secs, "build_seconds": t_build, "converged": bool(res.converged),
                     "sweeps": res.sweeps, "reachable": ok,
                     "length": pl.length if ok else None, "smooth_length": pl.smooth_length if ok else None,
                     "ratio": pl.length / opt if ok else None,
                     "smooth_ratio": pl.smooth_length / opt if ok else None})
    return rows


def summarise_pairs(rows) -> dict:
    ok = [r for r in rows if r["reachable"]]
    ratios = [r["ratio"] for r in ok]
    smooth = [r["smooth_ratio"] for r in ok]
    secs = [r["seconds"] for r in rows]
    return {"pairs": len(rows), "reached": len(ok), "all_reachable": len(ok) == len(rows),
            "all_converged": all(r["converged"] for r in rows),
            "mean_seconds_per_plan": statistics.fmean(secs) if secs else None,
            "median_seconds_per_plan": statistics.median(secs) if secs else None,
            "max_seconds_per_plan": max(secs) if secs else None,
            "mean_build_seconds": statistics.fmean(r["build_seconds"] for r in rows) if rows else None,
            "mean_ratio": statistics.fmean(ratios) if ratios else None,
            "max_ratio": max(ratios) if ratios else None,
            "mean_smooth_ratio": statistics.fmean(smooth) if smooth else None,
            "max_smooth_ratio": max(smooth) if smooth else None}


def bench_ost(maps_dir: Path, quick: bool, time_cap: float) -> dict:
    from harmonic_mpi.maps import load_map
    f = maps_dir / "ost003d.map"
    if not f.exists():
        return {"available": False, "reason": f"{f} missing"}
    blocked = load_map(f).blocked
    comp = largest_component(blocked)
    count = 15 if quick else 50
    pairs = draw_pairs(comp, count)
    warm_up()
    rows = run_pairs(blocked, pairs, DEFAULT_SOLVER, None, time_cap)
    summ = summarise_pairs(rows)
    ref_rows = run_pairs(blocked, pairs[:5] if quick else pairs, "rbgs", "flat", time_cap)
    ref = summarise_pairs(ref_rows)
    log(f"  ost003d: {DEFAULT_SOLVER} {summ['mean_seconds_per_plan']:.3f} s/plan, ratio {summ['mean_ratio']}; "
        f"reference {ref['mean_seconds_per_plan']:.2f} s/plan, reached {ref['reached']}/{len(ref_rows)}")
    t_ok = summ["mean_seconds_per_plan"] is not None and summ["mean_seconds_per_plan"] <= PLAN_TARGET_SECONDS
    r_ok = summ["mean_ratio"] is not None and summ["mean_ratio"] <= PLAN_TARGET_RATIO
    return {"available": True, "map": "ost003d", "component_cells": int(comp.sum()),
            "pair_rule": f"numpy.random.default_rng(2), two cells of the largest component per try, "
                         f"kept when octile distance >= {MIN_PAIR_DISTANCE:g}",
            "timing": "Problem.build excluded (build_seconds beside); solve + plan timed together",
            "optimal": "_weighted_geodesic(ones, moves_p, goal): octile, no corner cutting",
            "solver": f"{DEFAULT_SOLVER} (default)", "summary": summ, "pairs": rows,
            "reference": {"solver": "rbgs", "estimate": "flat", "tol": TOL, "sweep_cap": REFERENCE_CAP,
                          "pairs_used": len(ref_rows), "summary": ref, "pairs": ref_rows,
                          "note": "seconds = the solve actually used + plan (a short probe that "
                                  "sizes the time cap is not counted)"},
            "targets": {"mean_seconds_per_plan": summ["mean_seconds_per_plan"],
                        "mean_seconds_limit": PLAN_TARGET_SECONDS, "mean_seconds_pass": bool(t_ok),
                        "mean_ratio": summ["mean_ratio"], "mean_ratio_limit": PLAN_TARGET_RATIO,
                        "mean_ratio_pass": bool(r_ok),
                        "reference_mean_seconds_per_plan": ref["mean_seconds_per_plan"],
                        "reference_mean_ratio": ref["mean_ratio"],
                        "all_reachable": summ["all_reachable"]}}
