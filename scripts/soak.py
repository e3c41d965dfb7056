"""A soak run: the demo floor driven without a break, a slave killed now and then.

    python scripts/soak.py --minutes M [--json FILE] [--png FILE] [--kill-every S]
                           [--sample-every S] [--loss P] [--ranks P] [--seed N]

``spott-demo --ranks P --supervise --hold --loss P --ui ipc://...`` runs the whole loop
(planner job under its supervisor, robot, radio link at 10% loss, controller) and
this script steers it as a view does, through the controller's view endpoint:

- a new reachable goal (a free cell with room for the robot, in the start's part of
  the floor) each time the robot arrives; every third goal (the second, the fifth...)
  is made unreachable instead, boxed in by four obstacles, taken away after 20 s;
- every 45 s an obstacle (0.4 m square) away from the robot and the goal, taken
  away 30 s later;
- every --kill-every seconds (default 600) a random slave's worker killed (SIGKILL).

Every --sample-every seconds (default 10) it samples each process's RSS, open file
descriptors and threads (from /proc), by role.  The JSON has the samples, the goals,
the kills and the demo's summary, and the targets: after the first 5 minutes (or
the first third of a shorter run) each role's RSS grows by at most 5% or 20 MB,
whichever is larger, its descriptors and threads not at all; 0 collisions; every
reachable goal reached within 180 s (the one in hand at the end only if it was set
earlier than that); every unreachable goal refused with its reason; one restart
per kill; at most 1 in 10,000 controller ticks late.  The PNG plots the samples
over time with the goals and the kills marked.  ``--rejudge JSON`` judges a
finished run's JSON again.
"""
from __future__ import annotations

import argparse
import itertools
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import msgpack
import numpy as np
import zmq
from benchlib import check_outputs, descendants, log, mpi_rank, rank_workers, write_outputs

from controller.launch import tool
from harmonic_mpi import data
from harmonic_mpi.maps import load_map

PROG = "soak"
START = (1.0, 6.0)                 # spott-demo's start (controller/demo.py)
ARRIVED_M = 0.35
BOXED_S, OBSTACLE_EVERY_S, OBSTACLE_FOR_S = 20.0, 45.0, 30.0
# no kill in a run's last 30 s: its restart would miss the summary (the third hour's
# run killed a slave at 3600 s, and its summary had no supervisor status)
KILL_LAST_S = 30.0
CLEARANCE_M = 0.5                  # a goal this far from every wall
RSS_GROWTH, RSS_GROWTH_MB = 0.05, 20.0
GOAL_LIMIT_S = 180.0               # a reachable goal reached within this (a drive takes < 60 s)


def build_parser():
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, metavar="M", help="required, but for --rejudge")
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--png", metavar="FILE")
    ap.add_argument("--kill-every", type=float, default=600.0, metavar="S")
    ap.add_argument("--sample-every", type=float, default=10.0, metavar="S")
    ap.add_argument("--loss", type=float, default=0.1, metavar="P")
    ap.add_argument("--ranks", type=int, default=3, metavar="P")
    ap.add_argument("--seed", type=int, default=0, metavar="N")
    ap.add_argument("--rejudge", metavar="JSON",
                    help="judge a finished run's JSON again (and draw --png): no run")
    return ap


class Floor:
    """The demo floor's cells with room for the robot, in the start's part of it (the
    world and the map have the same grid: the bundled demo's)."""

    def __init__(self):
        from scipy import ndimage
        self.grid = g = load_map(str(data.path(data.DEMO_FLOOR)))
        # the robot's world too: a goal on its crate (not on the map) would never be reached
        world = load_map(str(data.path(data.DEMO_WORLD))).blocked
        room = ndimage.distance_transform_edt(~(g.blocked | world)) * g.resolution >= CLEARANCE_M
        labels, _ = ndimage.label(room)
        sr, sc = self.cell(*START)
        self.cells = np.argwhere(labels == labels[sr, sc])

    def rect(self, r) -> list:
        """``r`` inside the map, rounded to the cm, as the controller will hold it."""
        g = self.grid
        (ox, oy), w, h = g.origin, g.width * g.resolution, g.height * g.resolution
        x0, x1 = (min(max(v, ox), ox + w - 0.01) for v in (r[0], r[2]))
        y0, y1 = (min(max(v, oy), oy + h - 0.01) for v in (r[1], r[3]))
        return [round(x0, 2), round(y0, 2), round(x1, 2), round(y1, 2)]

    def cell(self, x, y):
        g = self.grid
        return (g.height - 1 - int((y - g.origin[1]) / g.resolution),
                int((x - g.origin[0]) / g.resolution))

    def point(self, rng, far_from=(), at_least=2.0):
        g = self.grid
        for _ in range(200):
            r, c = self.cells[rng.integers(len(self.cells))]
            x = g.origin[0] + (c + 0.5) * g.resolution
            y = g.origin[1] + (g.height - 1 - r + 0.5) * g.resolution
            if all(np.hypot(x - a, y - b) >= at_least for a, b in far_from):
                return round(float(x), 2), round(float(y), 2)
        return None


