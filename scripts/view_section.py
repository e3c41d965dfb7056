"""bench_service.py --only-view: what the live view and the recording cost
(docs/view.md, docs/recording.md, docs/benchmarks.md).

The demo's drive, (1, 6) -> (18, 3) under ``spott-demo --ranks P``, is run three
ways, alternating, ``repeats`` times each:

- ``plain``: no observer;
- ``view``: ``--view`` with a page open in headless chromium (or, without one, a
  WebSocket reader that does what the page does with the socket);
- ``record``: ``--record run.mcap``.

Per run: the planner rank 0's CPU seconds per wall second (from /proc, over the
drive), the controller's deadline misses and its per-tick working time
(``loop_ms``), and for ``view`` the page's first paint, frame rate and latency
behind the telemetry (from the page's own timestamps), for ``record`` the file's size.
"""
from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchlib import descendants, log
from browser import PAGE_STATS_JS, headless_chromium

ROOT = Path(__file__).resolve().parents[1]
CLK_TCK = os.sysconf("SC_CLK_TCK")
TARGETS = {"first_paint_ms": 1000.0, "frames_per_second": 5.0, "latency_ms": 200.0,
           "planner_cpu_added": 0.05, "record_loop_added": 0.05, "mcap_mb": 20.0}
DRIVE = ["--start", "1", "6", "0", "--goal", "18", "3"]
WALL_LIMIT = 300


def _descendants(pid) -> list:
    """Every process below ``pid``."""
    return [p for p, parent in descendants(pid) if parent is not None]


def _rank0_candidates(demo_pid) -> list:
    """The planner processes of rank 0 (or of the only rank).  Each MPI rank forks
    (harmonic_mpi/mpi/sentinel.py) and the child works: the caller samples them all
    and keeps the one that spent the most CPU."""
    found = []
    for pid in _descendants(demo_pid):
        try:
            cmd = open(f"/proc/{pid}/cmdline", "rb").read().split(b"\0")
            env = open(f"/proc/{pid}/environ", "rb").read().split(b"\0")
        except OSError:
            continue
        if any(b"harmonic-planner" in c for c in cmd[:2]) and b"mpiexec" not in cmd[0]:
            ranks = [e for e in env if e.startswith(b"PMI_RANK=")]
            if not ranks or ranks[0] == b"PMI_RANK=0":
                found.append(pid)
    return found


def _controller(demo_pid):
    for pid in _descendants(demo_pid):
        try:
            cmd = open(f"/proc/{pid}/cmdline", "rb").read().split(b"\0")
        except OSError:
            continue
        if any(c.endswith(b"spott-controller") for c in cmd[:2]):
            return pid
    return None


def _cpu_seconds(pid):
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / CLK_TCK
    except (OSError, IndexError, ValueError):
        return None


def _drive(mode, ranks, tmp, run_no):
    out = Path(tmp) / f"{mode}{run_no}.json"
    cmd = [sys.executable, "-m", "controller.demo", *DRIVE, "--ranks", str(ranks), "--json", str(out)]
    mcap = Path(tmp) / f"run{run_no}.mcap"
    if mode == "view":
        cmd += ["--view", "127.0.0.1:0"]
    if mode == "record":
        cmd += ["--record", str(mcap)]
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    env.pop("DISPLAY", None)
    p = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    page, driver, url, lines = None, None, None, []
    rank0 = {}                                  # pid -> [(time, cpu seconds)]
    ctl, ctl_samples = None, []
    import threading

    def read():
        for line in p.stderr:
            lines.append(line)
    threading.Thread(target=read, daemon=True).start()
    t0 = time.monotonic()
    try:
        while p.poll() is None and time.monotonic() - t0 < WALL_LIMIT:
            for pid in _rank0_candidates(p.pid):
                if (c := _cpu_seconds(pid)) is not None:
                    rank0.setdefault(pid, []).append((time.monotonic(), c))
            if ctl is None:
                ctl = _controller(p.pid)
            elif (c := _cpu_seconds(ctl)) is not None:
                ctl_samples.append((time.monotonic(), c))
            if mode == "view" and url is None:
                said = [s for s in lines if "the live view is at" in s]
                if said:
                    url = said[0].rsplit("the live view is at", 1)[1].strip()
                    driver, why = headless_chromium()
                    if driver is None:
                        raise RuntimeError(f"the view run needs a browser: {why}")
                    driver.get(url)
            time.sleep(0.25)
        if driver is not None:
            page = driver.execute_script(PAGE_STATS_JS)
        p.wait(WALL_LIMIT)
    finally:
        if driver is not None:
            driver.quit()
        if p.poll() is None:
            p.kill()
            p.wait()
    if p.returncode not in (0, 3):
        raise RuntimeError(f"{mode} drive: spott-demo exited {p.returncode}: {''.join(lines[-3:]).strip()}")
    s = json.loads(out.read_text())
    def share(points):
        """CPU seconds per wall second between the first and the last sample."""
        if len(points) < 2 or points[-1][0] <= points[0][0]:
            return None
        return (points[-1][1] - points[0][1]) / (points[-1][0] - points[0][0])
    rec = {"mode": mode, "reached": s["reached"], "seconds": s["seconds"], "ticks": s["ticks"],
           "deadline_misses": s["deadline_misses"], "loop_ms": s.get("loop_ms"),
           "collisions": s["collisions"], "planner_rank0_cpu": max((share(v) for v in rank0.values() if share(v) is not None),
                                    default=None),
           "controller_cpu": share(ctl_samples)}
    if page is not None:
        rec["page"] = page
    if mode == "record":
        rec["mcap_mb"] = mcap.stat().st_size / 1e6
    return rec


