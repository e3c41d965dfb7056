"""Benchmark of the planner service (``harmonic-planner``): how long a get_command
waits while the field iterates, and whether the whole SPOTT control loop keeps its
10 Hz deadlines.

    python scripts/bench_service.py --json FILE [--quick] [--map FILE]
                                    [--loop-seconds S] [--ranks P] [--skip-loop | --only-loop | --only-view]

The service runs as a subprocess on tcp://127.0.0.1:<free port> over a 512 x 512
window (the shared map AR0603SR, --resolution 0.1), with the robot and the goal far
apart, so the rbgs field needs thousands of steps; halfway through, an
add_obstacles event restarts it.  One DEALER client then sends get_command requests
back to back (10,000; --quick 2,000) and times each reply.  JSON sections:

``back_to_back``  p50/p99/max/mean latency (ms), the steps the service did meanwhile
                  (status ``sweeps`` before and after) and its rate, whether the field
                  had converged by the end, the obstacle event's own latency, and
                  ``while_iterating``: the same statistics over the replies that said
                  ``converged: false``.
``paced``         the same for requests 2 to 8 ms apart (random), as a controller at a
                  fixed rate sends them: each lands at a random point of a step.
``no_grace``      2,000 back to back against a second service started with --grace-ms 0
                  (a step after every reply), the event halfway: what the grace buys.
``mpi_back_to_back``, ``mpi_paced``  with --ranks P >= 2: the same against
                  ``mpiexec -n P harmonic-planner --solver rbgs`` (rank 0 serves, the
                  slaves relax; each get_command asks the slaves for the cells around the
                  robot, answered after their sweep in progress).
``control_loop``  the real loop: ``spott-demo --json`` (planner, robot, radio link,
                  controller as processes, on the bundled demo floor) driven again and
                  again, alternately (1, 6) -> (18, 3) and back, seed = drive number,
                  until the controllers' loop time adds up to --loop-seconds (default
                  300; --quick 30).  Per drive: seconds, reached, deadline_misses,
                  ticks, commands, exit status; the totals and the miss rate.  A miss is
                  a controller tick that starts more than half a period (50 ms at
                  10 Hz) after its deadline (controller/main.py, ``run``); the ticks
                  skipped after a stall are not run and not counted.
``targets``       p50 <= 1 ms and p99 <= 5 ms back to back, and that the field was
                  iterating (steps > 0 and not converged at the end); deadline_misses
                  == 0 over the control loop: pass/fail.  --skip-loop leaves out the
                  control loop, --only-loop everything else.

``view``          --only-view, alone: the live view's and the recording's costs on the
                  demo's drive under spott-demo --ranks P (default 3), plain, --view
                  with a page in headless chromium, and --record, alternating
                  (scripts/view_section.py): the page's first paint, frame rate and
                  latency, the planner rank 0's added CPU, the controller's deadline
                  misses and tick time, the MCAP's size.

A benchmark, not a test: the numbers depend on the machine and on its load.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchlib import DEFAULT_MAPS, check_writable, log, machine_info, write_json
from controller.launch import LaunchError, start_planner
from harmonic_mpi.errors import UserError
from harmonic_mpi.service.client import PlannerTimeout

ROOT = Path(__file__).resolve().parents[1]      # the demo's drives run from the checkout

PROG = "bench_service.py"
MAP = DEFAULT_MAPS / "AR0603SR.map"
RESOLUTION = 0.1
WINDOW = 512
TARGETS = {"p50_ms": 1.0, "p99_ms": 5.0}
START_TIMEOUT = 60.0
LOOP_RATE_HZ = 10.0                 # spott-controller's default --rate, which the demo keeps
LOOP_SECONDS, QUICK_LOOP_SECONDS = 300.0, 30.0
DRIVES = (((1.0, 6.0, 0.0), (18.0, 3.0)), ((18.0, 3.0, math.pi), (1.0, 6.0)))
DRIVE_TIMEOUT = 180.0               # the demo's --timeout for each drive (its default)
DRIVE_WALL = DRIVE_TIMEOUT + 30 + 4 * 30 + 60   # the demo's own limits, plus shutdown
MIN_DRIVE_SECONDS = 20.0            # bounds the number of drives: S / this + 2


class Parser(argparse.ArgumentParser):
    def error(self, message):
        raise UserError(message)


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


@contextlib.contextmanager
def service(map_path, extra=(), ranks=1):
    """A client of harmonic-planner on the map's window, serving; stopped at the end."""
    planner = start_planner(["--map", map_path, "--resolution", RESOLUTION, "--window", WINDOW,
                             *extra], ranks=ranks, timeout=START_TIMEOUT, prog=PROG)
    try:
        with planner.client(timeout=1.0, retries=1) as client:
            yield client
    finally:
        planner.stop()


