"""Scaling benchmark of the distributed relaxation (``mpiexec -n P harmonic-plan``).

    python scripts/bench_scaling.py [--quick] [--only levels|multigrid|balance] --json FILE [--png FILE]

It launches ``mpiexec`` itself (every call under a timeout) and writes one JSON object:

``machine``   CPU model, cores, python / numpy / mpi4py versions, the MPI library, date.
``pingpong``  MPI ping-pong between two ranks (this same file, run as
              ``mpiexec -n 2 python3 scripts/bench_scaling.py --pingpong OUT``): half
              round-trip time per message size, and the least-squares fit
              t = alpha + bytes / bandwidth.
``figure6``   the paper's Figure 6: time of one sweep against the number of slaves S
              (P = S + 1 ranks: rank 0 is the idle master), one curve per grid size n,
              four-colour Gauss-Seidel (rbgs), plus Jacobi at n = 2048.  Each point is
              run twice; the faster run is kept.
``figure5``   the paper's Figure 5: time per sweep, sweeps to converge (single-process
              Jacobi from a flat start) and total time against n.
``model``     an alpha-beta model of the sweep time on H hosts for a few networks,
              with the best H, beside the measured S = 1, 2.
``levels``    how the anytime levels share the slaves: ``--levels 3`` with ``shared``
              (every slave holds a part of every level) against ``split`` (each level its
              own slaves) on shared maps, rbgs to 1e-6: seconds until each level converges.
              ``--only levels`` runs this section alone.
``multigrid`` the multigrid solver (the default under mpiexec) on rooms maps (rooms(n,
              seed=1)) at n = 1024, 2048, 4096 (--quick: 512, 1024): one process,
              ``mpiexec -n 2`` (one slave) and ``-n 3`` (two slaves), one run each:
              solve seconds, cycles, seconds per cycle, coarse and halo fractions, the
              ranks' peak RSS; and an alpha-beta model of a cycle (fitted to the one- and
              two-slave runs) extrapolated to 64 hosts at n = 4096 and 8192.
              ``--only multigrid`` runs it (with the ping-pong) alone.
``balance``   load balancing across unequal hosts (scripts/balance_section.py): slaves on
              namespace hosts, one held to a share of a core by a cgroup, ``--balance
              none|static|dynamic`` side by side (rbgs, fixed sweeps): held from the start,
              slowed mid-run, three slaves at 100/50/25%; the shares and rates over time;
              the model with per-host speeds for a mixed 64-host cluster.  Needs root.
              ``--only balance`` runs it (with the ping-pong) alone.
``targets``   speed-up of two slaves, halo cost, master CPU; multigrid's two-slave
              speed-up, exchange share and one process against ``-n 3``: measured,
              limit, PASS/MISS.

A benchmark, not a test: the numbers depend on the machine and on its load.
Non-finite floats are written as null.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import balance_section
from benchlib import DEFAULT_MAPS, check_writable, descendants, log, \
    machine_info as base_machine_info, write_json, write_outputs

PROG = "bench_scaling"
CALL_TIMEOUT = 300.0                       # seconds, every mpiexec call
TOL = 1e-6

# ping-pong: 8 B, then powers of 4 from 16 B to 4 MiB
PP_SIZES = [8] + [4 ** k for k in range(2, 12)]
PP_SECONDS = 0.2                           # timed round trips per size (at least PP_MIN_TRIPS)
PP_MIN_TRIPS = 10
PP_MAX_TRIPS = 1_000_000
PP_WARMUP_SECONDS = 0.02
TAG_PING, TAG_PONG, TAG_STOP = 1, 2, 3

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

MODEL_SIZES = [100, 300, 1024, 2048, 4096]
MODEL_HOSTS = [1, 2, 4, 8, 16, 32, 64]
# strip Gauss-Seidel: one exchange a sweep of two ghost rows; Jacobi: one of one row
EXCHANGES_PER_SWEEP = {"rbgs": 1, "jacobi": 1}
ROWS_PER_EXCHANGE = {"rbgs": 2, "jacobi": 1}
BYTES_PER_CELL = 10                        # one float64 (8 B) and one int16 (2 B) per ghost cell
CHECK_EVERY = 8                            # an Allreduce every 8 sweeps (the CLI default)

NOISY_OTHER_CPU = 0.1                      # a run is "disturbed" above this share of its wall time
SPEEDUP_MIN = 1.8
HALO_MAX = 0.05
MASTER_CPU_MAX = 0.10
MEM_POLL_SECONDS = 0.25                    # the peak-RSS sampling of the multigrid runs








# ---------------------------------------------------------------------------- machine

def machine_info() -> dict:
    """benchlib's machine record and the MPI library, mpiexec, the load at the start."""
    import mpi4py
    mpi_lib = None
    try:
        r = subprocess.run([sys.executable, "-m", "mpi4py", "--mpi-lib-version"],
                           capture_output=True, text=True, timeout=60)
        lines = [ln.strip() for ln in r.stdout.splitlines() if ln.strip()]
        mpi_lib = lines[0] if lines else (r.stderr.strip().splitlines() or [None])[0]
    except (OSError, subprocess.TimeoutExpired) as e:
        mpi_lib = f"unknown ({e})"
    return base_machine_info(mpi4py=mpi4py.__version__, mpi_library=mpi_lib,
                             mpiexec=shutil.which("mpiexec"),
                             loadavg_at_start=list(os.getloadavg()))


# ---------------------------------------------------------------------------- subprocesses

def _cpu_jiffies():
    """(busy, steal) clock ticks of the whole machine from /proc/stat, or None."""
    try:
        f = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    except (OSError, ValueError):
        return None
    # user nice system idle iowait irq softirq steal ...
    return f[0] + f[1] + f[2] + f[5] + f[6], (f[7] if len(f) > 7 else 0)


