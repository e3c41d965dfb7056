"""What live Foxglove costs: the demo's drive, (1, 6) -> (18, 3) under
``spott-demo --ranks P``, run three ways, alternating, ``--repeats`` times each
(docs/recording.md, "Live"):

- ``plain``: no observer;
- ``reader``: ``--ui`` with one reader subscribed to it for the whole drive (the
  controller builds and sends each tick's messages, and converts nothing): the
  floor of what the Foxglove bridge, a process fed from a view endpoint, can cost
  the controller;
- ``foxglove``: ``--foxglove 127.0.0.1:0`` (the controller and its bridge child)
  and a Foxglove WebSocket client subscribed to every channel for the whole drive.

    python scripts/bench_live.py --json FILE [--ranks P] [--repeats R]

Per run: the controller's CPU seconds per wall second (from /proc, over the
drive; the bridge's apart), its deadline misses and its per-tick working time (``loop_ms``); with the
client, the time from its subscription to the first message, and the messages it
decoded.  The targets (issue 23): the controller's CPU at most 5 % over plain, no
deadline miss, the first message within 1 s of the subscription."""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from benchlib import check_outputs, log, machine_info, write_outputs
from foxglove_client import watch
from view_section import DRIVE, ROOT, WALL_LIMIT, _controller, _cpu_seconds, _descendants

PROG = "bench_live"
MODES = ("plain", "reader", "foxglove")
TOPICS = ("/map", "/sonar_map", "/robot/pose", "/tf", "/sonar", "/controller/rule",
          "/paths/trajectory", "/paths/descent", "/planner/status", "/field/level_0")
TARGET_CPU_ADDED = 0.05          # relative: foxglove's controller CPU over plain's, less 1
TARGET_FIRST_S = 1.0


def _bridge(ctl: int):
    """The controller's Foxglove bridge child (controller/foxglove_bridge.py), if any."""
    for pid in _descendants(ctl):
        try:
            if b"controller.foxglove_bridge" in open(f"/proc/{pid}/cmdline", "rb").read():
                return pid
        except OSError:
            continue
    return None


def _rate(samples):
    if len(samples) >= 2 and samples[-1][0] > samples[0][0]:
        return (samples[-1][1] - samples[0][1]) / (samples[-1][0] - samples[0][0])
    return None


