"""bench_scaling's ``figure6`` and ``figure5`` sections: ``mpiexec -n S+1 harmonic-plan``
on open n x n rooms (``Runner``), the time of one sweep against the number of slaves
(the paper's Figure 6), and the time per sweep, sweeps to converge and total time
against n (its Figure 5)."""
from __future__ import annotations

import math
import os
import shutil
from pathlib import Path

import numpy as np

from benchlib import log
from scaling_common import CALL_TIMEOUT, TOL, fmt, last_json, run_cmd, tail

FIG6_SIZES = [60, 75, 100, 120, 150, 300, 1024, 2048, 4096]
FIG6_SIZES_QUICK = [60, 150, 300, 1024, 2048]
FIG6_SLAVES = [1, 2, 3]
FIG6_SOLVER = "rbgs"
TARGET_N = 2048                            # also run with jacobi
K_MIN, K_MAX = 20, 3000
REPEATS = 2
C_GUESS = 40e-9                            # s per cell per sweep, before any measurement
SWEEP_OVERHEAD_GUESS = 20e-6               # s per sweep (exchanges, reductions)

FIG5_SIZES = [35, 60, 75, 100, 120, 150, 200]
FIG5_MAX_N_QUICK = 120
FIG5_PER_SWEEP_MAX_N = 300
FIG5_JACOBI_CAP_SECONDS = 60.0
FIG5_JACOBI_CAP_SECONDS_QUICK = 20.0
FIG5_MAX_SWEEPS = 200_000
PAPER_FIG5 = [
    {"n": 35, "total_seconds": 2.0, "bound": "upper", "note": "35x35 converged in under 2 s"},
    {"n": 200, "total_seconds": 300.0, "bound": "about", "note": "200x200 about 300 s total"},
]
PAPER_SETUP = "a network of SPARC workstations with PVM, 1996"


# ---------------------------------------------------------------------------- distributed runs

class Runner:
    """Launches ``mpiexec -n S+1 harmonic-plan`` on open n x n rooms."""

    def __init__(self, tmp: Path, cores: int):
        self.tmp = tmp
        self.cores = cores
        self.mpiexec = shutil.which("mpiexec")
        self.plan = shutil.which("harmonic-plan")
        self.maps = {}
        self.all_runs = []                         # every run, for the master-CPU target

    def room(self, n: int) -> Path:
        if n not in self.maps:
            p = self.tmp / f"room{n}.npy"
            np.save(p, np.zeros((n, n), dtype=bool))
            self.maps[n] = p
        return self.maps[n]

    def run(self, n: int, slaves: int, solver: str, sweeps: int, tag: str) -> dict:
        cmd = [self.mpiexec, "-n", slaves + 1, self.plan, self.room(n), "--start", 1, 1,
               "--goal", n // 2, n // 2, "--solver", solver, "--tol", 0, "--max-sweeps", sweeps,
               "--estimate", "flat"]
        load = os.getloadavg()[0]
        r = run_cmd(cmd)
        rec = {"n": n, "slaves": slaves, "ranks": slaves + 1, "solver": solver, "max_sweeps": sweeps,
               "oversubscribed": slaves + 1 > self.cores, "slaves_exceed_cores": slaves > self.cores,
               "exit_status": r["returncode"], "wall_seconds": r["wall_seconds"], "section": tag,
               "loadavg_1min_before": load, "cpu_seconds": r.get("cpu_seconds"),
               "other_cpu_seconds": r.get("other_cpu_seconds"), "steal_seconds": r.get("steal_seconds")}
        out = last_json(r["stdout"]) if not r["error"] else None
        timing = (out or {}).get("timing")
        if r["error"] or not timing or r["returncode"] not in (0, 3):
            why = r["error"] or (f"exit status {r['returncode']}" if r["returncode"] not in (0, 3)
                                 else "no timing in the JSON on stdout")
            rec["error"] = why
            rec["stderr_tail"] = tail(r["stderr"])
            rec["stdout_tail"] = tail(r["stdout"], 300)
            log(f"    n={n} S={slaves} {solver}: FAILED ({why})")
        else:
            rec.update(sweeps=out.get("sweeps"), sweep_seconds=timing["sweep_seconds"],
                       halo_fraction=timing["halo_fraction"],
                       master_cpu_fraction=timing["master_cpu_fraction"],
                       master_wall_seconds=timing["master_wall_seconds"],
                       loop_seconds=timing["sweep_seconds"] * (out.get("sweeps") or 0),
                       solve_seconds=out.get("solve_seconds"),
                       reported_ranks=out.get("ranks"),
                       decomposition_rows=(out.get("decomposition") or {}).get("rows"))
            odd = []
            if out.get("ranks") != slaves + 1:
                odd.append(f"JSON says {out.get('ranks')} ranks")
            if out.get("sweeps") != sweeps:
                odd.append(f"ran {out.get('sweeps')} sweeps, asked {sweeps}")
            if odd:
                rec["warning"] = "; ".join(odd)
                log(f"    n={n} S={slaves} {solver}: warning: {rec['warning']}")
        self.all_runs.append(rec)
        return rec


