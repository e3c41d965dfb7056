"""Benchmark of the planner service (``harmonic-planner``): how long a get_command
waits while the field iterates.

    python scripts/bench_service.py --json FILE [--quick] [--map FILE]

The service runs as a subprocess on tcp://127.0.0.1:<free port> over a 512 x 512
window (the shared map AR0603SR, --resolution 0.1), with the robot and the goal far
apart, so the rbgs field needs thousands of steps; halfway through, an
add_obstacles event restarts it.  One DEALER client then sends get_command requests
back to back (10,000; --quick 2,000) and times each reply.  JSON sections:

``back_to_back``  p50/p99/max/mean latency (ms), the steps the service did meanwhile
                  (status ``sweeps`` before and after) and its rate, whether the field
                  had converged by the end, the obstacle event's own latency.
``paced``         the same for requests 2 to 8 ms apart (random), as a controller at a
                  fixed rate sends them: each lands at a random point of a step.
``no_grace``      2,000 back to back against a second service started with --grace-ms 0
                  (a step after every reply), the event halfway: what the grace buys.
``targets``       p50 <= 1 ms and p99 <= 5 ms back to back, and that the field was
                  iterating (steps > 0 and not converged at the end): pass/fail.

A benchmark, not a test: the numbers depend on the machine and on its load.
"""
from __future__ import annotations

import argparse
import random
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from benchlib import check_writable, log, write_json  # noqa: E402
from bench_solvers import DEFAULT_MAPS, machine_info  # noqa: E402
from harmonic_mpi.errors import UserError  # noqa: E402
from harmonic_mpi.service.client import PlannerClient, PlannerTimeout  # noqa: E402

PROG = "bench_service.py"
MAP = DEFAULT_MAPS / "AR0603SR.map"
RESOLUTION = 0.1
WINDOW = 512
TARGETS = {"p50_ms": 1.0, "p99_ms": 5.0}
START_TIMEOUT = 60.0


class Parser(argparse.ArgumentParser):
    def error(self, message):
        raise UserError(message)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def far_pair(blocked):
    """Free cells of the largest connected part nearest two opposite corners."""
    from harmonic_mpi.problem import components
    part = max(components(~blocked), key=lambda c: c.sum())
    ys, xs = np.nonzero(part)
    h, w = blocked.shape
    a = int(np.argmin(xs + ys))
    b = int(np.argmin((w - 1 - xs) + (h - 1 - ys)))
    return (int(xs[a]), int(ys[a])), (int(xs[b]), int(ys[b])), part


def open_spot(part, away_from, gap=40):
    """A cell whose 5 x 5 neighbourhood lies in ``part``, ``gap`` cells or more from
    every cell in ``away_from``: a 2 x 2 obstacle there cuts no corridor."""
    h, w = part.shape
    ys, xs = np.nonzero(part[2:h - 2, 2:w - 2])
    for y, x in zip(ys + 2, xs + 2):
        if part[y - 2:y + 3, x - 2:x + 3].all() and \
                all(max(abs(x - ax), abs(y - ay)) >= gap for ax, ay in away_from):
            return int(x), int(y)
    raise UserError("no open spot for the obstacle event on this map")


def world(grid, cell):
    x, y = grid.cell_to_world(*cell)
    return {"x": x, "y": y}


class Service:
    def __init__(self, map_path, extra=()):
        self.endpoint = f"tcp://127.0.0.1:{free_port()}"
        cmd = [sys.executable, "-m", "harmonic_mpi.service.server", "--bind", self.endpoint,
               "--map", str(map_path), "--resolution", str(RESOLUTION), "--window", str(WINDOW),
               *extra]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.client = PlannerClient(self.endpoint, timeout=1.0, retries=1)
        deadline = time.monotonic() + START_TIMEOUT
        while True:
            try:
                self.client.request("status")
                return
            except PlannerTimeout:
                if self.proc.poll() is not None or time.monotonic() > deadline:
                    self.close()
                    raise UserError(f"the service did not start: {self.proc.stderr.read().strip()}")

    def close(self):
        self.client.close()
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(10)


def stats(lat) -> dict:
    ms = np.asarray(lat) * 1e3
    return {"requests": len(ms), "p50_ms": float(np.percentile(ms, 50)),
            "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max()),
            "mean_ms": float(ms.mean())}