class View:
    """The controller's view endpoint: subscribed, its frames read, steered."""

    def __init__(self, ctx, endpoint):
        self.sock = ctx.socket(zmq.DEALER)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.connect(endpoint)
        self.ids, self.renewed, self.frame, self.refused = itertools.count(1), 0.0, None, []

    def ask(self, kind, **fields):
        self.sock.send(msgpack.packb({"v": 1, "type": kind, "id": next(self.ids), **fields}))

    def pump(self, now):
        if now - self.renewed >= 1.0:
            self.ask("subscribe" if self.frame is None else "renew")
            self.renewed = now
        while self.sock.poll(0):
            msg = msgpack.unpackb(self.sock.recv())
            if msg.get("kind") == "frame":
                self.frame = msg
            elif msg.get("type") == "error":
                self.refused.append(msg.get("message"))


def _role(pid: int) -> str | None:
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return None
    names = [Path(a.decode(errors="replace")).name for a in argv[:2]]
    for name in ("harmonic-supervise", "sim-robot", "radio-link", "spott-controller", "spott-demo"):
        if name in names:
            return name
    if "harmonic-planner" in names:
        rank = mpi_rank(pid)
        return None if rank is None else f"planner rank {rank}"
    return None


def sample(root: int) -> dict:
    """{role: [rss MB, fds, threads]} of the processes below ``root`` (a rank's sentinel
    and its worker share a role: the worker, the larger, is kept)."""
    out = {}
    for pid, _ in descendants(root):
        role = _role(pid)
        if role is None:
            continue
        try:
            status = dict(line.split(":", 1) for line in
                          Path(f"/proc/{pid}/status").read_text().splitlines() if ":" in line)
            got = [int(status["VmRSS"].split()[0]) / 1024, len(os.listdir(f"/proc/{pid}/fd")),
                   int(status["Threads"])]
        except (OSError, KeyError, ValueError):
            continue
        if role not in out or got[0] > out[role][0]:
            out[role] = got
    return out