def _le(a, b) -> bool:
    """a <= b, and False when either was not measured (None)."""
    return a is not None and b is not None and a <= b


def _median(runs, key):
    vals = [key(r) for r in runs if key(r) is not None]
    return statistics.median(vals) if vals else None


def view_benchmark(ranks: int = 3, repeats: int = 2) -> dict:
    runs = {"plain": [], "view": [], "record": []}
    with tempfile.TemporaryDirectory(prefix="bench_view-") as tmp:
        for i in range(repeats):
            for mode in runs:
                log(f"view: {mode} drive {i + 1} of {repeats} (spott-demo --ranks {ranks}) ...")
                r = _drive(mode, ranks, tmp, i)
                log(f"  {'reached' if r['reached'] else 'NOT reached'} in {r['seconds']:.1f} s, rank 0 cpu {r['planner_rank0_cpu'] or 0:.3f}, "
                    f"controller cpu {r['controller_cpu'] or 0:.3f}, "
                    f"loop {r['loop_ms']}, misses {r['deadline_misses']}"
                    + (f", page {r['page']}" if "page" in r else "")
                    + (f", {r['mcap_mb']:.2f} MB" if "mcap_mb" in r else ""))
                runs[mode].append(r)
    cpu = {m: _median(rs, lambda r: r["planner_rank0_cpu"]) for m, rs in runs.items()}
    loop = {m: _median(rs, lambda r: (r["loop_ms"] or {}).get("mean")) for m, rs in runs.items()}
    ctl_cpu = {m: _median(rs, lambda r: r["controller_cpu"]) for m, rs in runs.items()}
    page = {k: _median(runs["view"], lambda r, k=k: r["page"][k]) for k in
            ("first_paint_ms", "frames_per_second", "latency_ms_mean", "latency_ms_p99")}
    mb = max(r["mcap_mb"] for r in runs["record"])
    def less(a, b):
        return None if a is None or b is None else a - b
    added_cpu = less(cpu["view"], cpu["plain"])
    added_loop = less(loop["record"] / loop["plain"] if loop["plain"] else None, 1.0)
    period_ms = 100.0
    targets = {
        "first_paint_ms": {"target": TARGETS["first_paint_ms"], "measured": page["first_paint_ms"],
                           "pass": _le(page["first_paint_ms"], TARGETS["first_paint_ms"])},
        "frames_per_second": {"target": TARGETS["frames_per_second"], "measured": page["frames_per_second"],
                              "pass": _le(TARGETS["frames_per_second"], page["frames_per_second"])},
        "latency_ms_p99": {"target": TARGETS["latency_ms"], "measured": page["latency_ms_p99"],
                           "pass": _le(page["latency_ms_p99"], TARGETS["latency_ms"])},
        "planner_cpu_added": {"target": TARGETS["planner_cpu_added"], "measured": added_cpu,
                              "pass": added_cpu is not None and added_cpu <= TARGETS["planner_cpu_added"],
                              "meaning": "rank 0's CPU seconds per second, view less plain"},
        "view_deadline_misses": {"target": 0, "measured": max(r["deadline_misses"] for r in runs["view"]),
                                 "pass": all(r["deadline_misses"] == 0 for r in runs["view"])},
        "record_loop_added": {"target": TARGETS["record_loop_added"], "measured": added_loop,
                              "of_period": (less(loop["record"], loop["plain"]) or 0.0) / period_ms,
                              "controller_cpu_added": less(ctl_cpu["record"], ctl_cpu["plain"]),
                              "pass": added_loop is not None and added_loop <= TARGETS["record_loop_added"],
                              "meaning": "the tick's mean working time, record over plain, less 1; "
                                         "of_period: the same added time against the 100 ms period; "
                                         "controller_cpu_added: its CPU seconds per second, record "
                                         "less plain"},
        "mcap_mb": {"target": TARGETS["mcap_mb"], "measured": mb, "pass": _le(mb, TARGETS["mcap_mb"])},
    }
    return {"ranks": ranks, "repeats": repeats, "runs": runs, "planner_rank0_cpu": cpu,
            "loop_ms_mean": loop, "controller_cpu": ctl_cpu, "page": page,
            "targets": targets}