def _children_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _peak_rss_kib(pid: int):
    """(VmHWM in KiB, argv[0]) of one live process, or None."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        argv0 = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0", 1)[0].decode(errors="replace")
    except OSError:
        return None
    for line in status.splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]), argv0
    return None


def _python_peaks(peaks: dict) -> tuple:
    """(workers, supervisors) among the job's Python processes (not mpiexec nor its
    proxies): under mpiexec each rank forks (mpi/sentinel.py), the child does the MPI
    work and the parent only waits; a Python process with a Python child is such a
    parent."""
    py = {pid for pid, (_, argv0, _) in peaks.items() if Path(argv0).name.startswith("python")}
    parents = {peaks[pid][2] for pid in py} & py
    workers = {pid: peaks[pid][0] for pid in py - parents}
    supervisors = {pid: peaks[pid][0] for pid in parents}
    return workers, supervisors


def run_cmd(cmd, timeout: float = CALL_TIMEOUT, memory: bool = False) -> dict:
    """Run one command in its own process group; on timeout kill that group.  Also meters
    the CPU time the rest of the machine used meanwhile (busy time from /proc/stat less the
    command's own, from its rusage): a noise indicator.  ``memory``: sample the peak RSS
    (VmHWM) of every process of the job every MEM_POLL_SECONDS while it runs."""
    j0, c0 = _cpu_jiffies(), _children_cpu()
    t0 = time.perf_counter()
    try:
        proc = subprocess.Popen([str(c) for c in cmd], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True, start_new_session=True)
    except OSError as e:
        return {"returncode": None, "stdout": "", "stderr": str(e), "wall_seconds": 0.0,
                "error": f"cannot start: {e}"}
    peaks = {}                                   # pid -> (largest VmHWM seen, argv[0])
    try:
        if memory:
            deadline = time.perf_counter() + timeout
            while True:
                for pid, parent in descendants(proc.pid):
                    got = _peak_rss_kib(pid)
                    if got and got[0] >= peaks.get(pid, (0,))[0]:
                        peaks[pid] = (*got, parent)
                try:
                    # communicate() may be called again after its timeout: the output read
                    # so far is kept
                    out, err = proc.communicate(
                        timeout=max(0.01, min(MEM_POLL_SECONDS, deadline - time.perf_counter())))
                    break
                except subprocess.TimeoutExpired:
                    if time.perf_counter() >= deadline:
                        raise
        else:
            out, err = proc.communicate(timeout=timeout)
        error = None
    except subprocess.TimeoutExpired:
        try:
            os.killpg(proc.pid, signal.SIGKILL)      # the group this call started
        except ProcessLookupError:
            pass
        out, err = proc.communicate()
        error = f"timed out after {timeout:g} s (process group killed)"
    wall = time.perf_counter() - t0
    j1, c1 = _cpu_jiffies(), _children_cpu()
    own = c1 - c0
    other = steal = None
    if j0 and j1:
        tick = os.sysconf("SC_CLK_TCK")
        other = max(0.0, (j1[0] - j0[0]) / tick - own)
        steal = (j1[1] - j0[1]) / tick
    res = {"returncode": proc.returncode, "stdout": out, "stderr": err,
           "wall_seconds": wall, "error": error, "cpu_seconds": own,
           "other_cpu_seconds": other, "steal_seconds": steal}
    if memory:
        workers, supervisors = _python_peaks(peaks)
        res["rank_peak_rss_MiB"] = sorted((k / 1024 for k in workers.values()), reverse=True)
        res["supervisor_peak_rss_MiB"] = sorted((k / 1024 for k in supervisors.values()), reverse=True)
        res["all_processes_peak_rss_MiB"] = sum(p[0] for p in peaks.values()) / 1024
    return res


def last_json(text: str):
    for line in reversed(text.strip().splitlines()):
        line = line.strip()
        if line.startswith("{"):
            try:
                return json.loads(line)
            except ValueError:
                continue
    return None


def tail(text: str, n: int = 600) -> str:
    text = (text or "").strip()
    return text if len(text) <= n else "..." + text[-n:]


# ---------------------------------------------------------------------------- ping-pong

def pingpong_worker(outfile: str) -> int:
    """The hidden mode: run under ``mpiexec -n 2``; rank 0 writes the table to OUTFILE."""
    from mpi4py import MPI
    comm = MPI.COMM_WORLD
    rank, size = comm.Get_rank(), comm.Get_size()
    if size != 2:
        if rank == 0:
            print(f"{PROG}: --pingpong needs exactly 2 ranks, got {size}", file=sys.stderr)
        return 1
    peer = 1 - rank
    rows = []
    for nbytes in PP_SIZES:
        sbuf = np.ones(nbytes, dtype=np.uint8)
        rbuf = np.zeros(nbytes, dtype=np.uint8)

        def timed(seconds, min_trips, max_trips):
            """Rank 0 pings until ``seconds`` have passed (and at least ``min_trips``), then
            sends an empty stop message; rank 1 answers every ping."""
            if rank == 1:
                st = MPI.Status()
                while True:
                    comm.Recv(rbuf, source=peer, tag=MPI.ANY_TAG, status=st)
                    if st.Get_tag() == TAG_STOP:
                        return None
                    comm.Send(sbuf, dest=peer, tag=TAG_PONG)
            stamps = np.zeros(max_trips)
            k = 0
            t_end = time.perf_counter() + seconds
            while k < max_trips:
                t0 = time.perf_counter()
                comm.Send(sbuf, dest=peer, tag=TAG_PING)
                comm.Recv(rbuf, source=peer, tag=TAG_PONG)
                t1 = time.perf_counter()
                stamps[k] = t1 - t0
                k += 1
                if k >= min_trips and t1 >= t_end:
                    break
            comm.Send(np.zeros(0, dtype=np.uint8), dest=peer, tag=TAG_STOP)
            return stamps[:k]

        timed(PP_WARMUP_SECONDS, 3, PP_MAX_TRIPS)      # warm up (connections, page faults)
        comm.Barrier()
        t0 = time.perf_counter()
        stamps = timed(PP_SECONDS, PP_MIN_TRIPS, PP_MAX_TRIPS)
        total = time.perf_counter() - t0
        count = len(stamps) if stamps is not None else 0
        if rank == 0:
            half = stamps / 2
            rows.append({"bytes": nbytes, "round_trips": count,
                         "half_rtt_median_us": float(np.median(half) * 1e6),
                         "half_rtt_min_us": float(half.min() * 1e6),
                         "half_rtt_mean_us": float(half.mean() * 1e6),
                         "seconds": total})
    if rank == 0:
        info = {"rows": rows, "mpi_vendor": list(MPI.get_vendor())}
        with open(outfile, "w", encoding="utf-8") as fh:
            json.dump(info, fh)
    return 0


def fit_alpha_beta(rows, key="half_rtt_median_us") -> dict:
    b = np.array([r["bytes"] for r in rows], dtype=float)
    t = np.array([r[key] for r in rows], dtype=float) * 1e-6
    a = np.column_stack([np.ones_like(b), b])
    (alpha, inv_bw), *_ = np.linalg.lstsq(a, t, rcond=None)
    # the same model fitted to relative error (each size counts alike): alpha is better
    # determined, since the plain fit is dominated by the large messages
    w = 1.0 / t
    (alpha_r, inv_bw_r), *_ = np.linalg.lstsq(a * w[:, None], t * w, rcond=None)
    pred = alpha + b * inv_bw
    return {"alpha_us": alpha * 1e6, "bandwidth_GBps": (1.0 / inv_bw) / 1e9 if inv_bw > 0 else None,
            "method": f"ordinary least squares of {key} over all {len(rows)} sizes",
            "max_relative_error": float(np.max(np.abs(pred - t) / t)),
            "relative_fit": {"alpha_us": alpha_r * 1e6,
                             "bandwidth_GBps": (1.0 / inv_bw_r) / 1e9 if inv_bw_r > 0 else None,
                             "method": "least squares of relative error (weights 1/t), for comparison"}}


def bench_pingpong(tmp: Path) -> dict:
    out = tmp / "pingpong.json"
    cmd = [shutil.which("mpiexec") or "mpiexec", "-n", 2, sys.executable, Path(__file__).resolve(),
           "--pingpong", out]
    r = run_cmd(cmd)
    res = {"command": "mpiexec -n 2 python3 scripts/bench_scaling.py --pingpong OUT",
           "sizes_bytes": PP_SIZES, "seconds_per_size": PP_SECONDS, "min_round_trips": PP_MIN_TRIPS,
           "timing": "half of each round trip (Send then Recv of a numpy uint8 buffer); "
                     "median over the round trips of each size",
           "wall_seconds": r["wall_seconds"]}
    if r["error"] or r["returncode"] != 0 or not out.exists():
        res["error"] = r["error"] or f"exit status {r['returncode']}: {tail(r['stderr'])}"
        res["fit"] = None
        return res
    data = json.loads(out.read_text())
    res["rows"] = data["rows"]
    res["mpi_vendor"] = data.get("mpi_vendor")
    fit = fit_alpha_beta(data["rows"])
    if not (fit["alpha_us"] > 0 and fit["bandwidth_GBps"]):
        fit["note"] = ("the ordinary fit gave a non-positive alpha or bandwidth; the model uses "
                       "the relative fit instead")
        fit["used"] = fit["relative_fit"]
    res["fit"] = fit
    return res


def used_fit(pp) -> tuple:
    """(alpha seconds, bandwidth B/s) of this machine, or (None, None)."""
    fit = pp.get("fit")
    if not fit:
        return None, None
    f = fit.get("used", fit)
    if not (f["alpha_us"] and f["alpha_us"] > 0 and f["bandwidth_GBps"]):
        return None, None
    return f["alpha_us"] * 1e-6, f["bandwidth_GBps"] * 1e9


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


# ---------------------------------------------------------------------------- model

def networks(pp) -> list:
    alpha, bw = used_fit(pp)
    nets = [{"name": "1 Gbit/s switched", "alpha_s": 50e-6, "bandwidth_Bps": 1e9 / 8, "shared": False},
            {"name": "100 Gbit/s switched", "alpha_s": 2e-6, "bandwidth_Bps": 100e9 / 8, "shared": False},
            {"name": "10 Mbit/s shared Ethernet (the paper)", "alpha_s": 1e-3,
             "bandwidth_Bps": 10e6 / 8, "shared": True}]
    if alpha is not None:
        nets.append({"name": "this machine (ping-pong)", "alpha_s": alpha, "bandwidth_Bps": bw,
                     "shared": False})
    return nets


def exchange_bytes(n: int, hosts: int, solver: str = "rbgs") -> int:
    """Bytes one slave sends per exchange: its ghost rows of n+2 cells to each
    neighbour (none for one slave, one neighbour for two, two from three on)."""
    return min(2, hosts - 1) * ROWS_PER_EXCHANGE[solver] * (n + 2) * BYTES_PER_CELL


def transfer_seconds(n, hosts, net, solver="rbgs") -> float:
    if hosts < 2:
        return 0.0
    b = exchange_bytes(n, hosts, solver) * (hosts if net["shared"] else 1)
    return EXCHANGES_PER_SWEEP[solver] * (net["alpha_s"] + b / net["bandwidth_Bps"])


def predict(c, n, hosts, net, solver="rbgs") -> float:
    reduce = math.ceil(math.log2(hosts)) * net["alpha_s"] / CHECK_EVERY if hosts > 1 else 0.0
    return c * n * n / hosts + transfer_seconds(n, hosts, net, solver) + reduce


def bench_model(fig6, pp) -> dict:
    c_per_n = {}
    for p in fig6["points"]:
        if p["solver"] == FIG6_SOLVER and p["slaves"] == 1 and "sweep_seconds" in p:
            c_per_n[p["n"]] = p["sweep_seconds"] / p["n"] ** 2
    if not c_per_n:
        return {"error": "no S=1 figure 6 run"}
    c_n = TARGET_N if TARGET_N in c_per_n else max(c_per_n)
    c = c_per_n[c_n]
    nets = networks(pp)
    tables = []
    for net in nets:
        for n in MODEL_SIZES:
            t = [predict(c, n, h, net) for h in MODEL_HOSTS]
            best = int(np.argmin(t))
            meas = {f"H{h}": (fig6_point(fig6, n, h) or {}).get("sweep_seconds") for h in (1, 2)}
            ratio = {k: (t[MODEL_HOSTS.index(int(k[1:]))] / v if v else None) for k, v in meas.items()}
            tables.append({"network": net["name"], "n": n, "hosts": MODEL_HOSTS, "predicted_seconds": t,
                           "best_hosts": MODEL_HOSTS[best], "best_seconds": t[best],
                           "best_at_range_edge": best == len(MODEL_HOSTS) - 1,
                           "speedup_at_best": t[0] / t[best],
                           "measured_seconds_figure6": meas, "predicted_over_measured": ratio})
    return {"formula": "t(H) = c n^2 / H + E (alpha + bytes / bandwidth) + ceil(log2 H) alpha / 8",
            "solver": FIG6_SOLVER, "exchanges_per_sweep_E": EXCHANGES_PER_SWEEP[FIG6_SOLVER],
            "bytes_per_exchange": "sent by one slave: neighbours x ghost rows (2 for rbgs) x (n + 2) x 10 B (8 B float64 + 2 B "
                                  "int16 per ghost cell), neighbours = min(2, H - 1), so no exchange "
                                  "term at H = 1; on the shared medium multiplied by H",
            "duplex": "switched networks are full duplex: sends and receives overlap, both "
                      "neighbours in parallel",
            "allreduce": "one float64 Allreduce every 8 sweeps: ceil(log2 H) latencies",
            "c_seconds_per_cell": c, "c_from_n": c_n,
            "c_per_n": {str(k): v for k, v in sorted(c_per_n.items())},
            "c_note": "c = S=1 sweep time / n^2; at small n it includes the fixed per-sweep "
                      "overhead, so it is larger there",
            "networks": nets, "hosts": MODEL_HOSTS, "sizes": MODEL_SIZES, "tables": tables,
            "measured_beside": "measured_seconds_figure6 H1/H2 = figure 6's S=1/S=2 on this one "
                               "machine (both slaves share its memory bandwidth)"}


# ---------------------------------------------------------------------------- targets

def bench_targets(fig6, pp, runner: Runner) -> list:
    out = []
    for solver in ("rbgs", "jacobi"):
        a, b = fig6_point(fig6, TARGET_N, 1, solver), fig6_point(fig6, TARGET_N, 2, solver)
        sp = a["sweep_seconds"] / b["sweep_seconds"] if a and b else None
        out.append({"name": f"(a) {solver} n={TARGET_N}: speed-up 1 -> 2 slaves", "measured": sp,
                    "limit": f">= {SPEEDUP_MIN}", "pass": sp is not None and sp >= SPEEDUP_MIN,
                    "detail": (f"S=1 {a['sweep_seconds'] * 1e3:.2f} ms, S=2 {b['sweep_seconds'] * 1e3:.2f} "
                               f"ms per sweep" if a and b else "run missing")})
    b = fig6_point(fig6, TARGET_N, 2)
    hf = b["halo_fraction"] if b else None
    out.append({"name": f"(b1) rbgs n={TARGET_N} S=2: measured halo fraction", "measured": hf,
                "limit": f"<= {HALO_MAX}", "pass": hf is not None and hf <= HALO_MAX,
                "detail": "time inside the exchange calls / loop, incl. waiting for the slower neighbour"})
    alpha, bw = used_fit(pp)
    mod = None
    if b and alpha is not None:
        net = {"alpha_s": alpha, "bandwidth_Bps": bw, "shared": False}
        mod = transfer_seconds(TARGET_N, 2, net, "rbgs") / b["sweep_seconds"]
    out.append({"name": f"(b2) rbgs n={TARGET_N} S=2: modelled transfer cost", "measured": mod,
                "limit": f"<= {HALO_MAX}", "pass": mod is not None and mod <= HALO_MAX,
                "detail": (f"E={EXCHANGES_PER_SWEEP['rbgs']} x (alpha {alpha * 1e6:.2f} us + "
                           f"{exchange_bytes(TARGET_N, 2)} B / "
                           f"{bw / 1e9:.2f} GB/s) / sweep time" if alpha is not None else "no ping-pong fit")})
    runs = [r for r in runner.all_runs if r["slaves"] >= 1 and "master_cpu_fraction" in r]
    worst = max(runs, key=lambda r: r["master_cpu_fraction"]) if runs else None
    mc = worst["master_cpu_fraction"] if worst else None
    out.append({"name": "(c) rank 0 CPU, max over all runs", "measured": mc,
                "limit": f"<= {MASTER_CPU_MAX}", "pass": mc is not None and mc <= MASTER_CPU_MAX,
                "median_over_runs": (float(np.median([r["master_cpu_fraction"] for r in runs]))
                                     if runs else None),
                "detail": (f"worst: n={worst['n']} S={worst['slaves']} {worst['solver']} "
                           f"K={worst['max_sweeps']}; median "
                           f"{np.median([r['master_cpu_fraction'] for r in runs]):.3f} over {len(runs)} runs"
                           if worst else "no runs")})
    return out


# ---------------------------------------------------------------------------- levels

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


# ---------------------------------------------------------------------------- multigrid

MG_SIZES = [1024, 2048, 4096]
MG_SIZES_QUICK = [512, 1024]
MG_TARGET_N = 4096                         # the targets' size (--quick: its largest size)
MG_MODEL_SIZES = [4096, 8192]
MG_MODEL_HOSTS = list(range(1, 65))
MG_PLOT_HOSTS = [1, 2, 4, 8, 16, 32, 64]
MG_CALL_TIMEOUT = 600.0                    # 4096^2 takes about 2 minutes a run here
MG_MPI_TIMEOUT = 120                       # --mpi-timeout: a loaded 2-core host is slow, not lost
MG_SEED = 1
MG_WARMUP_N = 320                          # 99000 free cells: above one process's direct solve
# the distributed cycle (docs/mpi.md, "The multigrid round"), per cycle:
MG_EXCHANGES = 3                           # after the correction, in the sweep, after the narrow pass
MG_GHOST_ROWS = 2                          # config.ghost_depth: strips of four rows or more
MG_GATHER_DOUBLES = 14                     # per level-1 node: ~9 operator entries + diag rhs lam sm sl
MG_GATHER_MESSAGES = 6                     # arrays each slave sends the coarse rank (tags 200-205)
MG_SCATTER_BYTES = 8                       # one float64 factor per level-1 node
MG_REDUCTIONS = 2                          # the reduced gap, then the true residual
MG_NODES_PER_CELL = 0.25                   # level 1: one node per 2x2 block (more where walls split one)
MG_SPEEDUP_MIN = 1.8
MG_EXCHANGE_MAX = 0.10


def mg_map(tmp: Path, n: int) -> dict:
    """rooms(n, seed=1) as .npy; start and goal: the free cells of the largest
    4-connected component nearest to the top-left and bottom-right corners."""
    from scipy import ndimage
    from harmonic_mpi.maps.synthetic import rooms
    blocked = rooms(n, seed=MG_SEED)
    lab, count = ndimage.label(~blocked)         # the default structure: 4-connected
    sizes = np.bincount(lab.ravel())
    sizes[0] = 0
    comp = lab == int(np.argmax(sizes))
    ys, xs = np.nonzero(comp)
    i0, i1 = int(np.argmin(xs + ys)), int(np.argmax(xs + ys))
    path = tmp / f"rooms{n}.npy"
    np.save(path, blocked)
    return {"n": n, "path": path, "start": (int(xs[i0]), int(ys[i0])), "goal": (int(xs[i1]), int(ys[i1])),
            "free_cells": int((~blocked).sum()), "component_cells": int(comp.sum()),
            "components": int(count)}


def mg_run(m: dict, ranks) -> dict:
    """One solve: ``ranks`` None = one process, else ``mpiexec -n ranks``."""
    plan = [sys.executable, "-m", "harmonic_mpi.cli.plan", m["path"], "--start", *m["start"],
            "--goal", *m["goal"], "--solver", "multigrid", "--format", "json"]
    cmd = plan if ranks is None else [shutil.which("mpiexec") or "mpiexec", "-n", ranks, *plan,
                                      "--mpi-timeout", MG_MPI_TIMEOUT]
    label = "1 process" if ranks is None else f"mpiexec -n {ranks}"
    load = os.getloadavg()
    r = run_cmd(cmd, MG_CALL_TIMEOUT, memory=True)
    rec = {"n": m["n"], "mode": "one process" if ranks is None else "mpiexec", "ranks": ranks or 1,
           "slaves": 0 if ranks is None else ranks - 1, "exit_status": r["returncode"],
           "wall_seconds": r["wall_seconds"], "loadavg_before": list(load),
           "cpu_seconds": r.get("cpu_seconds"), "other_cpu_seconds": r.get("other_cpu_seconds"),
           "steal_seconds": r.get("steal_seconds"),
           "rank_peak_rss_MiB": r.get("rank_peak_rss_MiB"), "supervisor_peak_rss_MiB": r.get("supervisor_peak_rss_MiB"),
           "peak_rss_sum_MiB": sum(r.get("rank_peak_rss_MiB") or []) or None,
           "all_processes_peak_rss_MiB": r.get("all_processes_peak_rss_MiB")}
    out = last_json(r["stdout"]) if not r["error"] else None
    if r["error"] or not out or r["returncode"] not in (0, 3) or "solve_seconds" not in out:
        why = r["error"] or (f"exit status {r['returncode']}" if r["returncode"] not in (0, 3)
                             else "no result JSON on stdout")
        last = (tail(r["stderr"], 300).splitlines() or [""])[-1]
        rec["error"] = f"{label} n={m['n']}: {why}" + (f": {last}" if last else "")
        log(f"    {rec['error']}")
        return rec
    cycles = out.get("sweeps") or 0
    rec.update(solver=out.get("solver"), solved_by=out.get("solved_by"), cycles=cycles,
               converged=out.get("converged"), residual=out.get("residual"),
               solve_seconds=out.get("solve_seconds"), compile_seconds=out.get("compile_seconds"),
               notes=out.get("notes"))
    if ranks is None:
        rec["seconds_per_cycle"] = rec["solve_seconds"] / cycles if cycles else None
    else:
        t = out.get("timing") or {}
        rec.update(seconds_per_cycle=t.get("sweep_seconds"), coarse_fraction=t.get("coarse_fraction"),
                   halo_fraction=t.get("halo_fraction"), master_cpu_fraction=t.get("master_cpu_fraction"),
                   decomposition_rows=(out.get("decomposition") or {}).get("rows"),
                   reported_ranks=out.get("ranks"))
        if rec["seconds_per_cycle"] is not None and cycles:
            rec["loop_seconds"] = rec["seconds_per_cycle"] * cycles
            rec["outside_loop_seconds"] = rec["solve_seconds"] - rec["loop_seconds"]
        if out.get("ranks") != ranks:
            rec["warning"] = f"the JSON says {out.get('ranks')} ranks"
    if out.get("solver") != "multigrid" or out.get("solved_by") not in (None, "multigrid"):
        rec["warning"] = f"solver {out.get('solver')}, solved by {out.get('solved_by')}"
    return rec


def mg_transfers(n: int, nodes1: float, hosts: int, net: dict) -> dict:
    """Seconds per cycle in communication on ``hosts`` slaves (one a host), by term."""
    if hosts < 2:
        return {"halo": 0.0, "gather": 0.0, "scatter": 0.0, "reduce": 0.0}
    a, bw = net["alpha_s"], net["bandwidth_Bps"]
    halo_bytes = min(2, hosts - 1) * MG_GHOST_ROWS * (n + 2) * BYTES_PER_CELL
    if net["shared"]:
        halo_bytes *= hosts                 # every slave's halo crosses the one medium
    away = nodes1 * (hosts - 1) / hosts     # the level-1 nodes not on the coarse rank
    # the gather and the scatter all go through the coarse rank's link, one message
    # after the other, so they are serial there on any network
    return {"halo": MG_EXCHANGES * (a + halo_bytes / bw),
            "gather": MG_GATHER_MESSAGES * (hosts - 1) * a + MG_GATHER_DOUBLES * 8 * away / bw,
            "scatter": (hosts - 1) * a + MG_SCATTER_BYTES * away / bw,
            "reduce": MG_REDUCTIONS * math.ceil(math.log2(hosts)) * a}


def mg_predict(fit: dict, n: int, cells: float, hosts: int, net: dict) -> dict:
    nodes1 = cells * MG_NODES_PER_CELL
    tr = mg_transfers(n, nodes1, hosts, net)
    fine = fit["c_f_seconds_per_cell"] * cells / hosts
    coarse = fit["t_coarse_seconds_per_node"] * nodes1
    return {"seconds": fine + coarse + sum(tr.values()), "fine": fine, "coarse": coarse, **tr}


def mg_fit(points: list, pp) -> dict:
    """c_f and t_coarse from the one- and two-slave runs at the largest n that has both."""
    alpha, bw = used_fit(pp)
    here = {"alpha_s": alpha, "bandwidth_Bps": bw, "shared": False} if alpha is not None else None
    sizes = sorted({p["n"] for p in points if p.get("slaves") == 1 and p.get("seconds_per_cycle")}
                   & {p["n"] for p in points if p.get("slaves") == 2 and p.get("seconds_per_cycle")})
    if not sizes:
        return {"error": "no n with both a one-slave and a two-slave multigrid run"}
    per_n = {}
    for n in sizes:
        est = []
        for h in (1, 2):
            p = next(q for q in points if q["n"] == n and q.get("slaves") == h and q.get("seconds_per_cycle"))
            t, cf, hf = p["seconds_per_cycle"], p["coarse_fraction"] or 0.0, p["halo_fraction"] or 0.0
            cells = p["cells"]
            nodes1 = cells * MG_NODES_PER_CELL
            gs = 0.0
            if here is not None:
                tr = mg_transfers(n, nodes1, h, here)
                gs = tr["gather"] + tr["scatter"]
            est.append({"slaves": h, "seconds_per_cycle": t, "coarse_fraction": cf, "halo_fraction": hf,
                        "c_f_seconds_per_cell": (1 - cf - hf) * t * h / cells,
                        "t_coarse_seconds_per_node": max(0.0, cf * t - gs) / nodes1,
                        "modelled_gather_scatter_seconds": gs})
        per_n[n] = est
    n = max(sizes)
    est = per_n[n]
    cells = next(q["cells"] for q in points if q["n"] == n)
    # least squares of the smoothing part, fine(H) = c_f N / H, over H = 1, 2
    xs = [cells / e["slaves"] for e in est]
    ys = [(1 - e["coarse_fraction"] - e["halo_fraction"]) * e["seconds_per_cycle"] for e in est]
    c_f = sum(x * y for x, y in zip(xs, ys)) / sum(x * x for x in xs)
    t_c = float(np.mean([e["t_coarse_seconds_per_node"] for e in est]))
    fit = {"n": n, "cells": cells, "c_f_seconds_per_cell": c_f, "t_coarse_seconds_per_node": t_c,
           "from": est, "per_n": {str(k): v for k, v in per_n.items()},
           "method": "c_f: least squares of (1 - coarse_fraction - halo_fraction) x seconds per "
                     "cycle = c_f N / H over the one- and two-slave runs; t_coarse: the mean over "
                     "both runs of (coarse_fraction x seconds per cycle - the modelled gather and "
                     "scatter on this machine's ping-pong network) / level-1 nodes"}
    if here is not None:
        fit["check_this_machine"] = [
            {"slaves": e["slaves"], "measured": e["seconds_per_cycle"],
             "predicted": mg_predict(fit, n, cells, e["slaves"], here)["seconds"]} for e in est]
    return fit


def mg_model(points: list, pp, free_share: float) -> dict:
    fit = mg_fit(points, pp)
    if "error" in fit:
        return fit
    tables = []
    for net in networks(pp):
        for n in MG_MODEL_SIZES:
            cells = free_share * n * n
            pred = [mg_predict(fit, n, cells, h, net) for h in MG_MODEL_HOSTS]
            t = [p["seconds"] for p in pred]
            best = int(np.argmin(t))
            serial = pred[0]["coarse"]
            tables.append({"network": net["name"], "n": n, "cells": cells, "hosts": MG_MODEL_HOSTS,
                           "seconds_per_cycle": t, "speedup_vs_1": [t[0] / x for x in t],
                           "best_hosts": MG_MODEL_HOSTS[best], "best_seconds": t[best],
                           "best_speedup": t[0] / t[best],
                           "best_at_range_edge": best == len(MG_MODEL_HOSTS) - 1,
                           "coarse_share_at_1": serial / t[0], "amdahl_limit": t[0] / serial,
                           "terms_at_best": pred[best],
                           "terms_at_64": pred[-1]})
    return {"formula": "t(H) = c_f N / H + t_coarse N1 + E (alpha + halo bytes / bw) "
                       "+ (6 (H-1) alpha + 14 x 8 B x N1 (H-1)/H / bw) "
                       "+ ((H-1) alpha + 8 B x N1 (H-1)/H / bw) + 2 ceil(log2 H) alpha, per cycle",
            "terms": {"N": "relaxing cells (the map's free cells; for 8192 the 4096 map's free share "
                           "x n^2)",
                      "N1": f"level-1 nodes, {MG_NODES_PER_CELL} N (one per 2x2 block)",
                      "fine": "c_f N / H: each slave's level-1 build, correction and smoothing of "
                              "its strip",
                      "coarse": "t_coarse N1: the coarse rank's serial solve of levels >= 1 (the "
                                "others wait); assumed linear in N1",
                      "halo": f"E = {MG_EXCHANGES} exchanges a cycle of {MG_GHOST_ROWS} ghost rows x "
                              f"(n + 2) x {BYTES_PER_CELL} B to each of min(2, H - 1) neighbours, "
                              "both at once (full duplex); x H on the shared medium",
                      "gather": f"{MG_GATHER_MESSAGES} messages from each of the H - 1 other slaves "
                                f"(serial at the coarse rank) and {MG_GATHER_DOUBLES} doubles per "
                                "level-1 node not on the coarse rank through its link",
                      "scatter": "one message to each other slave, 8 B per level-1 node",
                      "reduce": f"{MG_REDUCTIONS} reductions a cycle (gap, true residual), "
                                "ceil(log2 H) latencies each"},
            "amdahl_limit": "t(1) / (t_coarse N1) = 1 / the coarse share of a one-slave cycle: the "
                            "speed-up no H can pass while the coarse solve stays on one rank",
            "fit": fit, "networks": networks(pp), "hosts": MG_MODEL_HOSTS, "sizes": MG_MODEL_SIZES,
            "free_share": free_share, "tables": tables}


def bench_multigrid(tmp: Path, pp, quick: bool) -> dict:
    sizes = MG_SIZES_QUICK if quick else MG_SIZES
    out = {"sizes": sizes, "seed": MG_SEED, "solver": "multigrid", "tol": "the CLI default (1e-6)",
           "map": f"harmonic_mpi.maps.synthetic.rooms(n, seed={MG_SEED}) saved as .npy; start and goal "
                  "the free cells of the largest 4-connected component nearest to the top-left "
                  "and bottom-right corners",
           "commands": {"one process": "python3 -m harmonic_mpi.cli.plan ROOMS.npy --start X Y --goal X Y "
                                       "--solver multigrid --format json",
                        "mpiexec": f"mpiexec -n P python3 -m harmonic_mpi.cli.plan ... --mpi-timeout "
                                   f"{MG_MPI_TIMEOUT} (P = 2: one slave, P = 3: two slaves; strips)"},
           "fields": {"solve_seconds": "the CLI's solve_seconds (one process: the solve with its "
                                       "hierarchy set-up; mpiexec: from the set-up until the field)",
                      "cycles": "the CLI's sweeps (multigrid cycles)",
                      "seconds_per_cycle": "mpiexec: timing.sweep_seconds (the slowest slave's loop / "
                                           "cycles, no set-up); one process: solve_seconds / cycles, "
                                           "set-up included",
                      "outside_loop_seconds": "mpiexec: solve_seconds - the loop: rank 0's hierarchy "
                                              "and the sends, the slaves' set-up, the final gather",
                      "coarse_fraction": "the largest share of a slave's loop in the coarse gather, "
                                         "solve (or the wait for it) and scatter",
                      "halo_fraction": "the largest share of a slave's loop in halo exchanges "
                                       "(waits for a slower neighbour included)",
                      "peak_rss_sum_MiB": f"the sum over the job's ranks of each one's peak RSS "
                                          f"(VmHWM from /proc, sampled every {MEM_POLL_SECONDS} s; "
                                          "under mpiexec a rank is the forked child that does the "
                                          "MPI work, mpi/sentinel.py): each rank's own peak, not "
                                          "one moment's total, so an upper bound of the job's "
                                          "peak; growth in a rank's last sample interval is "
                                          "missed. The waiting parents (supervisor_peak_rss_MiB, "
                                          "about 33 MiB each, mostly pages their child shares), "
                                          "mpiexec and its proxies are only in "
                                          "all_processes_peak_rss_MiB",
                      "other_cpu_seconds": "the machine's busy CPU time during the run less the "
                                           "run's own: other processes (noise)"},
           "timeout_seconds_per_call": MG_CALL_TIMEOUT, "cores": os.cpu_count(),
           "oversubscribed": "mpiexec -n 3 runs 3 ranks on this machine's cores; rank 0 mostly "
                             "sleeps", "loadavg_before": list(os.getloadavg()), "maps": [], "runs": []}
    # numba's cache (compiling in a fresh tree takes a minute) and the page cache, before timing
    m = mg_map(tmp, MG_WARMUP_N)
    out["warmup"] = []
    for ranks in (None, 3):
        w = mg_run(m, ranks)
        out["warmup"].append({k: w.get(k) for k in ("n", "ranks", "wall_seconds", "compile_seconds", "error")})
    m["path"].unlink(missing_ok=True)
    for n in sizes:
        m = mg_map(tmp, n)
        out["maps"].append({k: (str(v) if k == "path" else v) for k, v in m.items()})
        log(f"  n={n}: start {m['start']} goal {m['goal']}, {m['free_cells']} free cells")
        for ranks in (None, 2, 3):
            rec = mg_run(m, ranks)
            rec["cells"] = m["free_cells"]
            out["runs"].append(rec)
            if "error" not in rec:
                log(f"    {rec['mode']:11s} P={rec['ranks']}: {rec['solve_seconds']:8.2f} s  "
                    f"{rec['cycles']} cycles  {rec['seconds_per_cycle']:.4f} s/cycle  "
                    f"coarse {fmt(rec.get('coarse_fraction'))}  halo {fmt(rec.get('halo_fraction'))}  "
                    f"rss {fmt(rec['peak_rss_sum_MiB'], '.0f')} MiB  wall {rec['wall_seconds']:.1f} s  "
                    f"other cpu {fmt(rec['other_cpu_seconds'], '.1f')} s")
        m["path"].unlink(missing_ok=True)
    out["loadavg_after"] = list(os.getloadavg())
    out["failed"] = [r["error"] for r in out["runs"] if "error" in r]
    out["disturbed_runs"] = [{"n": r["n"], "ranks": r["ranks"], "other_cpu_seconds": r["other_cpu_seconds"],
                              "wall_seconds": r["wall_seconds"]} for r in out["runs"]
                             if (r.get("other_cpu_seconds") or 0) > NOISY_OTHER_CPU * r["wall_seconds"]]
    big = max(out["maps"], key=lambda mm: mm["n"])
    out["model"] = mg_model(out["runs"], pp, big["free_cells"] / big["n"] ** 2)
    return out


def mg_point(mg, n, slaves):
    return next((r for r in (mg or {}).get("runs", []) if r["n"] == n and r["slaves"] == slaves
                 and "error" not in r), None)


def mg_targets(mg: dict) -> list:
    n = MG_TARGET_N if MG_TARGET_N in mg["sizes"] else max(mg["sizes"])
    one, s1, s2 = mg_point(mg, n, 0), mg_point(mg, n, 1), mg_point(mg, n, 2)
    out = []
    sp = s1["solve_seconds"] / s2["solve_seconds"] if s1 and s2 else None
    spc = s1["seconds_per_cycle"] / s2["seconds_per_cycle"] if s1 and s2 else None
    # with the coarse solve serial, two slaves can at best halve the rest of the cycle
    cs = s1["coarse_fraction"] if s1 else None
    ceiling = 1 / (cs + (1 - cs) / 2) if cs is not None else None
    out.append({"name": f"(mg-a) multigrid n={n}: two slaves against one", "measured": sp,
                "limit": f">= {MG_SPEEDUP_MIN}", "pass": sp is not None and sp >= MG_SPEEDUP_MIN,
                "per_cycle_ceiling": ceiling,
                "detail": (f"solve_seconds {s1['solve_seconds']:.2f} s -> {s2['solve_seconds']:.2f} s "
                           f"({s1['cycles']} -> {s2['cycles']} cycles); per cycle "
                           f"{s1['seconds_per_cycle']:.3f} -> {s2['seconds_per_cycle']:.3f} s = {spc:.2f}x; "
                           f"the one-slave coarse share {cs:.2f} caps the per-cycle speed-up of two "
                           f"slaves at {ceiling:.2f}x even with free communication"
                           if sp else "run missing")})
    out.append({"name": f"(mg-a2) multigrid n={n}: two slaves against one, per cycle", "measured": spc,
                "limit": f">= {MG_SPEEDUP_MIN}", "pass": spc is not None and spc >= MG_SPEEDUP_MIN,
                "detail": "timing.sweep_seconds: the loop only, without the set-up on rank 0"
                          if spc else "run missing"})
    ex = (s2["halo_fraction"] + s2["coarse_fraction"]) if s2 else None
    out.append({"name": f"(mg-b) multigrid n={n} S=2: exchanges + coarse share", "measured": ex,
                "limit": f"<= {MG_EXCHANGE_MAX}", "pass": ex is not None and ex <= MG_EXCHANGE_MAX,
                "detail": (f"halo_fraction {s2['halo_fraction']:.3f} + coarse_fraction "
                           f"{s2['coarse_fraction']:.3f} of the loop: the time a slave spends not "
                           "building, correcting or smoothing its own strip (halo waits, the coarse "
                           "gather, the coarse solve or the wait for it, the scatter); each fraction "
                           "is the largest over the slaves. Of solve_seconds: "
                           f"{ex * s2['loop_seconds'] / s2['solve_seconds']:.3f}" if s2 else "run missing")})
    r = one["solve_seconds"] / s2["solve_seconds"] if one and s2 else None
    out.append({"name": f"(mg-c) multigrid n={n}: one process / mpiexec -n 3", "measured": r,
                "limit": "> 1", "pass": r is not None and r > 1,
                "detail": (f"solve_seconds {one['solve_seconds']:.2f} s (one process) vs "
                           f"{s2['solve_seconds']:.2f} s (-n 3); wall {one['wall_seconds']:.1f} s vs "
                           f"{s2['wall_seconds']:.1f} s" if r else "run missing")})
    return out


def draw_multigrid(mg: dict, a, b) -> None:
    runs = [r for r in mg["runs"] if "error" not in r]
    for slaves, mk, lab in ((0, "k^--", "one process (solve / cycles, set-up included)"),
                            (1, "o-", "mpiexec -n 2 (one slave)"), (2, "s-", "mpiexec -n 3 (two slaves)")):
        pts = sorted((r["n"], r["seconds_per_cycle"]) for r in runs if r["slaves"] == slaves)
        if pts:
            a.plot(*zip(*pts), mk, label=lab)
    for r in runs:
        if r.get("coarse_fraction") is not None:
            a.annotate(f"c {r['coarse_fraction']:.2f}\nh {r['halo_fraction']:.2f}",
                       (r["n"], r["seconds_per_cycle"]), fontsize=6, textcoords="offset points",
                       xytext=(4, -14 if r["slaves"] == 1 else 4))
    a.set(title="multigrid, rooms maps: seconds per cycle\n(c: coarse, h: halo fraction of the loop)",
          xlabel="n (n x n map)", ylabel="seconds per cycle", xscale="log", yscale="log")
    a.set_xticks(mg["sizes"], [str(n) for n in mg["sizes"]])
    a.set_xticks([], minor=True)
    a.legend(fontsize=7)
    model = mg["model"]
    if "tables" not in model:
        b.text(0.5, 0.5, f"no model: {model.get('error')}", ha="center", transform=b.transAxes)
        return
    colours = {}
    for tab in model["tables"]:
        ls = "-" if tab["n"] == MG_MODEL_SIZES[0] else "--"
        kw = {"color": colours[tab["network"]]} if tab["network"] in colours else {}
        line, = b.plot(tab["hosts"], tab["speedup_vs_1"], ls, label=f"{tab['network']}, n={tab['n']}", **kw)
        colours[tab["network"]] = line.get_color()
        b.plot([tab["best_hosts"]], [tab["best_speedup"]], "*", color=line.get_color(), markersize=12,
               markeredgecolor="k")
    lim = model["tables"][0]["amdahl_limit"]
    b.axhline(lim, color="gray", ls=":", label=f"Amdahl limit of the serial coarse solve ({lim:.2f})")
    fit = model["fit"]
    s1, s2 = mg_point(mg, fit["n"], 1), mg_point(mg, fit["n"], 2)
    if s1 and s2:
        b.plot([2], [s1["seconds_per_cycle"] / s2["seconds_per_cycle"]], "kx", markersize=10, mew=2,
               label=f"measured here, n={fit['n']}")
    b.set(title=f"alpha-beta model of a multigrid cycle (fitted at n={fit['n']}):\n"
                "speed-up over one slave (star: best H)",
          xlabel="hosts H (one slave each)", ylabel="speed-up per cycle", xscale="log", yscale="log")
    b.set_xticks(MG_PLOT_HOSTS, [str(h) for h in MG_PLOT_HOSTS])
    b.set_xticks([], minor=True)
    b.legend(fontsize=6)


# ---------------------------------------------------------------------------- plot

def draw_relaxation(result, ax, cmap) -> None:
    """Figures 6 and 5 and the sweep model, on the first two rows of ``ax``."""
    fig6, fig5, model = result["figure6"], result["figure5"], result["model"]
    # figure 6
    a = ax[0, 0]
    curves = [(n, FIG6_SOLVER) for n in fig6["sizes"]] + [(TARGET_N, "jacobi")]
    for i, (n, solver) in enumerate(curves):
        pts = [p for p in fig6["points"] if p["n"] == n and p["solver"] == solver and "sweep_seconds" in p]
        if not pts:
            continue
        col = cmap(i / max(len(curves) - 1, 1)) if solver == FIG6_SOLVER else "red"
        ls = "-" if solver == FIG6_SOLVER else "--"
        s = [p["slaves"] for p in pts]
        t = [p["sweep_seconds"] for p in pts]
        a.plot(s, t, ls, color=col, label=f"n={n}" + ("" if solver == FIG6_SOLVER else " jacobi"))
        for p in pts:
            a.plot([p["slaves"]], [p["sweep_seconds"]], "s" if p["slaves_exceed_cores"] else "o",
                   color=col, markerfacecolor="none" if p["oversubscribed"] else col, markersize=7)
    a.plot([], [], "o", color="gray", markerfacecolor="none", label="hollow: S+1 ranks > cores")
    a.plot([], [], "s", color="gray", markerfacecolor="none", label="hollow square: S > cores")
    a.set(title=f"Figure 6: time of one {FIG6_SOLVER} sweep vs slaves ({fig6['cores']} cores)",
          xlabel="slaves S (P = S + 1 ranks)", ylabel="seconds per sweep", yscale="log",
          xticks=fig6["slaves"])
    a.legend(fontsize=7, ncol=2)
    # figure 5: time per sweep and sweeps
    a = ax[0, 1]
    pts = fig5["points"]
    n = [q["n"] for q in pts]
    for s, mk in (("S1", "o-"), ("S2", "s-")):
        a.plot(n, [q["rbgs_seconds_per_sweep"][s] or np.nan for q in pts], mk, label=f"rbgs per sweep, {s}")
    jn = [q["n"] for q in pts if "jacobi_seconds_per_sweep" in q]
    for s, mk in (("S1", "o:"), ("S2", "s:")):
        a.plot(jn, [q["jacobi_seconds_per_sweep"][s] or np.nan for q in pts if "jacobi_seconds_per_sweep" in q],
               mk, label=f"jacobi per sweep, {s}")
    a.set(title="Figure 5: time per sweep and sweeps to converge", xlabel="n (n x n room)",
          ylabel="seconds per sweep", yscale="log", xscale="log")
    b = a.twinx()
    cn = [q["n"] for q in pts if "jacobi_single_process" in q]
    cs = [q["jacobi_single_process"]["sweeps"] for q in pts if "jacobi_single_process" in q]
    b.plot(cn, cs, "k^-", label=f"jacobi sweeps to {TOL:g} (right)")
    for q in pts:
        if "jacobi_single_process" in q and not q["jacobi_single_process"]["converged"]:
            b.annotate("capped", (q["n"], q["jacobi_single_process"]["sweeps"]), fontsize=7,
                       textcoords="offset points", xytext=(3, 4))
    b.set(ylabel="sweeps", yscale="log")
    h1, l1 = a.get_legend_handles_labels()
    h2, l2 = b.get_legend_handles_labels()
    a.legend(h1 + h2, l1 + l2, fontsize=7, loc="upper left")
    # figure 5: total
    a = ax[1, 0]
    tot = [q for q in pts if "total_seconds" in q]
    tn = [q["n"] for q in tot]
    for key, mk, lab in (("S1", "o-", "S=1 (sweeps x rbgs sweep)"), ("S2", "s-", "S=2 (sweeps x rbgs sweep)"),
                         ("jacobi_timed_S1", "o:", "S=1 (sweeps x jacobi sweep)"),
                         ("jacobi_timed_S2", "s:", "S=2 (sweeps x jacobi sweep)"),
                         ("single_process_jacobi", "k^--", "single process jacobi")):
        a.plot(tn, [q["total_seconds"][key] or np.nan for q in tot], mk, label=lab)
    for pp in fig5["paper"]:
        mk = "v" if pp["bound"] == "upper" else "*"
        a.plot([pp["n"]], [pp["total_seconds"]], mk, color="red", markersize=12,
               label=f"paper: {pp['note']}")
    a.set(title="Figure 5: total time to converge", xlabel="n", ylabel="seconds", yscale="log")
    a.legend(fontsize=7)
    # model
    a = ax[1, 1]
    if "tables" in model:
        styles = iter(["o-", "s--", "^-", "D:", "v-."])
        for tab in model["tables"]:
            if tab["n"] != TARGET_N:
                continue
            line, = a.plot(tab["hosts"], tab["predicted_seconds"], next(styles, "o-"), label=tab["network"],
                           markerfacecolor="none")
            a.plot([tab["best_hosts"]], [tab["best_seconds"]], "*", color=line.get_color(), markersize=16,
                   markeredgecolor="k")
        meas = [(s, (fig6_point(fig6, TARGET_N, s) or {}).get("sweep_seconds")) for s in (1, 2)]
        meas = [(s, t) for s, t in meas if t]
        if meas:
            a.plot(*zip(*meas), "kx", markersize=10, mew=2, label="measured here (S=1, 2)")
        a.set(title=f"alpha-beta model, n={TARGET_N} {FIG6_SOLVER} (star: best H)",
              xlabel="hosts H (one slave each)", ylabel="predicted seconds per sweep",
              xscale="log", yscale="log")
        a.set_xticks(MODEL_HOSTS)
        a.set_xticklabels([str(h) for h in MODEL_HOSTS])
        a.legend(fontsize=7)


def run_balance(tmp: Path, pp, quick: bool) -> dict:
    def comm_seconds(n, hosts, net):
        reduce = math.ceil(math.log2(hosts)) * net["alpha_s"] / CHECK_EVERY if hosts > 1 else 0.0
        return transfer_seconds(n, hosts, net) + reduce
    return balance_section.bench_balance(tmp, networks(pp), quick, shutil.which("harmonic-plan"),
                                         shutil.which("mpiexec"), comm_seconds)


def draw(result, path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    full, mg = "figure6" in result, result.get("multigrid")
    bal = result.get("balance") if "error" not in result.get("balance", {"error": 1}) else None
    rows = (2 if full else 0) + (1 if mg else 0) + (1 if bal else 0)
    fig, ax = plt.subplots(rows, 2, figsize=(14, 5.25 * rows), squeeze=False)
    if full:
        draw_relaxation(result, ax, plt.get_cmap("viridis"))
    if mg:
        draw_multigrid(mg, ax[(2 if full else 0), 0], ax[(2 if full else 0), 1])
    if bal:
        balance_section.draw(bal, ax[-1])
    for a in ax.flat:
        a.grid(True, which="both", alpha=0.3)
    m = result["machine"]
    fig.suptitle(f"bench_scaling{' (quick)' if result['config']['quick'] else ''}: {m['cpu_model']}, "
                 f"{m['cores']} cores, {m['mpi_library']}, {m['date']}", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.98))          # room for the suptitle
    fig.savefig(path, dpi=100)
    plt.close(fig)


# ---------------------------------------------------------------------------- report

def fmt(x, spec=".3f"):
    if x is None:                          # as wide as the number would have been
        width = spec.split(".")[0]
        return format("n/a", f">{width}") if width.isdigit() else "n/a"
    return format(x, spec)


def print_summary(result) -> None:
    m = result["machine"]
    print(f"machine: {m['cpu_model']}, {m['cores']} cores, python {m['python']}, numpy {m['numpy']}, "
          f"mpi4py {m['mpi4py']}, {m['mpi_library']}, {m['date']}"
          f"{'  [quick]' if result['config']['quick'] else ''}")
    pp = result["pingpong"]
    if pp.get("fit"):
        f = pp["fit"]
        print(f"ping-pong fit: alpha {fmt(f['alpha_us'], '.2f')} us, bandwidth {fmt(f['bandwidth_GBps'], '.2f')} GB/s"
              f"  (relative fit: {fmt(f['relative_fit']['alpha_us'], '.2f')} us, "
              f"{fmt(f['relative_fit']['bandwidth_GBps'], '.2f')} GB/s)")
    else:
        print(f"ping-pong: failed ({pp.get('error')})")
    if "figure6" in result:
        print_relaxation(result)
    if result.get("multigrid"):
        print_multigrid(result["multigrid"])
    print()
    print(f"{'target':48s} {'measured':>10} {'limit':>8}  result")
    for row in result["targets"]:
        extra = f"  ({row['detail']})" if row.get("detail") else ""
        print(f"{row['name']:48s} {fmt(row['measured'], '10.4f')} {row['limit']:>8}  "
              f"{'PASS' if row['pass'] else 'MISS'}{extra}")
    nz = result.get("noise")
    if nz and nz["runs"]:
        print(f"\nnoise: other processes used {nz['other_cpu_seconds_total']:.1f} CPU-s during the "
              f"{nz['runs']} mpiexec runs (max {nz['other_cpu_seconds_max']:.2f} s in one); "
              f"{len(nz['disturbed_runs'])} runs disturbed (> {NOISY_OTHER_CPU:g} x their wall time)")
    fails = result.get("runs_failed") or []
    if fails:
        print(f"\n{len(fails)} mpiexec runs failed (see runs_failed in the JSON)")
    print(f"\ntotal benchmark time {result['total_seconds']:.0f} s")


def print_multigrid(mg) -> None:
    print()
    print(f"multigrid (rooms maps): {'n':>5} {'mode':>12} {'solve s':>8} {'cycles':>6} {'s/cycle':>8} "
          f"{'coarse':>6} {'halo':>6} {'RSS MiB':>8} {'other cpu s':>11}")
    for r in mg["runs"]:
        mode = "1 process" if r["slaves"] == 0 else f"-n {r['ranks']}"
        if "error" in r:
            print(f"{'':24s}{r['n']:5d} {mode:>12} FAILED: {r['error']}")
            continue
        print(f"{'':24s}{r['n']:5d} {mode:>12} {r['solve_seconds']:8.2f} {r['cycles']:6d} "
              f"{r['seconds_per_cycle']:8.4f} {fmt(r.get('coarse_fraction'), '6.3f')} "
              f"{fmt(r.get('halo_fraction'), '6.3f')} {fmt(r['peak_rss_sum_MiB'], '8.0f')} "
              f"{fmt(r['other_cpu_seconds'], '11.1f')}")
    print(f"  load average before {mg['loadavg_before'][0]:.2f}, after {mg['loadavg_after'][0]:.2f}")
    mod = mg["model"]
    if "tables" not in mod:
        print(f"  model: {mod.get('error')}")
        return
    f = mod["fit"]
    print(f"  model (fit at n={f['n']}): c_f {f['c_f_seconds_per_cell'] * 1e9:.1f} ns/cell, t_coarse "
          f"{f['t_coarse_seconds_per_node'] * 1e9:.1f} ns per level-1 node; Amdahl limit "
          f"{mod['tables'][0]['amdahl_limit']:.2f}x")
    for c in f.get("check_this_machine", []):
        print(f"    S={c['slaves']}: measured {c['measured']:.4f} s/cycle, model {c['predicted']:.4f}")
    print(f"  {'network':38s} " + " ".join(f"{'n=' + str(n) + ' best H (x)':>22}" for n in MG_MODEL_SIZES))
    for net in mod["networks"]:
        cells = []
        for n in MG_MODEL_SIZES:
            t = next(t for t in mod["tables"] if t["network"] == net["name"] and t["n"] == n)
            c = f"{t['best_hosts']} ({t['best_speedup']:.2f}x, {t['best_seconds']:.3g} s)"
            cells.append(f"{c:>22}")
        print(f"  {net['name']:38s} " + " ".join(cells))


def print_relaxation(result) -> None:
    fig6 = result["figure6"]
    print()
    print(f"figure 6: ms per sweep (speed-up vs S=1), best of {REPEATS}; * = oversubscribed (S+1 > cores), "
          f"~ = the {REPEATS} runs differ by > 25%")
    print(f"{'n':>6} {'solver':>6} " + " ".join(f"{'S=' + str(s):>17}" for s in fig6["slaves"]))
    for n, solver in [(n, FIG6_SOLVER) for n in fig6["sizes"]] + [(TARGET_N, "jacobi")]:
        cells = []
        for s in fig6["slaves"]:
            p = next((q for q in fig6["points"] if q["n"] == n and q["slaves"] == s and q["solver"] == solver),
                     None)
            if p is None:
                cells.append(f"{'':>17}")
            elif "sweep_seconds" not in p:
                cells.append(f"{'FAILED':>17}")
            else:
                c = (f"{p['sweep_seconds'] * 1e3:.3f} ({p['speedup_vs_1']:.2f})"
                     f"{'~' if (p.get('spread') or 0) > 0.25 else ''}{'*' if p['oversubscribed'] else ' '}")
                cells.append(f"{c:>17}")
        if any(c.strip() for c in cells):
            print(f"{n:6d} {solver:>6} " + " ".join(cells))
    f5 = result["figure5"]
    print()
    print(f"figure 5: {'n':>4} {'sweeps':>8} {'rbgs S1 s':>10} {'S2 s':>9} {'jac S1 s':>9} {'S2 s':>9} "
          f"{'1-proc s':>9}   (total time)")
    for q in f5["points"]:
        if "total_seconds" not in q:
            continue
        t, j = q["total_seconds"], q["jacobi_single_process"]
        print(f"          {q['n']:4d} {j['sweeps']:8d}{'' if j['converged'] else '*'} {fmt(t['S1'], '10.2f')} "
              f"{fmt(t['S2'], '9.2f')} {fmt(t['jacobi_timed_S1'], '9.2f')} {fmt(t['jacobi_timed_S2'], '9.2f')} "
              f"{fmt(t['single_process_jacobi'], '9.2f')}")
    print(f"  paper ({PAPER_SETUP}): " + "; ".join(p["note"] for p in f5["paper"]))
    mod = result["model"]
    if "tables" in mod:
        print()
        print(f"model: best hosts H (predicted ms per sweep), c = {mod['c_seconds_per_cell'] * 1e9:.2f} ns/cell "
              f"(n={mod['c_from_n']})")
        print(f"{'network':38s} " + " ".join(f"{'n=' + str(n):>14}" for n in MODEL_SIZES))
        for net in mod["networks"]:
            cells = []
            for n in MODEL_SIZES:
                tab = next(t for t in mod["tables"] if t["network"] == net["name"] and t["n"] == n)
                c = f"{tab['best_hosts']} ({tab['best_seconds'] * 1e3:.3g})"
                cells.append(f"{c:>14}")
            print(f"{net['name']:38s} " + " ".join(cells))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Scaling benchmark of the distributed relaxation.")
    ap.add_argument("--quick", action="store_true", help="fewer sizes, shorter loops (under ~4 minutes)")
    ap.add_argument("--json", metavar="FILE", help="write the results here (required)")
    ap.add_argument("--png", metavar="FILE", help="draw Figures 6 and 5 and the model here")
    ap.add_argument("--only", choices=("levels", "multigrid", "balance"), help="run one section alone")
    ap.add_argument("--maps", metavar="DIR", default=str(DEFAULT_MAPS),
                    help="Moving AI maps for the levels section")
    ap.add_argument("--pingpong", metavar="OUTFILE", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.pingpong:
        return pingpong_worker(args.pingpong)
    if not args.json:
        print(f"{PROG}: --json FILE is required", file=sys.stderr)
        return 1
    created = [Path(args.json)] if check_writable(PROG, args.json, "--json") else []
    if args.png:
        check_writable(PROG, args.png, "--png", created)
    for tool in ("mpiexec",) if args.only == "multigrid" else ("mpiexec", "harmonic-plan"):
        if not shutil.which(tool):
            print(f"{PROG}: {tool} is not on PATH", file=sys.stderr)
            return 1

    t_start = time.perf_counter()
    quick = args.quick
    target = 0.7 if quick else 1.5
    fig6_sizes = FIG6_SIZES_QUICK if quick else FIG6_SIZES
    fig5_sizes = [n for n in FIG5_SIZES if n <= FIG5_MAX_N_QUICK] if quick else FIG5_SIZES
    jacobi_cap = FIG5_JACOBI_CAP_SECONDS_QUICK if quick else FIG5_JACOBI_CAP_SECONDS
    result = {"config": {"quick": quick, "target_loop_seconds": target, "repeats": REPEATS,
                         "timeout_seconds_per_call": CALL_TIMEOUT, "complete": False}}
    log("machine ...")
    result["machine"] = machine_info()
    cores = result["machine"]["cores"] or 1
    level_maps = LEVEL_MAPS_QUICK if quick else LEVEL_MAPS
    if args.only == "levels":
        with tempfile.TemporaryDirectory(prefix="bench_scaling_") as tmpdir:
            log(f"levels (maps {level_maps}) ...")
            result["levels"] = bench_levels(Runner(Path(tmpdir), cores), Path(args.maps),
                                            level_maps, 1 if quick else REPEATS)
        result["total_seconds"] = time.perf_counter() - t_start
        result["config"]["complete"] = True
        return 0 if write_json(PROG, result, args.json) else 1
    if args.only in ("balance", "multigrid"):
        with tempfile.TemporaryDirectory(prefix="bench_scaling_") as tmpdir:
            log("ping-pong ...")
            result["pingpong"] = bench_pingpong(Path(tmpdir))
            if args.only == "balance":
                log("balance (namespace hosts, cgroup limits) ...")
                result["balance"] = run_balance(Path(tmpdir), result["pingpong"], quick)
                result["targets"] = balance_section.targets(result["balance"])
            else:
                log(f"multigrid (sizes {MG_SIZES_QUICK if quick else MG_SIZES}) ...")
                result["multigrid"] = bench_multigrid(Path(tmpdir), result["pingpong"], quick)
                result["targets"] = mg_targets(result["multigrid"])
        result["total_seconds"] = time.perf_counter() - t_start
        result["config"]["complete"] = True
        if write_outputs(PROG, result, args.json, args.png, lambda path: draw(result, path)):
            return 1
        print_summary(result)
        return 0
    with tempfile.TemporaryDirectory(prefix="bench_scaling_") as tmpdir:
        tmp = Path(tmpdir)
        runner = Runner(tmp, cores)
        log("ping-pong ...")
        result["pingpong"] = bench_pingpong(tmp)
        f = result["pingpong"].get("fit")
        log(f"  alpha {f['alpha_us']:.2f} us, {f['bandwidth_GBps']:.2f} GB/s" if f
            else f"  failed: {result['pingpong'].get('error')}")
        write_json(PROG, result, args.json)
        log(f"figure 6 (sizes {fig6_sizes}) ...")
        result["figure6"] = bench_figure6(runner, fig6_sizes, target)
        write_json(PROG, result, args.json)
        log(f"figure 5 (sizes {fig5_sizes}) ...")
        result["figure5"] = bench_figure5(runner, result["figure6"], fig5_sizes, jacobi_cap,
                                          0.7 if quick else 1.0, 0.3 if quick else 0.5)
        write_json(PROG, result, args.json)
        log(f"levels (maps {level_maps}) ...")
        result["levels"] = bench_levels(runner, Path(args.maps), level_maps, 1 if quick else REPEATS)
        write_json(PROG, result, args.json)
        log(f"multigrid (sizes {MG_SIZES_QUICK if quick else MG_SIZES}) ...")
        result["multigrid"] = bench_multigrid(tmp, result["pingpong"], quick)
        write_json(PROG, result, args.json)
        log("balance (namespace hosts, cgroup limits) ...")
        result["balance"] = run_balance(tmp, result["pingpong"], quick)
    result["model"] = bench_model(result["figure6"], result["pingpong"])
    result["targets"] = (bench_targets(result["figure6"], result["pingpong"], runner)
                         + mg_targets(result["multigrid"]) + balance_section.targets(result["balance"]))
    result["runs_failed"] = [r for r in runner.all_runs if "error" in r]
    others = [r["other_cpu_seconds"] for r in runner.all_runs if r.get("other_cpu_seconds") is not None]
    busy = [r for r in runner.all_runs if (r.get("other_cpu_seconds") or 0) > NOISY_OTHER_CPU * r["wall_seconds"]]
    result["noise"] = {
        "other_cpu_seconds": "per run: the machine's busy CPU time during the run (/proc/stat) less "
                             "the run's own (rusage of its processes): other processes, kernel threads",
        "runs": len(others), "other_cpu_seconds_total": float(sum(others)) if others else None,
        "other_cpu_seconds_max": float(max(others)) if others else None,
        "disturbed_runs": [{"n": r["n"], "slaves": r["slaves"], "solver": r["solver"],
                            "section": r["section"], "other_cpu_seconds": r["other_cpu_seconds"],
                            "wall_seconds": r["wall_seconds"]} for r in busy],
        "disturbed_rule": f"other_cpu_seconds > {NOISY_OTHER_CPU} x the run's wall time"}
    result["runs_total"] = len(runner.all_runs)
    result["total_seconds"] = time.perf_counter() - t_start
    result["config"]["complete"] = True
    if write_outputs(PROG, result, args.json, args.png, lambda path: draw(result, path)):
        return 1
    print_summary(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
