"""What bench_scaling's sections share: the machine record with the MPI library, each
subprocess run under a timeout in its own process group (metering the CPU time the
rest of the machine used meanwhile, and on request the peak RSS of the job's
processes), the JSON a run prints last, and the number format of the summaries."""
from __future__ import annotations

import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from benchlib import descendants, machine_info as base_machine_info

PROG = "bench_scaling"
CALL_TIMEOUT = 300.0                       # seconds, every mpiexec call
TOL = 1e-6
NOISY_OTHER_CPU = 0.1                      # a run is "disturbed" above this share of its wall time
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


# ---------------------------------------------------------------------------- format

def fmt(x, spec=".3f"):
    if x is None:                          # as wide as the number would have been
        width = spec.split(".")[0]
        return format("n/a", f">{width}") if width.isdigit() else "n/a"
    return format(x, spec)
