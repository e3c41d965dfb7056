"""bench_scaling's ``levels`` section: how the anytime levels share the slaves,
``harmonic-plan --levels 3`` under mpiexec with ``--level-ranks shared`` against
``split`` on shared maps: seconds until each level converges."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from benchlib import log
from scaling_common import TOL, last_json, run_cmd, tail
from scaling_relaxation import Runner

LEVEL_MAPS = ["den520d", "AR0603SR"]
LEVEL_MAPS_QUICK = ["den520d"]
LEVEL_SLAVES = [2, 3]
LEVEL_COUNT = 3


def level_endpoints(path: Path, seed: int = 7, min_dist: float = 150.0):
    """Start and goal in the largest free component, at least ``min_dist`` apart."""
    from harmonic_mpi.maps import load_map
    from harmonic_mpi.problem import components
    b = load_map(path).blocked
    comp = max(components(~b), key=lambda c: c.sum())
    cells = np.argwhere(comp)
    rng = np.random.default_rng(seed)
    for _ in range(1000):
        (y0, x0), (y1, x1) = cells[rng.choice(len(cells), 2, replace=False)]
        if math.hypot(x1 - x0, y1 - y0) >= min_dist:
            return (int(x0), int(y0)), (int(x1), int(y1))
    raise ValueError(f"{path.name}: no two cells {min_dist} apart")


def bench_levels(runner: Runner, maps_dir: Path, names, reps: int) -> dict:
    """--levels 3 under mpiexec with each way of sharing the slaves."""
    out = {"levels": LEVEL_COUNT, "solver": "rbgs", "tol": TOL, "estimate": "corridor",
           "note": "seconds: from the slaves' first sweep until the level converged (the "
                   "slowest slave holding it); best of the repeats by the finest level's time; "
                   "finest_over_coarsest_seconds >= 1: the coarse level steers first",
           "runs": [], "skipped": []}
    for name in names:
        path = maps_dir / f"{name}.map"
        if not path.exists():
            out["skipped"].append(f"{name}: not in {maps_dir}")
            continue
        start, goal = level_endpoints(path)
        for slaves in LEVEL_SLAVES:
            for sharing in ("shared", "split"):
                best = None
                for _ in range(reps):
                    cmd = [runner.mpiexec, "-n", slaves + 1, runner.plan, path, "--start", *start,
                           "--goal", *goal, "--solver", "rbgs", "--levels", LEVEL_COUNT,
                           "--level-ranks", sharing, "--tol", TOL, "--mpi-timeout", 120]
                    r = run_cmd(cmd)
                    res = last_json(r["stdout"]) if not r["error"] else None
                    if not res or "levels" not in res:
                        rec = {"error": r["error"] or f"exit status {r['returncode']}",
                               "stderr_tail": tail(r["stderr"])}
                    else:
                        rec = {"levels": [{k: lv[k] for k in ("factor", "shape", "sweeps", "converged",
                                                               "seconds", "ranks")}
                                          for lv in res["levels"]],
                               "solve_seconds": res["solve_seconds"], "arrived": res["arrived"]}
                        rec["finest_over_coarsest_seconds"] = (rec["levels"][0]["seconds"]
                                                               / max(rec["levels"][-1]["seconds"], 1e-12))
                    if best is None or ("error" not in rec and ("error" in best or
                                        rec["levels"][0]["seconds"] < best["levels"][0]["seconds"])):
                        best = rec
                best.update(map=name, start=list(start), goal=list(goal), slaves=slaves,
                            sharing=sharing, oversubscribed=slaves + 1 > runner.cores,
                            slaves_exceed_cores=slaves > runner.cores)
                out["runs"].append(best)
                if "error" in best:
                    log(f"    {name} S={slaves} {sharing}: FAILED ({best['error']})")
                else:
                    secs = " ".join(f"L{k} {lv['seconds']:.3f}s/{lv['sweeps']}"
                                    for k, lv in enumerate(best["levels"]))
                    log(f"    {name} S={slaves} {sharing:6s}: {secs}  "
                        f"finest/coarsest {best['finest_over_coarsest_seconds']:.2f}")
    out["comparison"] = []
    for name in names:
        for slaves in LEVEL_SLAVES:
            pair = {m: next((r for r in out["runs"] if r["map"] == name and r["slaves"] == slaves
                             and r["sharing"] == m and "error" not in r), None) for m in ("shared", "split")}
            if pair["shared"] and pair["split"]:
                sh, sp = pair["shared"]["levels"], pair["split"]["levels"]
                out["comparison"].append({
                    "map": name, "slaves": slaves,
                    "finest_split_over_shared": sp[0]["seconds"] / max(sh[0]["seconds"], 1e-12),
                    "coarsest_split_over_shared": sp[-1]["seconds"] / max(sh[-1]["seconds"], 1e-12)})
    return out
