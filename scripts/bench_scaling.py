"""Scaling benchmark of the distributed relaxation (``mpiexec -n P harmonic-plan``).

    python scripts/bench_scaling.py [--quick] [--only levels|multigrid|balance] --json FILE [--png FILE]

It launches ``mpiexec`` itself (every call under a timeout) and writes one JSON object:

``machine``   CPU model, cores, python / numpy / mpi4py versions, the MPI library, date.
``pingpong``  MPI ping-pong between two ranks (this same file, run as
              ``mpiexec -n 2 python3 scripts/bench_scaling.py --pingpong OUT``): half
              round-trip time per message size, and the least-squares fit
              t = alpha + bytes / bandwidth.
``figure6``   the paper's Figure 6: time of one sweep against the number of slaves S
              (P = S + 1 ranks: rank 0 is the idle master), one curve per grid size n,
              four-colour Gauss-Seidel (rbgs), plus Jacobi at n = 2048.  Each point is
              run twice; the faster run is kept.
``figure5``   the paper's Figure 5: time per sweep, sweeps to converge (single-process
              Jacobi from a flat start) and total time against n.
``model``     an alpha-beta model of the sweep time on H hosts for a few networks,
              with the best H, beside the measured S = 1, 2.
``levels``    how the anytime levels share the slaves: ``--levels 3`` with ``shared``
              (every slave holds a part of every level) against ``split`` (each level its
              own slaves) on shared maps, rbgs to 1e-6: seconds until each level converges.
              ``--only levels`` runs this section alone.
``multigrid`` the multigrid solver (the default under mpiexec) on rooms maps (rooms(n,
              seed=1)) at n = 1024, 2048, 4096 (--quick: 512, 1024): one process,
              ``mpiexec -n 2`` (one slave) and ``-n 3`` (two slaves), one run each:
              solve seconds, cycles, seconds per cycle, coarse and halo fractions, the
              ranks' peak RSS; and an alpha-beta model of a cycle (fitted to the one- and
              two-slave runs) extrapolated to 64 hosts at n = 4096 and 8192.
              ``--only multigrid`` runs it (with the ping-pong) alone.
``balance``   load balancing across unequal hosts (scripts/balance_section.py): slaves on
              namespace hosts, one held to a share of a core by a cgroup, ``--balance
              none|static|dynamic`` side by side (rbgs, fixed sweeps): held from the start,
              slowed mid-run, three slaves at 100/50/25%; the shares and rates over time;
              the model with per-host speeds for a mixed 64-host cluster.  Needs root.
              ``--only balance`` runs it (with the ping-pong) alone.
``targets``   speed-up of two slaves, halo cost, master CPU; multigrid's two-slave
              speed-up, exchange share and one process against ``-n 3``: measured,
              limit, PASS/MISS.

A benchmark, not a test: the numbers depend on the machine and on its load.
Non-finite floats are written as null.

The sections live beside this file: scaling_pingpong.py, scaling_relaxation.py
(figures 6 and 5), scaling_model.py (the model and targets), scaling_levels.py,
scaling_multigrid.py, balance_section.py; scaling_report.py draws and prints them, and
scaling_common.py holds the subprocess runner they share.
"""
from __future__ import annotations

import argparse
import math
import shutil
import sys
import tempfile
import time
from pathlib import Path

import balance_section
from benchlib import DEFAULT_MAPS, check_writable, log, write_json, write_outputs
from scaling_common import CALL_TIMEOUT, NOISY_OTHER_CPU, PROG, machine_info
from scaling_levels import LEVEL_MAPS, LEVEL_MAPS_QUICK, bench_levels
from scaling_model import CHECK_EVERY, bench_model, bench_targets, networks, transfer_seconds
from scaling_multigrid import MG_SIZES, MG_SIZES_QUICK, bench_multigrid, mg_targets
from scaling_pingpong import bench_pingpong, pingpong_worker
from scaling_relaxation import (FIG5_JACOBI_CAP_SECONDS, FIG5_JACOBI_CAP_SECONDS_QUICK,
                                FIG5_MAX_N_QUICK, FIG5_SIZES, FIG6_SIZES, FIG6_SIZES_QUICK, REPEATS,
                                Runner, bench_figure5, bench_figure6)
from scaling_report import draw, print_summary