def stats(lat) -> dict:
    ms = np.asarray(lat) * 1e3
    return {"requests": len(ms), "p50_ms": float(np.percentile(ms, 50)),
            "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max()),
            "mean_ms": float(ms.mean())}


def run_requests(c, n, pause=None, event=None):
    """n get_command requests from client ``c``, ``pause()`` seconds apart (None: back
    to back); the ``event`` request (kind, fields) halfway.  Latencies, steps and the
    last replies."""
    before = c.request("status")
    lat, nulls, event_out, unconverged = [], 0, None, []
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
        if not r["converged"]:
            unconverged.append(lat[-1])
    wall = time.perf_counter() - t0
    after = c.request("status")
    out = stats(lat)
    out.update(seconds=wall, sweeps=after["sweeps"] - before["sweeps"],
               sweeps_per_second=(after["sweeps"] - before["sweeps"]) / wall,
               converged_at_end=after["converged"], null_directions=nulls,
               last_level=r["level"], last_focus=r["focus"])
    if event_out:
        out["obstacle_event"] = event_out
    # the replies while the field had not converged (all of them, if it never did)
    out["while_iterating"] = stats(unconverged) if unconverged else None
    return out


def setup(c, grid, start, goal):
    c.request("set_robot", theta=0.0, **world(grid, start))
    c.request("set_goal", **world(grid, goal))


def _demo_error(stderr: str, rc: int) -> str:
    lines = [s for s in stderr.splitlines() if s.strip()]
    errs = [s for s in lines if "error:" in s]
    return (errs or lines or [f"exit status {rc}"])[-1].strip().removeprefix("spott-demo: error: ")


