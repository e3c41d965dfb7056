"""Benchmark of the harmonic-field solvers and kernels, measured side by side in one run.

    python scripts/bench_solvers.py [--quick] --json FILE [--png FILE] [--maps DIR]

Writes one JSON object with these sections:

``machine``         CPU model, cores, caches, library versions, date.
``copy_bandwidth``  single-thread ``np.copyto`` bandwidth (STREAM copy, 16 B/element).
``kernel``          Mcell/s of the numba and numpy ``jacobi_plain`` and of the numba
                    extended-exponent ``jacobi`` and ``sweep`` on open n x n rooms; the
                    numba/numpy speed-up and the fraction of the 24 B/cell roofline.
``maps``            every Moving AI map of the maps folder with every solver; the
                    reference (Gauss-Seidel from a flat start) against ``direct``.
``ost003d``         start/goal pairs on ost003d: time per plan, path length / optimum.
``figure5``         the paper's Figure 5 (open rooms, Jacobi from a flat start) and
                    the default solver beside it.
``startup``         ``harmonic-plan``'s start-up: the seconds ``python -X importtime``
                    gives ``import harmonic_mpi.cli.plan`` (the heaviest imports beside
                    it), and the wall time of a ``harmonic-plan`` subprocess on a 256 x
                    256 map with warm kernel caches (and its ``solve_seconds``); the
                    time to answer a start that is not connected to the goal.
``targets``         every target with its measured value and pass/fail.

A benchmark, not a test: the numbers depend on the machine and on its load.
Non-finite floats are written as null.
"""
from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from harmonic_mpi.solvers import DEFAULT_SOLVER
from benchlib import (DEFAULT_MAPS, add_common_args, check_outputs, log, machine_info, warm_up,
                      write_outputs)

PROG = "bench_solvers"

KERNEL_SIZES = [35, 64, 128, 256, 512, 1024, 2048, 4096]
KERNEL_TARGET_N = 2048
KERNEL_TARGET_FRACTION = 0.6
KERNEL_TARGET_SPEEDUP = 10.0
KERNEL_POINT_SECONDS = 0.3          # per timed kernel and grid size
MAP_SOLVERS = ["multigrid", "direct", "sor", "rbgs", "jacobi"]
SLOW_SOLVERS = ("rbgs", "jacobi")
TOL = 1e-6
REFERENCE_CAP = 20_000
MAP_TARGETS = {"den520d": 0.25, "maze-128-128-1": 0.1}   # seconds, converged
PLAN_TARGET_SECONDS = 0.1
PLAN_TARGET_RATIO = 1.06
MIN_PAIR_DISTANCE = 40.0
STARTUP_IMPORT_TARGET_S = 0.3       # import harmonic_mpi.cli.plan
STARTUP_PLAN_TARGET_S = 0.5         # harmonic-plan on a 256 x 256 map, wall, warm caches
STARTUP_MAP = "Berlin_1_256"        # else a generated 256 x 256 map
STARTUP_RUNS = 5
UNREACHABLE_TARGET_S = 1.0          # plan() answers an unconnected start (was a test's check)
FIG5_SIZES = [35, 60, 75, 100, 120, 150, 200]
PAPER_FIG5 = [
    {"n": 35, "total_seconds": 2.0, "bound": "upper",
     "note": "the paper: 35 x 35 converged in under 2 s"},
    {"n": 200, "total_seconds": 300.0, "bound": "about",
     "note": "the paper: 200 x 200 about 300 s in total"},
]








# ---------------------------------------------------------------------------- machine

def _copy_gbps(n: int, repeats: int) -> dict:
    src = np.ones(n)            # written, so no shared zero pages
    dst = np.empty(n)
    np.copyto(dst, src)         # fault dst in
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        np.copyto(dst, src)
        times.append(time.perf_counter() - t0)
    best = min(times)
    return {"GBps": n * 16 / best / 1e9, "elements": n, "array_MB": n * 8 / 1e6,
            "best_seconds": best, "median_seconds": statistics.median(times)}


