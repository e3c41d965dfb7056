"""Scenario batches' speed: ``harmonic-plan MAP --scen FILE`` in one process and
under ``mpiexec -n 2`` and ``-n 3`` (rank 0 farming the goals to 1 and 2 slaves),
run in turn, ``--repeats`` times each, in one run so that the ratios are side by side.

    python scripts/bench_scen.py --json FILE [--map MAP] [--queries N] [--goals G] [--repeats R]

The scenario file comes from scripts/make_scen.py (den520d, 1000 queries over 50
goals by default; Moving AI's own files are not bundled).  Each run's summary gives
its queries a second over the batch (the kernels loaded before its clock starts),
its wall time as a process, and its paths' validity and length ratios.  The JSON
has each run, the medians, and the targets (issue 23): at least 50 queries a second
in one process, and ``-n 3`` at least 1.7x the queries a second of ``-n 2``."""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchlib import DEFAULT_MAPS, check_outputs, log, machine_info, write_outputs
from make_scen import make, write_scen

from controller.launch import tool
from harmonic_mpi.maps import load_map

PROG = "bench_scen"
MODES = {"one process": [], "mpiexec -n 2": ["-n", "2"], "mpiexec -n 3": ["-n", "3"]}
TARGET_QPS = 50.0
TARGET_SPEEDUP = 1.7


def run_once(map_path: Path, scen: Path, mpi: list) -> dict:
    argv = [tool("harmonic-plan"), str(map_path), "--scen", str(scen)]
    if mpi:
        argv = [tool("mpiexec"), *mpi, *argv]
    t0 = time.perf_counter()
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=900)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{PROG}: error: {' '.join(argv[-4:])} exited {proc.returncode}: "
                         f"{proc.stderr.strip()[-300:]}")
    lines = proc.stdout.splitlines()
    summary = json.loads(lines[-1])["summary"]
    return {**summary, "wall_s": round(wall, 3), "records": len(lines) - 1}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", required=True, metavar="FILE")
    ap.add_argument("--map", default=str(DEFAULT_MAPS / "den520d.map"))
    ap.add_argument("--queries", type=int, default=1000)
    ap.add_argument("--goals", type=int, default=50)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    args.png = None
    check_outputs(PROG, args)
    map_path = Path(args.map)
    if not map_path.exists():
        print(f"{PROG}: error: {map_path}: no such map (the shared Moving AI maps)", file=sys.stderr)
        return 1
    grid = load_map(map_path)
    with tempfile.TemporaryDirectory() as tmp:
        scen = Path(tmp) / f"{map_path.stem}.scen"
        write_scen(scen, map_path.name, grid.blocked.shape,
                   make(grid.blocked, args.queries, args.goals, seed=0))
        run_once(map_path, scen, [])                   # numba's cache warmed
        runs = {m: [] for m in MODES}
        for r in range(args.repeats):                  # the modes in turn: drift hits all
            for mode, mpi in MODES.items():
                runs[mode].append(run_once(map_path, scen, mpi))
                log(f"{PROG}: {mode} #{r + 1}: {runs[mode][-1]['queries_per_second']} q/s, "
                    f"wall {runs[mode][-1]['wall_s']} s")
    med = {m: {k: statistics.median(x[k] for x in rs) for k in ("queries_per_second", "wall_s")}
           for m, rs in runs.items()}
    one = med["one process"]["queries_per_second"]
    speedup = med["mpiexec -n 3"]["queries_per_second"] / med["mpiexec -n 2"]["queries_per_second"]
    valid = all(x["valid"] == x["queries"] for rs in runs.values() for x in rs)
    result = {"runs": runs, "median": med,
              "ratio": runs["one process"][0]["ratio"],
              "targets": {"one_process_qps": {"target": TARGET_QPS, "value": one, "pass": one >= TARGET_QPS},
                          "n3_over_n2": {"target": TARGET_SPEEDUP, "value": round(speedup, 3),
                                         "pass": speedup >= TARGET_SPEEDUP},
                          "every_path_valid": valid},
              "setup": {"map": str(map_path), "queries": args.queries, "goals": args.goals,
                        "repeats": args.repeats},
              "machine": machine_info()}
    return write_outputs(PROG, result, args.json, None, None)


if __name__ == "__main__":
    sys.exit(main())