def run_requests(svc, n, pause=None, event=None):
    """n get_command requests, ``pause()`` seconds apart (None: back to back); the
    ``event`` request (kind, fields) halfway.  Latencies, steps and the last replies."""
    c = svc.client
    before = c.request("status")
    lat, nulls, event_out = [], 0, None
    t0 = time.perf_counter()
    for i in range(n):
        if event and i == n // 2:
            te = time.perf_counter()
            r = c.request(event[0], **event[1])
            event_out = {"latency_ms": (time.perf_counter() - te) * 1e3,
                         "map_version": r["map_version"], "changed": r["changed"]}
        if pause:
            time.sleep(pause())
        ts = time.perf_counter()
        r = c.request("get_command")
        lat.append(time.perf_counter() - ts)
        nulls += r["direction"] is None
    wall = time.perf_counter() - t0
    after = c.request("status")
    out = stats(lat)
    out.update(seconds=wall, sweeps=after["sweeps"] - before["sweeps"],
               sweeps_per_second=(after["sweeps"] - before["sweeps"]) / wall,
               converged_at_end=after["converged"], null_directions=nulls,
               last_level=r["level"], last_focus=r["focus"])
    if event_out:
        out["obstacle_event"] = event_out
    return out


def setup(svc, grid, start, goal):
    c = svc.client
    c.request("set_robot", theta=0.0, **world(grid, start))
    c.request("set_goal", **world(grid, goal))


def main(argv=None) -> int:
    try:
        ap = Parser(prog=PROG, description="Benchmark the planner service's get_command latency.")
        ap.add_argument("--json", required=True, metavar="FILE", help="write the results here")
        ap.add_argument("--quick", action="store_true", help="2,000 requests instead of 10,000")
        ap.add_argument("--map", default=str(MAP), help=f"a 512 x 512 or larger map (default {MAP})")
        args = ap.parse_args(argv)
        if not Path(args.map).is_file():
            raise UserError(f"--map {args.map}: not found (the shared maps folder is absent?)")
    except UserError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 1
    check_writable(PROG, args.json, "--json")
    from harmonic_mpi.maps import load_map
    grid = load_map(args.map)
    grid.resolution = RESOLUTION
    start, goal, part = far_pair(grid.blocked)
    spot = open_spot(part, [start, goal])
    n = 2000 if args.quick else 10_000
    x, y = grid.cell_to_world(*spot)        # a cell centre: the rect covers 2 x 2 cells
    d = 0.2 * RESOLUTION
    event = ("add_obstacles", {"rects": [[x - d, y - d, x + RESOLUTION + d, y + RESOLUTION + d]]})
    result = {"config": {"map": args.map, "resolution": RESOLUTION, "window": WINDOW,
                         "quick": args.quick, "robot_cell": start, "goal_cell": goal,
                         "obstacle_cell": spot, "solver": "rbgs", "levels": 3},
              "machine": machine_info()}
    try:
        log(f"service on {Path(args.map).name}, robot {start}, goal {goal} ...")
        svc = Service(args.map)
        try:
            setup(svc, grid, start, goal)
            log(f"back to back: {n} get_command ...")
            result["back_to_back"] = run_requests(svc, n, event=event)
            log("paced: 300 get_command 2-8 ms apart ...")
            rng = random.Random(0)
            result["paced"] = run_requests(svc, 300, pause=lambda: rng.uniform(0.002, 0.008))
        finally:
            svc.close()
        log("no grace: a second service with --grace-ms 0 ...")
        svc = Service(args.map, ["--grace-ms", "0"])
        try:
            setup(svc, grid, start, goal)
            # fewer: a step per request would let the field converge within 10,000
            result["no_grace"] = run_requests(svc, min(n, 2000), event=event)
        finally:
            svc.close()
    except (UserError, PlannerTimeout) as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 1
    b = result["back_to_back"]
    targets = {k: {"target": t, "measured": b[k], "pass": b[k] <= t} for k, t in TARGETS.items()}
    targets["iterating"] = {"sweeps": b["sweeps"], "converged_at_end": b["converged_at_end"],
                            "pass": b["sweeps"] > 0 and not b["converged_at_end"]}
    result["targets"] = targets
    if not write_json(PROG, result, args.json):
        return 1
    for name in ("back_to_back", "paced", "no_grace"):
        r = result[name]
        print(f"{name:12s}: {r['requests']} requests, p50 {r['p50_ms']:.3f} ms, p99 {r['p99_ms']:.3f} ms, "
              f"max {r['max_ms']:.3f} ms; {r['sweeps']} sweeps ({r['sweeps_per_second']:.0f}/s), "
              f"converged at end: {r['converged_at_end']}")
    print("targets: " + ", ".join(f"{k} {'pass' if v['pass'] else 'FAIL'}" for k, v in targets.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