def copy_bandwidth(repeats: int = 7) -> dict:
    """Copy bandwidth with arrays beyond the last-level cache (this VM reports a
    480 MiB L3, so 2 x 512 MB) and, beside it, with 2 x 134 MB that may sit in it.
    The roofline uses the larger arrays: memory, not cache."""
    dram = _copy_gbps(64 * 1024 * 1024, repeats)
    l3 = _copy_gbps(2048 * 2048 * 4, repeats)
    return {"GBps": dram["GBps"], "beyond_cache": dram, "cache_sized": l3,
            "bytes_per_element": 16, "repeats": repeats,
            "method": "np.copyto(dst, src), single thread, best of repeats, "
                      "16 B per element (read + write, STREAM convention)"}


# ---------------------------------------------------------------------------- kernels

def best_time(fn, min_seconds=KERNEL_POINT_SECONDS, min_reps=3, max_reps=1_000_000):
    """Best single-call time; repeat until ``min_seconds`` spent and ``min_reps`` done."""
    fn()                        # warm up: compile / fault pages outside the timing
    best, spent, reps = math.inf, 0.0, 0
    while reps < max_reps and (reps < min_reps or spent < min_seconds):
        t0 = time.perf_counter()
        fn()
        dt = time.perf_counter() - t0
        best = min(best, dt)
        spent += dt
        reps += 1
    return best, reps