def drive(args, tmp: Path) -> dict:
    rng, floor = np.random.default_rng(args.seed), Floor()
    ui = f"ipc://{tmp}/ui.sock"
    demo = subprocess.Popen([tool("spott-demo"), "--ranks", str(args.ranks), "--supervise", "--hold",
                             "--loss", repr(args.loss), "--ui", ui, "--seed", str(args.seed),
                             "--timeout", repr(args.minutes * 60), "--json", str(tmp / "demo.json")],
                            stdout=open(tmp / "demo.out", "w"), stderr=open(tmp / "demo.err", "w"))
    ctx = zmq.Context()
    view = View(ctx, ui)
    t0 = time.monotonic()
    goals, kills, samples, obstacles = [], [], [], []
    goal, goal_set, boxed, arrived_at, n_goals = None, t0, [], None, 0
    next_kill, next_sample, next_obstacle = t0 + args.kill_every, t0, t0 + OBSTACLE_EVERY_S
    try:
        while demo.poll() is None:
            now = time.monotonic()
            t = round(now - t0, 1)
            view.pump(now)
            f = view.frame
            pose = f["pose"] if f else None
            if pose and goal is None:
                goal = tuple(f["goal"])
                goals.append({"t": t, "goal": goal, "reachable": True})
            if now >= next_sample:
                # where the robot is and the rule that fired: a goal not reached says why
                cmd, st = (f.get("command") or {}, f.get("state") or {}) if f else ({}, {})
                samples.append({"t": t, "processes": sample(demo.pid),
                                "robot": [round(v, 3) for v in pose] if pose else None,
                                "rule": f.get("rule") if f else None,
                                # what steered: a stand says whether the field or the rules
                                "command": {k: cmd.get(k) for k in ("direction", "level", "converged")},
                                "front_range": st.get("front_range")})
                next_sample += args.sample_every
            if now >= next_kill and now < t0 + args.minutes * 60 - KILL_LAST_S:
                victim = rank_workers(demo.pid).get(int(rng.integers(1, args.ranks)))
                if victim is not None:
                    os.kill(victim, signal.SIGKILL)
                    kills.append({"t": t, "pid": victim})
                    log(f"{PROG}: {t:.0f} s: killed a slave (pid {victim})")
                next_kill += args.kill_every
            if pose is None or goal is None:
                time.sleep(0.05)
                continue
            here = tuple(pose[:2])
            if not boxed and np.hypot(here[0] - goal[0], here[1] - goal[1]) < ARRIVED_M:
                arrived_at = arrived_at or now
                goals[-1].setdefault("reached_t", t)
            if (arrived_at and now - arrived_at > 2.0) or (boxed and now - goal_set > BOXED_S):
                for r in boxed:
                    view.ask("remove_obstacle", rect=r)
                n_goals += 1
                nxt = floor.point(rng, far_from=[here])
                if nxt is not None:
                    goal, goal_set, arrived_at, boxed = nxt, now, None, []
                    if n_goals % 3 == 2:                     # boxed in: not reachable
                        x, y, d = *nxt, 0.6
                        boxed = [floor.rect(r) for r in (
                            [x - d, y - d, x + d, y - d + 0.2], [x - d, y + d - 0.2, x + d, y + d],
                            [x - d, y - d, x - d + 0.2, y + d], [x + d - 0.2, y - d, x + d, y + d])]
                        for r in boxed:
                            view.ask("add_obstacle", rect=r)
                    view.ask("set_goal", x=nxt[0], y=nxt[1])
                    goals.append({"t": t, "goal": nxt, "reachable": not boxed})
            if now >= next_obstacle:
                spot = floor.point(rng, far_from=[here, goal], at_least=1.5)
                if spot is not None:
                    r = floor.rect([spot[0] - 0.2, spot[1] - 0.2, spot[0] + 0.2, spot[1] + 0.2])
                    view.ask("add_obstacle", rect=r)
                    obstacles.append({"t": t, "rect": r, "until": t + OBSTACLE_FOR_S})
                next_obstacle += OBSTACLE_EVERY_S
            for o in obstacles:
                if not o.get("removed") and t >= o["until"]:
                    view.ask("remove_obstacle", rect=o["rect"])
                    o["removed"] = True
            time.sleep(0.05)
    finally:
        if demo.poll() is None:
            demo.send_signal(signal.SIGINT)
            try:
                demo.wait(60)
            except subprocess.TimeoutExpired:
                demo.kill()
        view.sock.close()
        ctx.term()
    try:
        summary = json.loads((tmp / "demo.json").read_text())
    except (OSError, ValueError):
        summary = None
    return {"exit": demo.returncode, "seconds": round(time.monotonic() - t0, 1),
            "summary": summary, "goals": goals, "kills": kills,
            "obstacles": obstacles, "samples": samples, "refused": view.refused,
            "demo_stderr_tail": (tmp / "demo.err").read_text().splitlines()[-20:]}


def _in_time(goal: dict) -> bool:
    return "reached_t" in goal and goal["reached_t"] - goal["t"] <= GOAL_LIMIT_S


def judge(run: dict, minutes: float) -> dict:
    warm = min(300.0, minutes * 60 / 3)
    after = [s for s in run["samples"] if s["t"] >= warm]
    growth = {}
    for role in sorted({r for s in after for r in s["processes"]}):
        seen = [s["processes"][role] for s in after if role in s["processes"]]
        if len(seen) >= 2:
            (r0, f0, t0), (r1, f1, t1) = seen[0], seen[-1]
            growth[role] = {"rss_mb": round(r1 - r0, 1), "rss_first_mb": round(r0, 1),
                            "fds": f1 - f0, "threads": t1 - t0}
    s = run["summary"] or {}
    # each reachable goal within GOAL_LIMIT_S; the last one too unless it came later
    # than that before the end (a goal held for most of a run, unreached, is a miss)
    reachable = [g for g in run["goals"] if g["reachable"]
                 and (g is not run["goals"][-1] or run["seconds"] - g["t"] > GOAL_LIMIT_S)]
    restarts = (s.get("planner_supervisor") or {}).get("restarts")
    return {
        "rss": {"pass": bool(growth) and all(g["rss_mb"] <= max(RSS_GROWTH * g["rss_first_mb"], RSS_GROWTH_MB)
                                             for g in growth.values()), "after_s": warm},
        "fds_threads_flat": {"pass": bool(growth) and all(g["fds"] <= 0 and g["threads"] <= 0
                                                           for g in growth.values())},
        "collisions": {"value": s.get("collisions"), "pass": s.get("collisions") == 0},
        "goals_reached": {"value": sum(_in_time(g) for g in reachable), "of": len(reachable),
                          "pass": all(_in_time(g) for g in reachable), "within_s": GOAL_LIMIT_S},
        "restarts": {"value": restarts, "kills": len(run["kills"]),
                     "pass": restarts == len(run["kills"])},
        "deadline_misses": _misses(s),
        "unreachable_refused": _refused(run, s),
        "growth": growth}