def clamp_k(seconds_target: float, per_sweep: float) -> int:
    if not per_sweep or per_sweep <= 0 or not math.isfinite(per_sweep):
        return K_MIN
    return int(min(K_MAX, max(K_MIN, round(seconds_target / per_sweep))))


def measure_curve(runner: Runner, n: int, solver: str, slaves_list, target: float, reps: int,
                  c_est: float, tag: str, before=None) -> list:
    """Every S of one (n, solver), ``reps`` times (interleaved), K chosen so that each loop
    lasts about ``target`` seconds; keeps the faster run of each S.  ``before``: the points
    of the previous n (same solver), whose per-sweep time at the same S also bounds the
    estimate (an oversubscribed S can be far slower than S - 1)."""
    runs = {s: [] for s in slaves_list}
    for rep in range(reps):
        prev = None                                 # the per-sweep time of the previous S, this rep
        for s in slaves_list:
            done = [r for r in runs[s] if "sweep_seconds" in r]
            if done:
                est = min(r["sweep_seconds"] for r in done)
            elif prev is not None:
                est = prev
                old = next((p for p in before or [] if p["slaves"] == s and "sweep_seconds" in p), None)
                if old:
                    est = max(est, old["sweep_seconds"])
            else:
                est = c_est * n * n + SWEEP_OVERHEAD_GUESS
            k = clamp_k(target, est)
            r = runner.run(n, s, solver, k, tag)
            r["repeat"] = rep + 1
            runs[s].append(r)
            if "sweep_seconds" in r:
                prev = r["sweep_seconds"]
                log(f"    n={n:5d} S={s} {solver:6s} rep {rep + 1}: K={k:5d}  "
                    f"{r['sweep_seconds'] * 1e3:9.4f} ms/sweep  halo {r['halo_fraction']:.3f}  "
                    f"master cpu {r['master_cpu_fraction']:.3f}  loop {r['loop_seconds']:.2f}s  "
                    f"wall {r['wall_seconds']:.1f}s  other cpu {fmt(r['other_cpu_seconds'], '.2f')}s")
    points = []
    for s in slaves_list:
        good = [r for r in runs[s] if "sweep_seconds" in r]
        best = min(good, key=lambda r: r["sweep_seconds"]) if good else None
        pt = {"n": n, "solver": solver, "slaves": s, "ranks": s + 1,
              "oversubscribed": s + 1 > runner.cores, "slaves_exceed_cores": s > runner.cores,
              "runs": runs[s]}
        if best is None:
            pt["error"] = "; ".join(r.get("error", "?") for r in runs[s])
        else:
            pt.update(sweep_seconds=best["sweep_seconds"], halo_fraction=best["halo_fraction"],
                      master_cpu_fraction=best["master_cpu_fraction"], sweeps=best["sweeps"],
                      kept_repeat=best["repeat"],
                      spread=(max(r["sweep_seconds"] for r in good) / best["sweep_seconds"] - 1
                              if len(good) > 1 else None))
        points.append(pt)
    base = next((p for p in points if p["slaves"] == 1 and "sweep_seconds" in p), None)
    for p in points:
        p["speedup_vs_1"] = (base["sweep_seconds"] / p["sweep_seconds"]
                             if base and "sweep_seconds" in p else None)
    return points