def run_drive(i, ranks, tmp):
    """Drive i + 1: one ``spott-demo --json`` run, the i-th of the alternation; its record."""
    start, goal = DRIVES[i % len(DRIVES)]
    out = Path(tmp) / f"drive{i}.json"
    cmd = [sys.executable, "-m", "controller.demo", "--start", *map(repr, start),
           "--goal", *map(repr, goal), "--seed", str(i), "--ranks", str(ranks),
           "--timeout", repr(DRIVE_TIMEOUT), "--json", str(out)]
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.pop("DISPLAY", None)
    t0 = time.monotonic()
    p = subprocess.Popen(cmd, cwd=ROOT, env=env, stdin=subprocess.DEVNULL,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _, stderr = p.communicate(timeout=DRIVE_WALL)
    except BaseException as e:          # timeout or Ctrl-C: the demo stops its processes
        p.send_signal(signal.SIGTERM)
        try:
            p.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()
            p.communicate()
        if isinstance(e, subprocess.TimeoutExpired):
            raise UserError(f"drive {i + 1}: spott-demo did not finish within {DRIVE_WALL:g} s") from None
        raise
    wall = time.monotonic() - t0
    if p.returncode not in (0, 3) or not out.is_file():
        raise UserError(f"drive {i + 1}: spott-demo exited with status {p.returncode}: "
                        f"{_demo_error(stderr, p.returncode)}")
    s = json.loads(out.read_text())
    missing = [k for k in ("deadline_misses", "ticks") if k not in s]
    if missing:
        raise UserError(f"drive {i + 1}: the demo's JSON has no {', '.join(missing)}")
    return {"drive": i + 1, "start": list(start), "goal": list(goal), "seed": i, "exit": p.returncode,
            "reached": s["reached"], "seconds": s["seconds"], "ticks": s["ticks"],
            "deadline_misses": s["deadline_misses"], "commands": s["commands"],
            "distance_m": s["distance_m"], "collisions": s["collisions"],
            "replans": s["replans"], "wall_seconds": wall}


def run_loop(seconds, ranks):
    """Consecutive drives until the controllers' loop time reaches ``seconds``."""
    drives, total = [], 0.0
    max_drives = int(seconds // MIN_DRIVE_SECONDS) + 2
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="bench_service-") as tmp:
        while total < seconds:
            if len(drives) >= max_drives:
                raise UserError(f"control loop: {len(drives)} drives gave only {total:.1f} s "
                                f"of loop time (drives shorter than {MIN_DRIVE_SECONDS:g} s?)")
            i = len(drives)
            start, goal = DRIVES[i % len(DRIVES)]
            log(f"control loop: drive {i + 1}, {start[:2]} -> {goal}, {total:.0f} of {seconds:g} s ...")
            d = run_drive(i, ranks, tmp)
            log(f"  {'reached' if d['reached'] else 'NOT reached'} in {d['seconds']:.1f} s, "
                f"{d['ticks']} ticks, {d['deadline_misses']} deadline misses")
            drives.append(d)
            total += d["seconds"]
    ticks = sum(d["ticks"] for d in drives)
    misses = sum(d["deadline_misses"] for d in drives)
    period = 1.0 / LOOP_RATE_HZ
    return {"rate_hz": LOOP_RATE_HZ, "period_s": period, "miss_threshold_s": period / 2,
            "miss_definition": "a controller tick that starts more than half a period after "
                               "its deadline (controller/main.py run()); the ticks skipped "
                               "after a stall are neither run nor counted",
            "target_seconds": seconds, "ranks": ranks, "drives": drives,
            "drive_count": len(drives), "seconds": total, "ticks": ticks,
            "deadline_misses": misses, "miss_rate": misses / ticks if ticks else None,
            "commands": sum(d["commands"] for d in drives),
            "reached_all": all(d["reached"] for d in drives),
            "wall_seconds": time.monotonic() - t0}


def service_benchmark(args, result) -> None:
    """The get_command latency sections (back_to_back, paced, no_grace) into ``result``."""
    from harmonic_mpi.maps import load_map
    grid = load_map(args.map)
    grid.resolution = RESOLUTION
    start, goal, part = far_pair(grid.blocked)
    spot = open_spot(part, [start, goal])
    n = 2000 if args.quick else 10_000
    x, y = grid.cell_to_world(*spot)        # a cell centre: the rect covers 2 x 2 cells
    d = 0.2 * RESOLUTION
    event = ("add_obstacles", {"rects": [[x - d, y - d, x + RESOLUTION + d, y + RESOLUTION + d]]})
    result["config"].update(map=args.map, resolution=RESOLUTION, window=WINDOW,
                            robot_cell=start, goal_cell=goal, obstacle_cell=spot,
                            solver="rbgs", levels=3)
    log(f"service on {Path(args.map).name}, robot {start}, goal {goal} ...")
    with service(args.map) as c:
        setup(c, grid, start, goal)
        log(f"back to back: {n} get_command ...")
        result["back_to_back"] = run_requests(c, n, event=event)
        log("paced: 300 get_command 2-8 ms apart ...")
        rng = random.Random(0)
        result["paced"] = run_requests(c, 300, pause=lambda: rng.uniform(0.002, 0.008))
    log("no grace: a second service with --grace-ms 0 ...")
    with service(args.map, ["--grace-ms", "0"]) as c:
        setup(c, grid, start, goal)
        # fewer: a step per request would let the field converge within 10,000
        result["no_grace"] = run_requests(c, min(n, 2000), event=event)
    if args.ranks > 1:
        log(f"under mpiexec -n {args.ranks} (rbgs on the slaves): {n} get_command ...")
        with service(args.map, ["--solver", "rbgs"], ranks=args.ranks) as c:
            setup(c, grid, start, goal)
            result["mpi_back_to_back"] = run_requests(c, n, event=event)
            result["mpi_back_to_back"]["ranks"] = args.ranks
            rng = random.Random(0)
            result["mpi_paced"] = run_requests(c, 300, pause=lambda: rng.uniform(0.002, 0.008))


def main(argv=None) -> int:
    try:
        ap = Parser(prog=PROG, description="Benchmark the planner service's get_command latency.")
        ap.add_argument("--json", required=True, metavar="FILE", help="write the results here")
        ap.add_argument("--quick", action="store_true",
                        help=f"2,000 requests instead of 10,000, and a {QUICK_LOOP_SECONDS:g} s control loop")
        ap.add_argument("--map", default=str(MAP), help=f"a 512 x 512 or larger map (default {MAP})")
        ap.add_argument("--loop-seconds", type=float, metavar="S",
                        help=f"control loop time to gather, in drives of ~45 s "
                             f"(default {LOOP_SECONDS:g}; --quick {QUICK_LOOP_SECONDS:g})")
        ap.add_argument("--ranks", type=int, metavar="P",
                        help="planner ranks (default 1): P >= 2 also measures the latency "
                             "under mpiexec -n P (mpi_* sections), and the control loop runs "
                             "spott-demo --ranks P")
        part = ap.add_mutually_exclusive_group()
        part.add_argument("--skip-loop", action="store_true", help="leave out the control loop")
        part.add_argument("--only-loop", action="store_true", help="only the control loop")
        part.add_argument("--only-view", action="store_true",
                          help="only the live view's and the recording's costs (scripts/view_section.py)")
        args = ap.parse_args(argv)
        if args.skip_loop:
            if args.loop_seconds is not None:
                raise UserError("--loop-seconds with --skip-loop: the control loop is skipped")
        if args.loop_seconds is None:
            args.loop_seconds = QUICK_LOOP_SECONDS if args.quick else LOOP_SECONDS
        if not (math.isfinite(args.loop_seconds) and args.loop_seconds > 0):
            raise UserError(f"--loop-seconds {args.loop_seconds:g}: must be a positive number")
        if args.ranks is None:
            args.ranks = 3 if args.only_view else 1
        if args.ranks < 1:
            raise UserError(f"--ranks {args.ranks}: must be >= 1")
        if not (args.only_loop or args.only_view) and not Path(args.map).is_file():
            raise UserError(f"--map {args.map}: not found (the shared maps folder is absent?)")
    except UserError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 1
    check_writable(PROG, args.json, "--json")
    if args.only_view:
        return _view_only(args)
    result = {"config": {"quick": args.quick, "skip_loop": args.skip_loop,
                         "only_loop": args.only_loop},
              "machine": machine_info()}
    try:
        if not args.only_loop:
            service_benchmark(args, result)
        if not args.skip_loop:
            result["config"].update(loop_seconds=args.loop_seconds, ranks=args.ranks,
                                    drive_timeout=DRIVE_TIMEOUT)
            result["control_loop"] = run_loop(args.loop_seconds, args.ranks)
    except (UserError, LaunchError, PlannerTimeout) as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 1
    targets = {}
    if not args.only_loop:
        b = result["back_to_back"]
        targets = {k: {"target": t, "measured": b[k], "pass": b[k] <= t} for k, t in TARGETS.items()}
        targets["iterating"] = {"sweeps": b["sweeps"], "converged_at_end": b["converged_at_end"],
                                "pass": b["sweeps"] > 0 and not b["converged_at_end"]}
    if not args.skip_loop:
        m = result["control_loop"]["deadline_misses"]
        targets["deadline_misses"] = {"target": 0, "measured": m, "pass": m == 0}
    result["targets"] = targets
    if not write_json(PROG, result, args.json):
        return 1
    for name in ("back_to_back", "paced", "no_grace", "mpi_back_to_back", "mpi_paced"):
        if name not in result:
            continue
        r = result[name]
        print(f"{name:12s}: {r['requests']} requests, p50 {r['p50_ms']:.3f} ms, p99 {r['p99_ms']:.3f} ms, "
              f"max {r['max_ms']:.3f} ms; {r['sweeps']} sweeps ({r['sweeps_per_second']:.0f}/s), "
              f"converged at end: {r['converged_at_end']}")
    if "control_loop" in result:
        r = result["control_loop"]
        print(f"control_loop: {r['drive_count']} drives, {r['seconds']:.1f} s of loop time, "
              f"{r['ticks']} ticks, {r['deadline_misses']} deadline misses "
              f"(rate {r['miss_rate'] or 0:.2e}); all reached: {r['reached_all']}")
    print("targets: " + ", ".join(f"{k} {'pass' if v['pass'] else 'FAIL'}" for k, v in targets.items()))
    return 0


def _view_only(args) -> int:
    from view_section import view_benchmark
    result = {"config": {"only_view": True, "ranks": args.ranks, "repeats": 1 if args.quick else 2},
              "machine": machine_info()}
    try:
        result["view"] = view_benchmark(args.ranks, result["config"]["repeats"])
    except (RuntimeError, OSError, ValueError) as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 1
    result["targets"] = result["view"]["targets"]
    if not write_json(PROG, result, args.json):
        return 1
    v = result["view"]
    print(f"view: page {v['page']}; planner rank 0 cpu {v['planner_rank0_cpu']}; "
          f"loop ms {v['loop_ms_mean']}")
    print("targets: " + ", ".join(
        f"{k} {'unmeasured' if v['measured'] is None else format(v['measured'], '.4g')} "
        f"{'pass' if v['pass'] else 'FAIL'}" for k, v in result["targets"].items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