def _misses(s: dict) -> dict:
    """At most 1 in 10,000 of the controller's ticks late."""
    ticks = int(s.get("ticks") or 0)
    misses = s.get("deadline_misses")
    return {"value": misses, "ticks": ticks,
            "pass": misses is not None and ticks > 0 and misses * 10_000 <= ticks}


def _refused(run: dict, s: dict) -> dict:
    """Each goal that cannot be reached is refused with its reason: the robot stands
    (``planner-lost``: no direction) in a sample between the goal and the next, and
    the planner's 'not connected' note is among those the controller counted under
    no_direction."""
    notes = {k: v for k, v in (s.get("no_direction") or {}).items() if "not connected" in k}
    goals, stood = run["goals"], 0
    for g, nxt in zip(goals, goals[1:] + [{"t": run["seconds"]}]):
        if not g["reachable"]:
            stood += any(g["t"] + 3.0 <= x["t"] <= nxt["t"] and x.get("rule") == "planner-lost"
                         for x in run["samples"])
    boxed = sum(not g["reachable"] for g in goals)
    if not any("rule" in x for x in run["samples"]):       # a run from before rules were sampled
        return {"value": None, "of": boxed, "notes": notes, "pass": boxed == 0 or bool(notes)}
    return {"value": stood, "of": boxed, "notes": notes,
            "pass": boxed == 0 or (stood == boxed and bool(notes))}


def draw(result: dict, path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    run = result["run"]
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    roles = sorted({r for s in run["samples"] for r in s["processes"]})
    for k, (ax, what) in enumerate(zip(axes, ("RSS (MB)", "open descriptors", "threads"))):
        for role in roles:
            pts = [(s["t"] / 60, s["processes"][role][k]) for s in run["samples"] if role in s["processes"]]
            ax.plot(*zip(*pts), label=role, lw=1) if pts else None
        for g in run["goals"]:
            ax.axvline(g["t"] / 60, color="g" if g["reachable"] else "orange", lw=0.5, alpha=0.5)
        for kl in run["kills"]:
            ax.axvline(kl["t"] / 60, color="r", lw=1.2)
        ax.set_ylabel(what)
    axes[0].legend(fontsize=7, loc="upper left", ncol=3)
    axes[0].set_title("soak: goals (green, orange not reachable), slave kills (red)", fontsize=9)
    axes[-1].set_xlabel("minutes")
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def rejudge(args) -> int:
    try:
        result = json.loads(Path(args.rejudge).read_text())
        result["targets"] = judge(result["run"], result["minutes"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        print(f"{PROG}: error: --rejudge {args.rejudge}: not a soak's JSON ({e})", file=sys.stderr)
        return 1
    return write_outputs(PROG, result, args.json or args.rejudge, args.png, lambda p: draw(result, p))


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.rejudge:
        return rejudge(args)
    if args.minutes is None or not args.minutes > 0 or not args.kill_every > 0 or not args.sample_every > 0 \
            or not 0 <= args.loss < 1 or args.ranks < 2:
        print(f"{PROG}: error: --minutes, --kill-every and --sample-every must be positive, "
              "--loss in [0, 1), --ranks at least 2", file=sys.stderr)
        return 1
    if args.json:
        check_outputs(PROG, args)
    with tempfile.TemporaryDirectory(prefix="spott-soak-") as tmp:
        run = drive(args, Path(tmp))
    result = {"minutes": args.minutes, "seed": args.seed, "loss": args.loss, "ranks": args.ranks,
              "targets": judge(run, args.minutes), "run": run}
    t = result["targets"]
    log(f"{PROG}: " + ", ".join(f"{k} {'pass' if v['pass'] else 'MISS'}"
                                for k, v in t.items() if isinstance(v, dict) and "pass" in v))
    if not args.json:
        return 0
    return write_outputs(PROG, result, args.json, args.png, lambda p: draw(result, p))


if __name__ == "__main__":
    sys.exit(main())