def bench_figure6(runner: Runner, sizes, target: float) -> dict:
    c_est = C_GUESS
    points, last = [], None
    for n in sizes:
        pts = measure_curve(runner, n, FIG6_SOLVER, FIG6_SLAVES, target, REPEATS, c_est, "figure6", last)
        points += pts
        last = pts
        one = next((p for p in pts if p["slaves"] == 1 and "sweep_seconds" in p), None)
        if one:
            c_est = one["sweep_seconds"] / (n * n)   # includes the per-sweep overhead: an upper bound
        if n == TARGET_N:
            points += measure_curve(runner, n, "jacobi", FIG6_SLAVES, target, REPEATS,
                                    0.7 * c_est, "figure6")
    return {"solver": FIG6_SOLVER, "extra": f"jacobi at n = {TARGET_N} (for the targets)",
            "sizes": sizes, "slaves": FIG6_SLAVES, "cores": runner.cores,
            "room": "open n x n room (numpy .npy, nothing blocked), start (1, 1), goal (n//2, n//2)",
            "command": "mpiexec -n S+1 harmonic-plan ROOM.npy --start 1 1 --goal n//2 n//2 "
                       "--solver SOLVER --tol 0 --max-sweeps K --estimate flat (strips, check every 8)",
            "sweep_seconds": "the slowest slave's loop time / sweeps (the CLI's timing.sweep_seconds)",
            "target_loop_seconds": target, "k_range": [K_MIN, K_MAX],
            "k_choice": "first run of S=1 from an estimate (40 ns/cell, then the last n's S=1 per-cell "
                        "time); a first run of S>1 from the larger of the previous S's per-sweep time "
                        "and this S's at the previous n; a second run from its first run",
            "repeats": REPEATS,
            "kept": f"each (n, S) point run {REPEATS} times (interleaved over S); the faster run "
                    "(lower sweep_seconds) is kept, both are listed under runs",
            "oversubscribed": "S + 1 > cores (the master is a rank too, though it mostly sleeps)",
            "slaves_exceed_cores": "S > cores",
            "timeout_seconds_per_call": CALL_TIMEOUT, "points": points}


def fig6_point(fig6, n, s, solver=FIG6_SOLVER):
    for p in fig6["points"]:
        if p["n"] == n and p["slaves"] == s and p["solver"] == solver and "sweep_seconds" in p:
            return p
    return None


# ---------------------------------------------------------------------------- figure 5

