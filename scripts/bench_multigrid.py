"""Benchmark of the multigrid solver: work per cell as the grid grows, where a cycle's
time goes, against the direct solve, pyamg and the small maps' targets, side by side
in one run.

    python scripts/bench_multigrid.py [--quick] --json FILE [--png FILE] [--maps DIR]

Sections of the JSON:

``work``      two kinds of rooms map n x n, corners far apart, each solve in its own
              process: ``rooms`` (64-cell rooms, 6-cell doors, 80% open, scattered
              blocked cells) and ``narrow`` (``narrow_rooms``: rooms of 48 to 80
              cells, every side with a 5- to 7-cell door).  Per solve: the work unit
              (``work_unit``: one plain nine-point float64 sweep of that grid, best
              of 30), the multigrid solve (estimate included) in seconds and in work
              units, its cycles, the process's peak memory per cell, and
              ``breakdown``: seconds, calls and units a cycle by level and phase
              (``harmonic_mpi.multigrid.CycleClock``), with ``other`` the rest of
              the solve (the convergence tests).
``direct``    the rooms maps with ``--solver direct`` (1024^2; 2048^2 unless --quick).
``pyamg``     pyamg's Ruge-Stuben and smoothed aggregation on the direct solve's
              corridor-scaled system at 1024^2 (only if pyamg is installed): seconds,
              iterations, and how far its log V is from the multigrid field.
``maps``      den520d, maze-128-128-1 and ost003d (per plan over 50 pairs): seconds.
``targets``   every target of issue 21 this script measures, with pass or miss.

A benchmark, not a test: the numbers depend on the machine and on its load.
"""
from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from benchlib import (DEFAULT_MAPS, add_common_args, check_outputs, clean, log, machine_info,
                      write_outputs)

PROG = "bench_multigrid"
SIZES = [1024, 2048, 4096]
QUICK_SIZES = [512, 1024]
DIRECT_SIZES = [1024, 2048]
TOL = 1e-6
KINDS = ("rooms", "narrow")
UNITS_LIMIT = {1024: 400, 2048: 300, 4096: 300}
GROWTH_LIMIT = 1.3                  # units at 4096^2 over units at 2048^2
DIRECT_RATIO = 8.0                  # multigrid at least this much faster at 1024^2
BYTES_PER_CELL = 160                # the whole process at 4096^2
SMALL_LIMITS = {"den520d": 0.1, "maze-128-128-1": 0.01}
OST_LIMIT = 0.05                    # seconds per plan
SLOWER_LIMIT = 1.1                  # small maps: at most this over direct, timing noise included


# ------------------------------------------------------------------- one process per size

def _rooms_problem(n: int, kind: str = "rooms"):
    from harmonic_mpi.maps.synthetic import narrow_rooms, rooms
    from harmonic_mpi.problem import Problem
    from harmonic_mpi.scenarios import largest_component
    b = narrow_rooms(n, seed=1) if kind == "narrow" else rooms(n, seed=0)
    comp = largest_component(b)
    ys, xs = np.nonzero(comp)
    return Problem.build(b, [(int(xs[-1]), int(ys[-1]))]), (int(xs[0]), int(ys[0]))


def _warm() -> None:
    from harmonic_mpi.problem import Problem
    from harmonic_mpi.solvers import solve
    b = np.zeros((40, 40), dtype=bool)
    b[20, :35] = True
    p = Problem.build(b, [(2, 38)])
    solve(p, "multigrid", tol=TOL, direct_below=0)      # the cycles' kernels, not the LU's
    solve(p, "direct", tol=TOL)