def run_balance(tmp: Path, pp, quick: bool) -> dict:
    def comm_seconds(n, hosts, net):
        reduce = math.ceil(math.log2(hosts)) * net["alpha_s"] / CHECK_EVERY if hosts > 1 else 0.0
        return transfer_seconds(n, hosts, net) + reduce
    return balance_section.bench_balance(tmp, networks(pp), quick, shutil.which("harmonic-plan"),
                                         shutil.which("mpiexec"), comm_seconds)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Scaling benchmark of the distributed relaxation.")
    ap.add_argument("--quick", action="store_true", help="fewer sizes, shorter loops (under ~4 minutes)")
    ap.add_argument("--json", metavar="FILE", help="write the results here (required)")
    ap.add_argument("--png", metavar="FILE", help="draw Figures 6 and 5 and the model here")
    ap.add_argument("--only", choices=("levels", "multigrid", "balance"), help="run one section alone")
    ap.add_argument("--maps", metavar="DIR", default=str(DEFAULT_MAPS),
                    help="Moving AI maps for the levels section")
    ap.add_argument("--pingpong", metavar="OUTFILE", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.pingpong:
        return pingpong_worker(args.pingpong)
    if not args.json:
        print(f"{PROG}: --json FILE is required", file=sys.stderr)
        return 1
    created = [Path(args.json)] if check_writable(PROG, args.json, "--json") else []
    if args.png:
        check_writable(PROG, args.png, "--png", created)
    for tool in ("mpiexec",) if args.only == "multigrid" else ("mpiexec", "harmonic-plan"):
        if not shutil.which(tool):
            print(f"{PROG}: {tool} is not on PATH", file=sys.stderr)
            return 1

    t_start = time.perf_counter()
    quick = args.quick
    target = 0.7 if quick else 1.5
    fig6_sizes = FIG6_SIZES_QUICK if quick else FIG6_SIZES
    fig5_sizes = [n for n in FIG5_SIZES if n <= FIG5_MAX_N_QUICK] if quick else FIG5_SIZES
    jacobi_cap = FIG5_JACOBI_CAP_SECONDS_QUICK if quick else FIG5_JACOBI_CAP_SECONDS
    result = {"config": {"quick": quick, "target_loop_seconds": target, "repeats": REPEATS,
                         "timeout_seconds_per_call": CALL_TIMEOUT, "complete": False}}
    log("machine ...")
    result["machine"] = machine_info()
    cores = result["machine"]["cores"] or 1
    level_maps = LEVEL_MAPS_QUICK if quick else LEVEL_MAPS
    if args.only == "levels":
        with tempfile.TemporaryDirectory(prefix="bench_scaling_") as tmpdir:
            log(f"levels (maps {level_maps}) ...")
            result["levels"] = bench_levels(Runner(Path(tmpdir), cores), Path(args.maps),
                                            level_maps, 1 if quick else REPEATS)
        result["total_seconds"] = time.perf_counter() - t_start
        result["config"]["complete"] = True
        return 0 if write_json(PROG, result, args.json) else 1
    if args.only in ("balance", "multigrid"):
        with tempfile.TemporaryDirectory(prefix="bench_scaling_") as tmpdir:
            log("ping-pong ...")
            result["pingpong"] = bench_pingpong(Path(tmpdir))
            if args.only == "balance":
                log("balance (namespace hosts, cgroup limits) ...")
                result["balance"] = run_balance(Path(tmpdir), result["pingpong"], quick)
                result["targets"] = balance_section.targets(result["balance"])
            else:
                log(f"multigrid (sizes {MG_SIZES_QUICK if quick else MG_SIZES}) ...")
                result["multigrid"] = bench_multigrid(Path(tmpdir), result["pingpong"], quick)
                result["targets"] = mg_targets(result["multigrid"])
        result["total_seconds"] = time.perf_counter() - t_start
        result["config"]["complete"] = True
        if write_outputs(PROG, result, args.json, args.png, lambda path: draw(result, path)):
            return 1
        print_summary(result)
        return 0
    with tempfile.TemporaryDirectory(prefix="bench_scaling_") as tmpdir:
        tmp = Path(tmpdir)
        runner = Runner(tmp, cores)
        log("ping-pong ...")
        result["pingpong"] = bench_pingpong(tmp)
        f = result["pingpong"].get("fit")
        log(f"  alpha {f['alpha_us']:.2f} us, {f['bandwidth_GBps']:.2f} GB/s" if f
            else f"  failed: {result['pingpong'].get('error')}")
        write_json(PROG, result, args.json)
        log(f"figure 6 (sizes {fig6_sizes}) ...")
        result["figure6"] = bench_figure6(runner, fig6_sizes, target)
        write_json(PROG, result, args.json)
        log(f"figure 5 (sizes {fig5_sizes}) ...")
        result["figure5"] = bench_figure5(runner, result["figure6"], fig5_sizes, jacobi_cap,
                                          0.7 if quick else 1.0, 0.3 if quick else 0.5)
        write_json(PROG, result, args.json)
        log(f"levels (maps {level_maps}) ...")
        result["levels"] = bench_levels(runner, Path(args.maps), level_maps, 1 if quick else REPEATS)
        write_json(PROG, result, args.json)
        log(f"multigrid (sizes {MG_SIZES_QUICK if quick else MG_SIZES}) ...")
        result["multigrid"] = bench_multigrid(tmp, result["pingpong"], quick)
        write_json(PROG, result, args.json)
        log("balance (namespace hosts, cgroup limits) ...")
        result["balance"] = run_balance(tmp, result["pingpong"], quick)
    result["model"] = bench_model(result["figure6"], result["pingpong"])
    result["targets"] = (bench_targets(result["figure6"], result["pingpong"], runner)
                         + mg_targets(result["multigrid"]) + balance_section.targets(result["balance"]))
    result["runs_failed"] = [r for r in runner.all_runs if "error" in r]
    others = [r["other_cpu_seconds"] for r in runner.all_runs if r.get("other_cpu_seconds") is not None]
    busy = [r for r in runner.all_runs if (r.get("other_cpu_seconds") or 0) > NOISY_OTHER_CPU * r["wall_seconds"]]
    result["noise"] = {
        "other_cpu_seconds": "per run: the machine's busy CPU time during the run (/proc/stat) less "
                             "the run's own (rusage of its processes): other processes, kernel threads",
        "runs": len(others), "other_cpu_seconds_total": float(sum(others)) if others else None,
        "other_cpu_seconds_max": float(max(others)) if others else None,
        "disturbed_runs": [{"n": r["n"], "slaves": r["slaves"], "solver": r["solver"],
                            "section": r["section"], "other_cpu_seconds": r["other_cpu_seconds"],
                            "wall_seconds": r["wall_seconds"]} for r in busy],
        "disturbed_rule": f"other_cpu_seconds > {NOISY_OTHER_CPU} x the run's wall time"}
    result["runs_total"] = len(runner.all_runs)
    result["total_seconds"] = time.perf_counter() - t_start
    result["config"]["complete"] = True
    if write_outputs(PROG, result, args.json, args.png, lambda path: draw(result, path)):
        return 1
    print_summary(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