def open_room(n: int):
    from harmonic_mpi.problem import Problem
    return Problem.build(np.zeros((n, n), dtype=bool), [(n // 2, n // 2)])


def jacobi_to_convergence(n: int, time_cap: float) -> dict:
    """Single-process Jacobi from a flat start to TOL, capped at about ``time_cap`` s."""
    from harmonic_mpi.solvers import solve
    p = open_room(n)
    probe = solve(p, "jacobi", estimate="flat", tol=TOL, max_sweeps=200)
    if probe.converged:
        res, cap = probe, 200
    else:
        per = probe.seconds / max(probe.sweeps, 1)
        cap = int(min(FIG5_MAX_SWEEPS, max(200, time_cap / per)))
        res = solve(p, "jacobi", estimate="flat", tol=TOL, max_sweeps=cap)
    return {"sweeps": res.sweeps, "seconds": res.seconds, "converged": bool(res.converged),
            "residual": res.residual, "sweep_cap": cap,
            "capped_by": None if res.converged else
            ("time" if cap < FIG5_MAX_SWEEPS else "sweeps"),
            "seconds_per_sweep": res.seconds / max(res.sweeps, 1)}


def bench_figure5(runner: Runner, fig6, sizes, time_cap, target: float, jacobi_target: float) -> dict:
    from harmonic_mpi.solvers import solve
    solve(open_room(12), "jacobi", estimate="flat", tol=TOL, max_sweeps=50)   # numba warm-up
    fig6_small = [n for n in fig6["sizes"] if n <= FIG5_PER_SWEEP_MAX_N]
    all_n = sorted(set(sizes) | set(fig6_small))
    c_est = C_GUESS
    one = fig6_point(fig6, max(fig6_small) if fig6_small else 0, 1)
    if one:
        c_est = one["sweep_seconds"] / one["n"] ** 2
    extra_rbgs, extra_jacobi, rows = [], [], []
    for n in all_n:
        row = {"n": n}
        log(f"  figure 5 n={n}")
        # time per sweep, rbgs, S = 1 and 2: from figure 6, or measured here
        per = {}
        src = "figure6"
        if all(fig6_point(fig6, n, s) for s in (1, 2)):
            for s in (1, 2):
                per[s] = fig6_point(fig6, n, s)["sweep_seconds"]
        else:
            src = "measured here (n not in figure 6)"
            pts = measure_curve(runner, n, FIG6_SOLVER, [1, 2], target, REPEATS, c_est, "figure5")
            extra_rbgs += pts
            for p in pts:
                per[p["slaves"]] = p.get("sweep_seconds")
        row["rbgs_seconds_per_sweep"] = {"S1": per.get(1), "S2": per.get(2), "source": src}
        if n in sizes:
            j = jacobi_to_convergence(n, time_cap)
            row["jacobi_single_process"] = j
            log(f"    jacobi single process: {j['sweeps']} sweeps, {j['seconds']:.2f} s"
                f"{'' if j['converged'] else ' (capped: not converged)'}")
            # distributed Jacobi per-sweep time (one run per S): the same iteration as the count
            pts = measure_curve(runner, n, "jacobi", [1, 2], jacobi_target, 1, 0.7 * c_est, "figure5")
            extra_jacobi += pts
            jper = {p["slaves"]: p.get("sweep_seconds") for p in pts}
            row["jacobi_seconds_per_sweep"] = {"S1": jper.get(1), "S2": jper.get(2),
                                               "source": "measured here, one run per S"}
            sw = j["sweeps"]
            row["total_seconds"] = {
                "S1": sw * per[1] if per.get(1) else None,
                "S2": sw * per[2] if per.get(2) else None,
                "jacobi_timed_S1": sw * jper[1] if jper.get(1) else None,
                "jacobi_timed_S2": sw * jper[2] if jper.get(2) else None,
                "single_process_jacobi": j["seconds"],
                "lower_bound": not j["converged"]}
        rows.append(row)
    return {"room": "open n x n room, start (1, 1), goal (n//2, n//2)",
            "sweeps": f"single-process Jacobi from a flat start to a log-residual of {TOL:g}, "
                      f"capped at about {time_cap:g} s per n (converged false when capped)",
            "time_per_sweep": f"rbgs sweep time at S=1 and S=2 from figure 6 where n matches "
                              f"(n <= {FIG5_PER_SWEEP_MAX_N}), else measured here the same way",
            "total": "total_seconds.S1/S2 = Jacobi sweeps x rbgs time per sweep (as figure 6 times "
                     "rbgs); jacobi_timed_S1/S2 = Jacobi sweeps x the distributed Jacobi time per "
                     "sweep (the same iteration as the count); single_process_jacobi = the "
                     "measured single-process solve",
            "paper": PAPER_FIG5, "paper_setup": PAPER_SETUP, "sizes_converged": sizes,
            "points": rows, "extra_runs": {"rbgs": extra_rbgs, "jacobi": extra_jacobi}}