def worker(n: int, solver: str, kind: str = "rooms") -> dict:
    """Run in a fresh process: one solve of the n x n map of ``kind``."""
    from harmonic_mpi.multigrid import CycleClock
    from harmonic_mpi.paths import stuck_cells
    from harmonic_mpi.solvers import solve
    from work_unit import unit_seconds
    _warm()
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    problem, _ = _rooms_problem(n, kind)
    unit = unit_seconds(problem.links_p != 0)
    clock = CycleClock() if solver == "multigrid" else None
    t0 = time.perf_counter()
    res = solve(problem, solver, tol=TOL, **({"clock": clock} if clock else {}))
    wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    cells = n * n
    out = {"n": n, "kind": kind, "cells": cells, "solver": res.solver, "notes": res.notes,
           "seconds": res.seconds, "wall_seconds": wall, "sweeps": res.sweeps,
           "residual": res.residual, "converged": res.converged,
           "unit_seconds": unit, "work_units": res.seconds / unit,
           "peak_bytes": peak, "peak_bytes_per_cell": peak / cells,
           "bytes_per_cell_above_start": (peak - base) / cells,
           "descent_ok": not stuck_cells(problem, res.log_v).any()}
    if clock is not None and res.sweeps:
        per = unit * res.sweeps
        out["breakdown"] = {"rows": clock.rows(per), "units_per_cycle": res.seconds / per,
                            "other_seconds": res.seconds - clock.total()}
    return out


def _in_process(n: int, solver: str, timeout: float, kind: str = "rooms") -> dict:
    cmd = [sys.executable, __file__, "--worker", str(n), solver, kind]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"n": n, "kind": kind, "solver": solver, "error": f"over {timeout:.0f} s"}
    if proc.returncode != 0:
        return {"n": n, "kind": kind, "solver": solver,
                "error": proc.stderr.strip().splitlines()[-1:]}
    return json.loads(proc.stdout)


# ------------------------------------------------------------------------------ pyamg

def bench_pyamg(n: int, mg_log_v) -> dict:
    try:
        import pyamg
    except ImportError:
        return {"available": False, "reason": "pyamg is not installed (pip install pyamg)"}
    from harmonic_mpi.direct import scaled_system
    from harmonic_mpi.estimate import corridor
    problem, _ = _rooms_problem(n)
    phi = corridor(problem)
    phi[problem.goal] = 0.0
    a, rhs, (ai, aj) = scaled_system(problem, phi)
    out = {"available": True, "n": n, "version": pyamg.__version__, "methods": {}}
    fin = np.isfinite(mg_log_v[ai - 1, aj - 1])
    for name, build in (("ruge_stuben", pyamg.ruge_stuben_solver),
                        ("smoothed_aggregation", pyamg.smoothed_aggregation_solver)):
        t0 = time.perf_counter()
        ml = build(a.tocsr())
        residuals = []
        w = ml.solve(rhs, tol=1e-10, maxiter=40, residuals=residuals, accel="gmres")
        sec = time.perf_counter() - t0
        good = w > 0
        logv = phi[ai - 1, aj - 1] + np.log(np.where(good, w, 1.0))
        err = np.abs(logv - mg_log_v[ai - 1, aj - 1])[good & fin]
        out["methods"][name] = {"seconds": sec, "iterations": len(residuals) - 1,
                                "non_positive": int((~good).sum()),
                                "max_log_v_error": float(err.max()) if err.size else None,
                                "converged": bool((~good).sum() == 0 and err.size
                                                  and err.max() < 1e-3)}
    return out


# ------------------------------------------------------------------------------ maps

def bench_maps(maps_dir: Path, quick: bool) -> dict:
    from harmonic_mpi.maps import load_map
    from harmonic_mpi.problem import Problem
    from harmonic_mpi.scenarios import largest_component
    from harmonic_mpi.solvers import solve
    _warm()
    out = {}
    for name in SMALL_LIMITS:
        f = maps_dir / f"{name}.map"
        if not f.exists():
            out[name] = {"available": False, "reason": f"{f} missing"}
            continue
        b = load_map(f).blocked
        comp = largest_component(b)
        ys, xs = np.nonzero(comp)
        p = Problem.build(b, [(int(xs[-1]), int(ys[-1]))])
        times = {}
        for s in ("multigrid", "direct"):
            runs = [solve(p, s, tol=TOL) for _ in range(3)]
            times[s] = {"seconds": min(r.seconds for r in runs), "sweeps": runs[0].sweeps,
                        "solver": runs[0].solver}
        out[name] = {"available": True, **times}
    ost = maps_dir / "ost003d.map"
    if ost.exists():
        from solvers_maps import draw_pairs, run_pairs, summarise_pairs
        b = load_map(ost).blocked
        pairs = draw_pairs(largest_component(b), 15 if quick else 50)
        out["ost003d"] = {s: summarise_pairs(run_pairs(b, pairs, s, None, 30.0))
                          for s in ("multigrid", "direct")}
    return out