def drive(mode: str, ranks: int, tmp: Path, k: int) -> dict:
    out = tmp / f"{mode}{k}.json"
    cmd = [sys.executable, "-m", "controller.demo", *DRIVE, "--ranks", str(ranks), "--json", str(out)]
    if mode == "foxglove":
        cmd += ["--foxglove", "127.0.0.1:0"]
    if mode == "reader":
        cmd += ["--ui", "tcp://127.0.0.1:0"]
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    p = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    lines, seen, ctl, samples, bridge, bridge_samples = [], {}, None, [], None, []
    threading.Thread(target=lambda: lines.extend(p.stderr), daemon=True).start()
    client = None
    t0 = time.monotonic()
    try:
        while p.poll() is None and time.monotonic() - t0 < WALL_LIMIT:
            if ctl is None:
                ctl = _controller(p.pid)
            elif (c := _cpu_seconds(ctl)) is not None:
                samples.append((time.monotonic(), c))
                if mode == "foxglove" and bridge is None:
                    bridge = _bridge(ctl)
                elif bridge is not None and (b := _cpu_seconds(bridge)) is not None:
                    bridge_samples.append((time.monotonic(), b))
            if mode == "foxglove" and client is None:
                said = [s for s in lines if "foxglove at" in s]
                if said:
                    url = said[0].rsplit("foxglove at", 1)[1].strip()

                    def run(url=url):      # subscribed until the server goes (the drive's end)
                        seen.update(watch(url, TOPICS, want={"/robot/pose": 10 ** 9},
                                          timeout=WALL_LIMIT))
                    client = threading.Thread(target=run, daemon=True)
                    client.start()
            if mode == "reader" and client is None:
                said = [s for s in lines if "views at" in s]
                if said:
                    endpoint = said[0].rsplit("views at", 1)[1].strip()
                    client = threading.Thread(target=read_views, args=(endpoint, seen, p), daemon=True)
                    client.start()
            time.sleep(0.25)
        p.wait(WALL_LIMIT)
        if client is not None:
            client.join(30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    if p.returncode not in (0, 3):
        raise SystemExit(f"{PROG}: error: the {mode} drive exited {p.returncode}: {''.join(lines[-3:]).strip()}")
    s = json.loads(out.read_text())
    cpu = _rate(samples)
    rec = {"mode": mode, "reached": s["reached"], "seconds": s["seconds"], "ticks": s["ticks"],
           "deadline_misses": s["deadline_misses"], "loop_ms": s.get("loop_ms"), "controller_cpu": cpu}
    if mode == "reader":
        rec["messages"] = seen.get("read")
    if mode == "foxglove":
        rec["bridge_cpu"] = _rate(bridge_samples)      # the bridge's own process: no target
        msgs = seen.get("messages", {})
        firsts = [m[0][0] for m in msgs.values() if m]
        rec["first_message_s"] = round(min(firsts), 4) if firsts else None
        rec["messages"] = {t: len(m) for t, m in msgs.items()}
    return rec


def read_views(endpoint: str, seen: dict, p) -> None:
    """A view endpoint's reader, as a bridge process would be: subscribe, renew every
    second, read every message, until the demo ends (bounded by WALL_LIMIT)."""
    import msgpack
    import zmq
    ctx = zmq.Context()
    sock = ctx.socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(endpoint)
    seen["read"], renew, k, end = 0, 0.0, 0, time.monotonic() + WALL_LIMIT
    try:
        while p.poll() is None and time.monotonic() < end:
            if time.monotonic() >= renew:
                k += 1
                sock.send(msgpack.packb({"v": 1, "type": "subscribe" if k == 1 else "renew", "id": k}))
                renew = time.monotonic() + 1.0
            if sock.poll(200):
                sock.recv()
                seen["read"] += 1
    finally:
        sock.close()
        ctx.term()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", required=True, metavar="FILE")
    ap.add_argument("--ranks", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args(argv)
    args.png = None
    check_outputs(PROG, args)
    runs = {m: [] for m in MODES}
    with tempfile.TemporaryDirectory(prefix="bench-live-") as tmp:
        for k in range(args.repeats):
            for mode in MODES:                  # alternating: the machine's drift hits both
                runs[mode].append(drive(mode, args.ranks, Path(tmp), k))
                r = runs[mode][-1]
                log(f"{PROG}: {mode} #{k + 1}: controller cpu {r['controller_cpu']}, "
                    + (f"bridge cpu {r['bridge_cpu']}, " if mode == "foxglove" else "")
                    + f"misses {r['deadline_misses']}, loop {r['loop_ms']}"
                    + (f", first message {r['first_message_s']} s" if mode == "foxglove" else ""))
    cpu = {m: statistics.median(r["controller_cpu"] for r in rs if r["controller_cpu"] is not None)
           for m, rs in runs.items()}
    added = cpu["foxglove"] / cpu["plain"] - 1.0
    floor = cpu["reader"] / cpu["plain"] - 1.0
    first = max((r["first_message_s"] for r in runs["foxglove"] if r["first_message_s"] is not None),
                default=None)
    misses = max(r["deadline_misses"] for r in runs["foxglove"])
    result = {"runs": runs, "controller_cpu": cpu,
              "reader_cpu_added": round(floor, 4),     # a bridge process's floor: no target
              "bridge_cpu": statistics.median(b) if (b := [r["bridge_cpu"] for r in runs["foxglove"]
                                                           if r["bridge_cpu"] is not None]) else None,
              "targets": {"controller_cpu_added": {"target": TARGET_CPU_ADDED, "measured": round(added, 4),
                                                   "pass": added <= TARGET_CPU_ADDED},
                          "deadline_misses": {"target": 0, "measured": misses, "pass": misses == 0},
                          "first_message_s": {"target": TARGET_FIRST_S, "measured": first,
                                              "pass": first is not None and first <= TARGET_FIRST_S}},
              "setup": {"ranks": args.ranks, "repeats": args.repeats, "drive": DRIVE},
              "machine": machine_info()}
    return write_outputs(PROG, result, args.json, None, None)


if __name__ == "__main__":
    sys.exit(main())
