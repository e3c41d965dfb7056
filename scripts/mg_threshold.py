"""How many coarse levels to relax on the slaves: ``partition.DISTRIBUTE_ABOVE``
measured.

    python scripts/mg_threshold.py [--n 4096] [--ranks 3] [--values 256,512,1024,2048,4096,8192] --json FILE

Solves rooms(n, seed=1) (bench_scaling's multigrid map) under ``mpiexec -n RANKS``
once per threshold, the threshold set in every rank before the plan starts, and
reports per run the relaxed levels, the solve and loop seconds, seconds per cycle,
and the cycle's coarse and halo fractions; each slave's cycle by level and phase
(``HARMONIC_MG_CLOCK``) is in ``runs[].breakdown``.  The runs alternate over the
values twice, and the better of each value's two counts, so that a disturbed run
does not decide.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from scaling_common import last_json, run_cmd                      # noqa: E402
from scaling_multigrid import CLOCK_ENV, MG_CALL_TIMEOUT, MG_MPI_TIMEOUT, mg_breakdown, mg_map  # noqa: E402

WRAP = ("import sys; import harmonic_mpi.multigrid.partition as P; "
        "P.DISTRIBUTE_ABOVE = int(sys.argv[1]); from harmonic_mpi.cli.plan import main; "
        "sys.exit(main(sys.argv[2:]))")


def one(m: dict, ranks: int, above: int) -> dict:
    plan = [str(m["path"]), "--start", *map(str, m["start"]), "--goal", *map(str, m["goal"]),
            "--solver", "multigrid", "--format", "json", "--mpi-timeout", str(MG_MPI_TIMEOUT)]
    cmd = [shutil.which("mpiexec") or "mpiexec", "-n", str(ranks), sys.executable, "-c", WRAP,
           str(above), *plan]
    clock = tempfile.mkdtemp(prefix="mg-clock-")
    os.environ[CLOCK_ENV] = clock
    try:
        r = run_cmd(cmd, MG_CALL_TIMEOUT)
    finally:
        os.environ.pop(CLOCK_ENV, None)
    out = last_json(r["stdout"]) if not r["error"] else None
    if not out or "solve_seconds" not in out:
        shutil.rmtree(clock, ignore_errors=True)
        return {"distribute_above": above, "error": r["error"] or "no result JSON"}
    t = out.get("timing", {})
    rec = {"distribute_above": above, "relaxed_levels": out["decomposition"]["relaxed_levels"],
           "solve_seconds": out["solve_seconds"], "cycles": out["sweeps"],
           "seconds_per_cycle": t.get("sweep_seconds"), "coarse_fraction": t.get("coarse_fraction"),
           "halo_fraction": t.get("halo_fraction"), "rows": out["decomposition"].get("rows"),
           "wall_seconds": r["wall_seconds"], "other_cpu_seconds": r.get("other_cpu_seconds")}
    rec["breakdown"] = mg_breakdown(clock, out["sweeps"])
    shutil.rmtree(clock, ignore_errors=True)
    return rec


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Measure partition.DISTRIBUTE_ABOVE.")
    ap.add_argument("--n", type=int, default=4096)
    ap.add_argument("--ranks", type=int, default=3)
    ap.add_argument("--values", default="256,512,1024,2048,4096,8192")
    ap.add_argument("--json", required=True)
    a = ap.parse_args(argv)
    values = [int(v) for v in a.values.split(",")]
    tmp = Path(tempfile.mkdtemp(prefix="mg-threshold-"))
    m = mg_map(tmp, a.n)
    one(m, a.ranks, values[0])                    # numba's cache and the page cache
    runs = []
    for _ in range(2):
        for v in values:
            rec = one(m, a.ranks, v)
            runs.append(rec)
            print(json.dumps({k: rec.get(k) for k in ("distribute_above", "relaxed_levels", "solve_seconds",
                                                       "seconds_per_cycle", "coarse_fraction", "rows",
                                                       "error")}), flush=True)
    best = {}
    for r in runs:
        if "error" not in r and (r["distribute_above"] not in best
                                 or r["solve_seconds"] < best[r["distribute_above"]]["solve_seconds"]):
            best[r["distribute_above"]] = r
    summary = [{k: best[v][k] for k in ("distribute_above", "relaxed_levels", "solve_seconds",
                                         "seconds_per_cycle", "coarse_fraction", "halo_fraction")}
               for v in values if v in best]
    Path(a.json).write_text(json.dumps({"n": a.n, "ranks": a.ranks, "map": m["path"].name,
                                        "best_of_two": summary, "runs": runs}, indent=1))
    for s in summary:
        print(s)
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