# ---------------------------------------------------------------------------- targets

def targets(result) -> list:
    rows = []
    for kind in KINDS:
        got = {w["n"]: w for w in result["work"] if "error" not in w and w["kind"] == kind}
        for n, limit in UNITS_LIMIT.items():
            if n in got:
                rows.append((f"{kind}: work units at {n}^2", got[n]["work_units"], limit,
                             got[n]["work_units"] <= limit))
        if 2048 in got and 4096 in got:
            g = got[4096]["work_units"] / got[2048]["work_units"]
            rows.append((f"{kind}: work units 4096^2 / 2048^2", g, GROWTH_LIMIT, g <= GROWTH_LIMIT))
    work = {w["n"]: w for w in result["work"] if "error" not in w and w["kind"] == "rooms"}
    d = {w["n"]: w for w in result["direct"] if "error" not in w}
    if 1024 in d and 1024 in work:
        r = d[1024]["seconds"] / work[1024]["seconds"]
        rows.append(("direct / multigrid at 1024^2", r, DIRECT_RATIO, r >= DIRECT_RATIO))
    if 4096 in work:
        b = work[4096]["peak_bytes_per_cell"]
        rows.append(("peak bytes per cell at 4096^2", b, BYTES_PER_CELL, b <= BYTES_PER_CELL))
    amg = result["pyamg"]
    if amg.get("available") and 1024 in work:
        ok = [m["seconds"] for m in amg["methods"].values() if m["converged"]]
        best = min(ok) if ok else None
        rows.append(("pyamg best converged / multigrid at 1024^2",
                     None if best is None else best / work[1024]["seconds"], 1.0,
                     best is None or best > work[1024]["seconds"]))
    for name, limit in SMALL_LIMITS.items():
        m = result["maps"].get(name, {})
        if m.get("available"):
            rows.append((f"{name} seconds", m["multigrid"]["seconds"], limit,
                         m["multigrid"]["seconds"] <= limit))
            r = m["multigrid"]["seconds"] / m["direct"]["seconds"]
            rows.append((f"{name} multigrid / direct (today's default)", r, SLOWER_LIMIT,
                         r <= SLOWER_LIMIT))
    ost = result["maps"].get("ost003d")
    if ost:
        s = ost["multigrid"]["mean_seconds_per_plan"]
        rows.append(("ost003d seconds per plan", s, OST_LIMIT, s is not None and s <= OST_LIMIT))
        r = s / ost["direct"]["mean_seconds_per_plan"]
        rows.append(("ost003d per plan, multigrid / direct", r, SLOWER_LIMIT, r <= SLOWER_LIMIT))
        rows.append(("ost003d path ratio, multigrid - direct",
                     ost["multigrid"]["mean_ratio"] - ost["direct"]["mean_ratio"], 1e-6,
                     abs(ost["multigrid"]["mean_ratio"] - ost["direct"]["mean_ratio"]) <= 1e-6))
    return [{"name": a, "measured": v, "limit": lim, "pass": bool(ok)} for a, v, lim, ok in rows]


PHASE_COLOURS = {"smooth": "C0", "restrict": "C1", "prolong": "C2", "relax": "C3",
                 "build": "C4", "correct": "C5", "solve": "C6"}


