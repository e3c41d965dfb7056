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

The sections live beside this file: anytime_events.py (events, targets, the figure's
planner), anytime_service.py, anytime_estimates.py (estimates, seeding), and
anytime_common.py (the windows, maps and warm-up they share).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from anytime_common import SOLVERS, fmt
from anytime_estimates import bench_estimates, bench_seeding, print_estimates
from anytime_events import FIGURE_WINDOW, bench_events, event_targets, figure_from_office
from anytime_service import bench_service, print_service
from benchlib import DEFAULT_MAPS, add_common_args, check_outputs, log, machine_info, write_outputs
from harmonic_mpi.scenarios import CONVERGED_TARGET_S, CORRECT_TARGET_S, LEVELS, TOL

PROG = "bench_anytime"


class Parser(argparse.ArgumentParser):
    """Bad arguments: one line on stderr and exit status 1 (argparse's own: usage, 2)."""

    def error(self, message):
        print(f"{PROG}: {message}", file=sys.stderr)
        sys.exit(1)


# ---------------------------------------------------------------------------- report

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
