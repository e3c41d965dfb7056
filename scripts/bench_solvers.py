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

The sections live beside this file: solvers_kernels.py (copy bandwidth, kernels),
solvers_maps.py (maps, ost003d), solvers_startup.py and solvers_figure5.py.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from benchlib import DEFAULT_MAPS, add_common_args, check_outputs, log, machine_info, write_outputs
from solvers_figure5 import FIG5_SIZES, bench_figure5, draw_figure5
from solvers_kernels import KERNEL_SIZES, KERNEL_TARGET_N, bench_kernels, copy_bandwidth
from solvers_maps import (MAP_SOLVERS, MAP_TARGETS, PLAN_TARGET_RATIO, PLAN_TARGET_SECONDS, TOL,
                          bench_maps, bench_ost)
from solvers_startup import (STARTUP_IMPORT_TARGET_S, STARTUP_PLAN_TARGET_S, UNREACHABLE_TARGET_S,
                             bench_startup)

PROG = "bench_solvers"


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