def _draw_breakdown(ax, w) -> None:
    """One bar per level of ``w`` (the largest solve): its units a cycle, by phase."""
    rows = [r for r in w["breakdown"]["rows"] if r["level"] != "setup"]
    levels = sorted({r["level"] for r in rows})
    bottom = np.zeros(len(levels))
    for phase, colour in PHASE_COLOURS.items():
        h = np.array([sum(r["per"] for r in rows if r["level"] == lv and r["phase"] == phase)
                      for lv in levels])
        if h.any():
            ax.bar(levels, h, bottom=bottom, color=colour, label=phase)
            bottom += h
    ax.set_ylim(0, 1.1 * bottom.max())
    ax.set_xlabel("level (0: the grid)")
    ax.set_ylabel("work units a cycle")
    ax.set_title(f"{w['kind']} {w['n']}^2: {w['breakdown']['units_per_cycle']:.1f} units a cycle, "
                 f"{w['sweeps']} cycles", fontsize=9)


def draw(result, path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 3, figsize=(15, 4))
    series = [([w for w in result["work"] if w.get("kind") == k], f"multigrid, {k}") for k in KINDS]
    for rows, label in series + [(result["direct"], "direct, rooms")]:
        ok = [w for w in rows if "error" not in w]
        ax[0].loglog([w["cells"] for w in ok], [w["seconds"] for w in ok], "o-", label=label)
        ax[1].semilogx([w["cells"] for w in ok], [w["work_units"] for w in ok], "o-", label=label)
    ax[0].set_xlabel("cells")
    ax[0].set_ylabel("seconds")
    ax[1].set_xlabel("cells")
    ax[1].set_ylabel("work units (plain nine-point sweeps)")
    ax[1].set_yscale("log")
    timed = [w for w in result["work"] if "breakdown" in w]
    if timed:
        _draw_breakdown(ax[2], max(timed, key=lambda w: (w["n"], w["kind"] == "narrow")))
    for a in ax:
        a.legend(fontsize=8)
        a.grid(True, which="both", alpha=0.3)
    fig.suptitle("rooms maps, corner to corner, tol 1e-6")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None) -> int:
    if argv is None and len(sys.argv) == 5 and sys.argv[1] == "--worker":
        print(json.dumps(clean(worker(int(sys.argv[2]), sys.argv[3], sys.argv[4]))))
        return 0
    ap = argparse.ArgumentParser(description="Benchmark the multigrid solver.")
    add_common_args(ap, "512^2 and 1024^2 only", "draw time and work against cells", DEFAULT_MAPS)
    args = ap.parse_args(argv)
    check_outputs(PROG, args)
    t0 = time.perf_counter()
    sizes = QUICK_SIZES if args.quick else SIZES
    result = {"config": {"quick": args.quick, "tol": TOL, "sizes": sizes},
              "machine": machine_info(), "work": [], "direct": []}
    for kind in KINDS:
        for n in sizes:
            log(f"multigrid {kind} {n}^2 ...")
            w = _in_process(n, "multigrid", 1800, kind)
            result["work"].append(w)
            log(f"  {n}^2: {w.get('seconds', w.get('error'))} s, {w.get('work_units', 0):.0f} units, "
                f"{w.get('sweeps')} cycles")
    for n in DIRECT_SIZES[:1] if args.quick else DIRECT_SIZES:
        log(f"direct {n}^2 ...")
        result["direct"].append(_in_process(n, "direct", 1800))
        log(f"  {result['direct'][-1]}")
    n = 1024
    log("pyamg ...")
    from harmonic_mpi.solvers import solve
    problem, _ = _rooms_problem(n)
    result["pyamg"] = bench_pyamg(n, solve(problem, "multigrid", tol=1e-10).log_v)
    log("maps ...")
    maps_dir = Path(args.maps)
    result["maps"] = bench_maps(maps_dir, args.quick) if maps_dir.is_dir() else {}
    result["targets"] = targets(result)
    result["total_seconds"] = time.perf_counter() - t0
    if write_outputs(PROG, result, args.json, args.png, lambda p: draw(result, p)):
        return 1
    for row in result["targets"]:
        v = row["measured"]
        print(f"{row['name']:44s} {'-' if v is None else f'{v:10.3f}':>10} {row['limit']:>8}  "
              f"{'PASS' if row['pass'] else 'MISS'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