def open_room(n: int):
    from harmonic_mpi.problem import Problem
    return Problem.build(np.zeros((n, n), dtype=bool), [(n // 2, n // 2)], kernel=9)


def bench_kernels(sizes, bandwidth_gbps) -> dict:
    from harmonic_mpi.estimate import flat
    from harmonic_mpi.field import ExtField
    from harmonic_mpi.kernels import numba_kernels as nk
    from harmonic_mpi.kernels import numpy_kernels as npk

    roofline = bandwidth_gbps * 1e9 / 24 / 1e6
    points = []
    for n in sizes:
        p = open_room(n)
        links = p.links_p
        we, wd = p.weights
        cells = n * n
        bufs = [np.zeros((n + 2, n + 2)), np.zeros((n + 2, n + 2))]
        bufs[0][1:-1, 1:-1] = 1.0
        bufs[1][1:-1, 1:-1] = 1.0

        def plain(kb):
            def run():
                kb.jacobi_plain(bufs[0], bufs[1], links, we, wd)
                bufs.reverse()
            return run

        t_nb, r_nb = best_time(plain(nk))
        big = n >= 1024
        t_np, r_np = best_time(plain(npk), min_reps=2 if big else 3,
                               max_reps=3 if n >= 2048 else 50)
        del bufs[:]

        f = ExtField.from_log(flat(p))
        g = f.copy()
        ext = [f, g]

        def ext_jacobi():
            a, b = ext
            nk.jacobi(a.m, a.lev, b.m, b.lev, links, we, wd)
            ext.reverse()

        t_ej, r_ej = best_time(ext_jacobi)
        h = ExtField.from_log(flat(p))
        t_sw, r_sw = best_time(lambda: nk.sweep(h.m, h.lev, links, we, wd, 1.0, 0, 0))
        del ext[:], f, g, h

        mc = lambda t: cells / t / 1e6  # noqa: E731
        pt = {"n": n, "cells": cells,
              "numba_plain_Mcells": mc(t_nb), "numba_plain_reps": r_nb,
              "numpy_plain_Mcells": mc(t_np), "numpy_plain_reps": r_np,
              "speedup_numba_over_numpy": t_np / t_nb,
              "roofline_fraction": mc(t_nb) / roofline,
              "numba_ext_jacobi_Mcells": mc(t_ej), "numba_ext_jacobi_reps": r_ej,
              "numba_ext_sweep_Mcells": mc(t_sw), "numba_ext_sweep_reps": r_sw}
        points.append(pt)
        log(f"  kernel n={n:5d}: numba {pt['numba_plain_Mcells']:8.1f}  numpy "
            f"{pt['numpy_plain_Mcells']:7.1f}  ext-jacobi {pt['numba_ext_jacobi_Mcells']:7.1f}  "
            f"ext-sweep {pt['numba_ext_sweep_Mcells']:7.1f} Mcell/s")
        del p, links

    tp = next((q for q in points if q["n"] == KERNEL_TARGET_N), None)
    targets = {"n": KERNEL_TARGET_N}
    if tp is not None:
        targets.update({
            "roofline_fraction": tp["roofline_fraction"], "roofline_fraction_min": KERNEL_TARGET_FRACTION,
            "roofline_fraction_pass": tp["roofline_fraction"] >= KERNEL_TARGET_FRACTION,
            "speedup": tp["speedup_numba_over_numpy"], "speedup_min": KERNEL_TARGET_SPEEDUP,
            "speedup_pass": tp["speedup_numba_over_numpy"] >= KERNEL_TARGET_SPEEDUP})
    return {"roofline_Mcells": roofline, "roofline_bytes_per_cell": 24,
            "timing": f"best single call; repeats until {KERNEL_POINT_SECONDS} s spent "
                      "(numpy: 2-3 calls from n >= 1024); numba compiled before timing",
            "room": "open n x n room, goal at the centre, links from Problem.build(...).links_p",
            "note": "the 24 B/cell model counts a write-allocate read of dst, the 16 B/element "
                    "copy does not, so a fraction above 1 is possible",
            "points": points, "targets": targets}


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


# ---------------------------------------------------------------------------- figure 5

def bench_figure5(sizes, jacobi_cap, time_cap) -> dict:
    warm_up()
    rows = []
    for n in sizes:
        p = open_room(n)
        res, used, why = capped_solve(p, "jacobi", jacobi_cap, time_cap, estimate="flat")
        j = solver_entry(res, p, "flat", used, why)
        j["seconds_per_sweep"] = res.seconds / res.sweeps if res.sweeps else None
        res_d, _, _ = capped_solve(p, "direct", None, time_cap)
        d = solver_entry(res_d, p, "corridor", None, "sweeps")
        d["seconds_per_sweep"] = None
        d["note"] = "one sparse LU solve (+ polish sweeps, counted in sweeps); seconds is its total"
        rows.append({"n": n, "jacobi": j, "direct": d})
        log(f"  figure 5 n={n:3d}: jacobi {res.sweeps:6d} sweeps {res.seconds:7.2f}s"
            f"{'' if res.converged else ' (not converged)'}   direct {res_d.seconds:.4f}s")
    return {"room": "open n x n room, no obstacles inside, the outside (ghost layer) high, "
                    "goal at the centre cell (n // 2, n // 2)",
            "tol": TOL, "jacobi_sweep_cap": jacobi_cap, "time_cap_seconds": time_cap,
            "paper": PAPER_FIG5, "points": rows}


def draw_figure5(fig5: dict, path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    pts = fig5["points"]
    n = [q["n"] for q in pts]
    jt = [q["jacobi"]["seconds_per_sweep"] for q in pts]
    js = [q["jacobi"]["sweeps"] for q in pts]
    jT = [q["jacobi"]["seconds"] for q in pts]
    jc = [q["jacobi"]["converged"] for q in pts]
    dT = [q["direct"]["seconds"] for q in pts]
    ds = [q["direct"]["sweeps"] + q["direct"]["factorisations"] for q in pts]
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.5))
    ax[0].plot(n, jt, "o-", label="jacobi (per sweep)")
    ax[0].plot(n, dT, "s-", label="direct (whole solve)")
    ax[0].set(title="time per sweep", xlabel="n (n x n room)", ylabel="seconds", yscale="log")
    ax[1].plot(n, js, "o-", label="jacobi sweeps")
    ax[1].plot(n, ds, "s-", label="direct: LU solves + polish sweeps")
    ax[1].set(title="sweeps to converge (tol 1e-6)", xlabel="n", ylabel="sweeps", yscale="log")
    ax[2].plot(n, jT, "o-", label="jacobi total")
    ax[2].plot(n, dT, "s-", label="direct total")
    for q, c, t in zip(n, jc, jT):
        if not c:
            ax[2].annotate("capped", (q, t), textcoords="offset points", xytext=(3, 5), fontsize=8)
    for pp in fig5["paper"]:
        mk = "v" if pp["bound"] == "upper" else "*"
        ax[2].plot([pp["n"]], [pp["total_seconds"]], mk, color="red", markersize=11,
                   label=f"paper: n={pp['n']} {'< ' if pp['bound'] == 'upper' else '~ '}{pp['total_seconds']:g} s")
    ax[2].set(title="total time to converge", xlabel="n", ylabel="seconds", yscale="log")
    for a in ax:
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle("Figure 5 analogue: open rooms, Jacobi from a flat start vs the default direct solver")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------------------- startup

def _tree_env() -> dict:
    """The environment for a subprocess that imports this tree's packages."""
    root = str(Path(__file__).resolve().parents[1])
    env = dict(os.environ)
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def import_seconds(module: str, runs: int = STARTUP_RUNS) -> dict:
    """``python -X importtime -c 'import module'``: the module's cumulative import time
    (seconds, min and median of ``runs``) and the heaviest first-level imports under it."""
    import subprocess
    totals, heavy = [], {}
    for _ in range(runs):
        proc = subprocess.run([sys.executable, "-X", "importtime", "-c", f"import {module}"],
                              capture_output=True, text=True, env=_tree_env(), timeout=120)
        rows = []
        for line in proc.stderr.splitlines():
            if line.startswith("import time:") and "|" in line and "cumulative" not in line:
                _, cum, name = line[len("import time:"):].split("|")
                rows.append((name.rstrip(), int(cum) / 1e6))
        mine = [sec for name, sec in rows if name.strip() == module]
        if not mine:
            raise RuntimeError(f"no import time for {module}: {proc.stderr.strip()[-300:]}")
        totals.append(mine[0])
        indent = min((len(n) - len(n.lstrip()) for n, _ in rows if n.strip() != module), default=0)
        for name, sec in rows:                  # the modules imported directly under it
            if len(name) - len(name.lstrip()) == indent + 2 and name.strip() != module:
                heavy[name.strip()] = min(heavy.get(name.strip(), math.inf), sec)
    top = sorted(heavy.items(), key=lambda kv: -kv[1])[:8]
    return {"module": module, "runs": runs, "min_seconds": min(totals),
            "median_seconds": statistics.median(totals),
            "heaviest_min_seconds": {k: v for k, v in top}}


def startup_map(maps_dir: Path, tmp: Path):
    """(map file, name, start, goal): STARTUP_MAP if present, else a generated 256 x 256
    map of rooms; start and goal far apart in the largest component."""
    path = maps_dir / f"{STARTUP_MAP}.map"
    if path.exists():
        from harmonic_mpi.maps import load_map
        blocked, name = load_map(path).blocked, STARTUP_MAP
    else:
        blocked = np.zeros((256, 256), dtype=bool)
        blocked[::64, :] = blocked[:, ::64] = True
        blocked[32::64, ::64] = blocked[::64, 32::64] = False      # a door in every wall
        path, name = tmp / "rooms-256.npy", "generated rooms 256"
        np.save(path, blocked)
    comp = largest_component(blocked)
    ys, xs = np.nonzero(comp)
    return path, name, (int(xs[0]), int(ys[0])), (int(xs[-1]), int(ys[-1]))


def plan_wall_seconds(path, start, goal, runs: int = STARTUP_RUNS) -> dict:
    """Wall seconds of a ``harmonic-plan`` subprocess, after one run that fills the
    kernel caches (min and median of ``runs``), and the plan's own solve_seconds."""
    import json
    import subprocess
    cmd = [sys.executable, "-m", "harmonic_mpi.cli.plan", str(path), "--start", *map(str, start),
           "--goal", *map(str, goal)]
    walls, solves = [], []
    for n in range(runs + 1):
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, env=_tree_env(), timeout=300)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            raise RuntimeError(f"harmonic-plan exit {proc.returncode}: {proc.stderr.strip()[-300:]}")
        if n:                                   # the first run warms the caches
            walls.append(wall)
            solves.append(json.loads(proc.stdout)["solve_seconds"])
    return {"runs": runs, "wall_min_seconds": min(walls), "wall_median_seconds": statistics.median(walls),
            "solve_seconds_median": statistics.median(solves)}


def unreachable_seconds() -> float:
    """plan() for a start on the other side of a wall: answered without a solve."""
    from harmonic_mpi.paths import plan
    from harmonic_mpi.problem import Problem
    b = np.zeros((200, 200), dtype=bool)
    b[:, 100] = True
    p = Problem.build(b, [(150, 100)])
    t0 = time.perf_counter()
    ok = not p.reachable(10, 10) and not plan(p, np.full(b.shape, -np.inf), (10, 10)).arrived
    secs = time.perf_counter() - t0
    if not ok:
        raise RuntimeError("the start across the wall was answered as connected")
    return secs


def bench_startup(maps_dir: Path) -> dict:
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        path, name, start, goal = startup_map(maps_dir, Path(tmp))
        plan = plan_wall_seconds(path, start, goal)
    imp = import_seconds("harmonic_mpi.cli.plan")
    plan.update(map=name, start=list(start), goal=list(goal))
    return {"import": imp, "plan_256": plan, "unreachable_plan_seconds": unreachable_seconds(),
            "targets": {"import_seconds_max": STARTUP_IMPORT_TARGET_S,
                        "import_pass": imp["min_seconds"] <= STARTUP_IMPORT_TARGET_S,
                        "plan_wall_seconds_max": STARTUP_PLAN_TARGET_S,
                        "plan_pass": plan["wall_median_seconds"] <= STARTUP_PLAN_TARGET_S}}


# ---------------------------------------------------------------------------- report

def collect_targets(result) -> list:
    t = []
    kt = result["kernel"]["targets"]
    if "roofline_fraction" in kt:
        t.append((f"kernel n={kt['n']} roofline fraction", kt["roofline_fraction"],
                  f">= {kt['roofline_fraction_min']}", kt["roofline_fraction_pass"]))
        t.append((f"kernel n={kt['n']} numba/numpy speed-up", kt["speedup"],
                  f">= {kt['speedup_min']:g}", kt["speedup_pass"]))
    maps = result["maps"]
    if maps.get("available"):
        for e in maps["targets"]:
            if e["measured"]:
                ref = (f"ref {e['reference_seconds']:.2f}s{'' if e['reference_converged'] else ' capped'}, "
                       f"x{e['speedup_reference_over_direct']:.0f}{'+' if e['speedup_is_lower_bound'] else ''}")
                t.append((f"{e['map']} direct converged s", e["direct_seconds_median_of_3"],
                          f"<= {e['limit_seconds']}", e["pass"], ref))
            else:
                t.append((f"{e['map']} direct converged s", None, f"<= {e['limit_seconds']}", False))
    else:
        for name, limit in MAP_TARGETS.items():
            t.append((f"{name} direct converged s", None, f"<= {limit}", False, "maps missing"))
    ost = result["ost003d"]
    if ost.get("available"):
        ot = ost["targets"]
        t.append(("ost003d mean s per plan", ot["mean_seconds_per_plan"], f"<= {PLAN_TARGET_SECONDS}",
                  ot["mean_seconds_pass"], f"ref {ot['reference_mean_seconds_per_plan']:.2f}s"))
        rr = ot["reference_mean_ratio"]
        t.append(("ost003d mean discrete ratio", ot["mean_ratio"], f"<= {PLAN_TARGET_RATIO}",
                  ot["mean_ratio_pass"], f"ref {rr:.3f}" if rr is not None else "ref n/a"))
    else:
        t.append(("ost003d mean s per plan", None, f"<= {PLAN_TARGET_SECONDS}", False, "map missing"))
        t.append(("ost003d mean discrete ratio", None, f"<= {PLAN_TARGET_RATIO}", False, "map missing"))
    st = result["startup"]
    t.append(("import harmonic_mpi.cli.plan s", st["import"]["min_seconds"],
              f"<= {STARTUP_IMPORT_TARGET_S}", st["targets"]["import_pass"], "min of runs"))
    pl = st["plan_256"]
    t.append(("harmonic-plan 256x256 wall s", pl["wall_median_seconds"], f"<= {STARTUP_PLAN_TARGET_S}",
              st["targets"]["plan_pass"], f"{pl['map']}, solve {pl['solve_seconds_median']:.3f}s"))
    t.append(("unconnected start answered s", st["unreachable_plan_seconds"], f"<= {UNREACHABLE_TARGET_S}",
              st["unreachable_plan_seconds"] <= UNREACHABLE_TARGET_S))
    return t


def fmt(x, spec=".3f"):
    return "n/a" if x is None else format(x, spec)


def print_summary(result) -> None:
    m, bw, k = result["machine"], result["copy_bandwidth"], result["kernel"]
    print(f"machine: {m['cpu_model']}, {m['cores']} cores, python {m['python']}, numpy {m['numpy']}, "
          f"numba {m['numba']}, {m['date']}")
    print(f"copy bandwidth: {bw['GBps']:.2f} GB/s (single thread)  ->  roofline "
          f"{k['roofline_Mcells']:.0f} Mcell/s at 24 B/cell")
    print()
    print(f"{'n':>5} {'numba':>9} {'numpy':>8} {'speedup':>8} {'roofl.':>7} {'ext-jac':>8} {'ext-GS':>8}   (Mcell/s)")
    for q in k["points"]:
        print(f"{q['n']:5d} {q['numba_plain_Mcells']:9.1f} {q['numpy_plain_Mcells']:8.1f} "
              f"{q['speedup_numba_over_numpy']:8.1f} {q['roofline_fraction']:7.2f} "
              f"{q['numba_ext_jacobi_Mcells']:8.1f} {q['numba_ext_sweep_Mcells']:8.1f}")
    maps = result["maps"]
    print()
    if maps.get("available"):
        print(f"{'map':18s} " + " ".join(f"{s:>21s}" for s in MAP_SOLVERS)
              + "   (seconds/sweeps; * not converged, ! descent fails)")
        for e in maps["results"]:
            cells = []
            for s in MAP_SOLVERS:
                r = e["solvers"][s]
                flag = ("" if r["converged"] else "*") + ("" if r["descent_ok"] else "!")
                cells.append(f"{r['seconds']:8.3f}s/{r['sweeps']:6d}{flag:2s}")
            print(f"{e['map']:18s} " + " ".join(f"{c:>21s}" for c in cells))
    else:
        print(f"maps: skipped ({maps.get('reason')})")
    ost = result["ost003d"]
    if ost.get("available"):
        s, r = ost["summary"], ost["reference"]["summary"]
        print()
        print(f"ost003d ({s['pairs']} pairs): {fmt(s['mean_seconds_per_plan'], '.4f')} s/plan, ratio mean "
              f"{fmt(s['mean_ratio'], '.4f')} max {fmt(s['max_ratio'], '.4f')}, smooth mean "
              f"{fmt(s['mean_smooth_ratio'], '.4f')} max {fmt(s['max_smooth_ratio'], '.4f')}, "
              f"reached {s['reached']}/{s['pairs']}")
        print(f"  reference rbgs flat ({r['pairs']} pairs): {fmt(r['mean_seconds_per_plan'], '.3f')} s/plan, "
              f"ratio mean {fmt(r['mean_ratio'], '.4f')}, reached {r['reached']}/{r['pairs']}, "
              f"converged {'all' if r['all_converged'] else 'not all'}")
    f5 = result["figure5"]
    print()
    print(f"{'n':>5} {'jacobi s/sweep':>15} {'sweeps':>8} {'total s':>9} {'direct s':>9}   (figure 5)")
    for q in f5["points"]:
        j, d = q["jacobi"], q["direct"]
        print(f"{q['n']:5d} {fmt(j['seconds_per_sweep'], '15.2e')} {j['sweeps']:8d}"
              f"{'' if j['converged'] else '*'} {j['seconds']:9.3f} {d['seconds']:9.4f}")
    print("  paper: " + "; ".join(p["note"] for p in f5["paper"]))
    print()
    print(f"{'target':38s} {'measured':>10} {'limit':>9}  result")
    for row in result["targets"]:
        name, val, lim, ok = row["name"], row["measured"], row["limit"], row["pass"]
        extra = f"  ({row['detail']})" if row.get("detail") else ""
        print(f"{name:38s} {fmt(val, '10.3f')} {lim:>9}  {'PASS' if ok else 'MISS'}{extra}")
    print(f"\ntotal benchmark time {result['total_seconds']:.0f} s")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Benchmark the harmonic-field solvers and kernels.")
    add_common_args(ap, "smaller sizes and caps (about 2 minutes)", "draw Figure 5 here", DEFAULT_MAPS)
    args = ap.parse_args(argv)
    check_outputs(PROG, args)

    t_start = time.perf_counter()
    quick = args.quick
    time_cap = 15.0 if quick else 120.0
    result = {"config": {"quick": quick, "maps_dir": args.maps, "tol": TOL,
                         "time_cap_seconds_per_solve": time_cap}}
    log("machine, copy bandwidth ...")
    result["machine"] = machine_info()
    result["copy_bandwidth"] = copy_bandwidth()
    log(f"  {result['copy_bandwidth']['GBps']:.2f} GB/s")

    sizes = [n for n in KERNEL_SIZES if n <= 1024 or n == KERNEL_TARGET_N] if quick else KERNEL_SIZES
    log("kernels ...")
    result["kernel"] = bench_kernels(sizes, result["copy_bandwidth"]["GBps"])

    maps_dir = Path(args.maps)
    if maps_dir.is_dir():
        log("maps ...")
        result["maps"] = bench_maps(maps_dir, quick, time_cap)
        log("ost003d ...")
        result["ost003d"] = bench_ost(maps_dir, quick, time_cap)
    else:
        why = f"maps folder {maps_dir} missing: maps and ost003d skipped"
        log("  " + why)
        result["maps"] = {"dir": str(maps_dir), "available": False, "reason": why}
        result["ost003d"] = {"available": False, "reason": why}

    log("start-up ...")
    result["startup"] = bench_startup(maps_dir)

    log("figure 5 ...")
    f5_sizes = [n for n in FIG5_SIZES if n <= 100] if quick else FIG5_SIZES
    result["figure5"] = bench_figure5(f5_sizes, 20_000 if quick else 200_000, time_cap)

    rows = []
    for row in collect_targets(result):
        name, val, lim, ok = row[:4]
        rows.append({"name": name, "measured": val, "limit": lim, "pass": bool(ok),
                     "detail": row[4] if len(row) > 4 else None})
    result["targets"] = rows
    result["total_seconds"] = time.perf_counter() - t_start

    if write_outputs(PROG, result, args.json, args.png,
                     lambda path: draw_figure5(result["figure5"], path)):
        return 1
    print_summary(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
