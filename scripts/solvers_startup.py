"""bench_solvers' ``startup`` section: the seconds ``python -X importtime`` gives
``import harmonic_mpi.cli.plan``, the wall time and peak RSS of a ``harmonic-plan``
subprocess on a 256 x 256 map with warm kernel caches, the time a
``harmonic-planner`` takes to serve, and the time to answer a start that is not
connected to the goal."""
from __future__ import annotations

import math
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from solvers_maps import largest_component

STARTUP_IMPORT_TARGET_S = 0.3       # import harmonic_mpi.cli.plan
STARTUP_PLAN_TARGET_S = 0.5         # harmonic-plan on a 256 x 256 map, wall, warm caches
STARTUP_RSS_TARGET_MB = 120.0       # ... and its peak resident memory
SERVING_TARGET_S = 1.5              # harmonic-planner on the office map: its "serving" line, warm
STARTUP_MAP = "Berlin_1_256"        # else a generated 256 x 256 map
STARTUP_RUNS = 5
UNREACHABLE_TARGET_S = 1.0          # plan() answers an unconnected start (was a test's check)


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
    walls, solves, rss = [], [], []
    for n in range(runs + 1):
        t0 = time.perf_counter()
        code, out, err, peak_mb = _run_measured(cmd)
        wall = time.perf_counter() - t0
        if code != 0:
            raise RuntimeError(f"harmonic-plan exit {code}: {err.strip()[-300:]}")
        if n:                                   # the first run warms the caches
            walls.append(wall)
            solves.append(json.loads(out)["solve_seconds"])
            rss.append(peak_mb)
    return {"runs": runs, "wall_min_seconds": min(walls), "wall_median_seconds": statistics.median(walls),
            "solve_seconds_median": statistics.median(solves), "peak_rss_mb_max": max(rss)}


def _run_measured(cmd, timeout: float = 300.0):
    """(exit status, stdout, stderr, peak RSS in MB) of one process, its own RSS from
    wait4 (not the largest of every child this process has had)."""
    import subprocess
    import threading
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=_tree_env())
    err = []
    reader = threading.Thread(target=lambda: err.append(proc.stderr.read()), daemon=True)
    reader.start()
    timer = threading.Timer(timeout, proc.kill)
    timer.start()
    try:
        out = proc.stdout.read()
        _, status, usage = os.wait4(proc.pid, 0)
    finally:
        timer.cancel()
    reader.join(10)
    proc.returncode = os.waitstatus_to_exitcode(status)
    return proc.returncode, out, "".join(err), usage.ru_maxrss / 1024.0


def serving_seconds(runs: int = STARTUP_RUNS) -> dict:
    """Seconds from starting ``harmonic-planner`` on the bundled office map (port 0) to
    its ``serving`` line on stderr, after one start that warms the caches; each
    planner is stopped with SIGTERM once it serves."""
    import subprocess
    office = Path(__file__).resolve().parents[1] / "harmonic_mpi" / "data" / "office.map"
    cmd = [sys.executable, "-m", "harmonic_mpi.cli.serve", "--bind", "tcp://127.0.0.1:0", "--map", str(office)]
    walls = []
    for n in range(runs + 1):
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                env=_tree_env())
        try:
            line = proc.stderr.readline()        # the first line: serving, or the error
            wall = time.perf_counter() - t0
        finally:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        if "serving" not in line:
            raise RuntimeError(f"harmonic-planner did not serve: {line.strip()[-300:]}")
        if n:
            walls.append(wall)
    return {"map": office.name, "runs": runs, "serving_min_seconds": min(walls),
            "serving_median_seconds": statistics.median(walls)}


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
    serving = serving_seconds()
    plan.update(map=name, start=list(start), goal=list(goal))
    return {"import": imp, "plan_256": plan, "planner_serving": serving,
            "unreachable_plan_seconds": unreachable_seconds(),
            "targets": {"import_seconds_max": STARTUP_IMPORT_TARGET_S,
                        "plan_peak_rss_mb_max": STARTUP_RSS_TARGET_MB,
                        "rss_pass": plan["peak_rss_mb_max"] <= STARTUP_RSS_TARGET_MB,
                        "import_pass": imp["min_seconds"] <= STARTUP_IMPORT_TARGET_S,
                        "serving_seconds_max": SERVING_TARGET_S,
                        "serving_pass": serving["serving_median_seconds"] <= SERVING_TARGET_S,
                        "plan_wall_seconds_max": STARTUP_PLAN_TARGET_S,
                        "plan_pass": plan["wall_median_seconds"] <= STARTUP_PLAN_TARGET_S}}


if __name__ == "__main__":       # the section alone: python scripts/solvers_startup.py [--json F]
    import argparse
    import json
    ap = argparse.ArgumentParser(prog="solvers_startup.py", description="bench_solvers' startup section alone")
    ap.add_argument("--maps", type=Path, default=Path(__file__).resolve().parents[2] / "shared" / "maps" / "movingai")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    text = json.dumps(bench_startup(a.maps), indent=1)
    if a.json:
        a.json.write_text(text + "\n")
    print(text)
