"""bench_scaling's ``balance`` section: slaves on namespace hosts (scripts/nshosts.py),
one host's ranks held to a share of a core by a cgroup, ``harmonic-plan --solver
rbgs --tol 0`` with ``--balance none``, ``static`` and ``dynamic`` side by side in
one run; the shares and rates over time; and the alpha-beta model with per-host
speeds, extrapolated to a mixed cluster of 64 hosts.

Scenarios (rooms(n, seed=1), a fixed number of sweeps, so every run does the same work):

- ``held_from_start``: two slaves, the second held to 50% from the start.  Target:
  the balanced solve at most 0.75x the even one (the ideal 0.67x).
- ``slowed_mid_run``: two slaves at full speed; a third of the way in, the second is
  held to 50%.  Targets: the cuts move within 2 s; the rest of the solve within 15%
  of the ideal (the sweeps left x the per-sweep time of the static run held from the
  start, the balanced layout for these speeds).
- ``three_unequal``: three slaves at 100/50/25%.  Target: within 20% of the ideal,
  the cells over the sum of the measured rates (what this machine allows: the three
  slaves and the idle master share its cores).
"""
from __future__ import annotations

import json
import math
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from nshosts import PERIOD_US, NsHosts, why_not  # noqa: E402

MODES = ("none", "static", "dynamic")
MIXED = [(32, 1.0), (16, 0.5), (16, 0.25)]      # the 64-host cluster: (hosts, relative speed)


def _map(tmp: Path, n: int) -> tuple:
    from harmonic_mpi.maps.synthetic import rooms
    blocked = rooms(n, seed=1)
    path = tmp / f"balance{n}.npy"
    np.save(path, blocked)
    free = np.argwhere(~blocked)
    return path, tuple(free[0][::-1]), tuple(free[-1][::-1]), int((~blocked).sum())


def _argv(plan, m, sweeps, mode):
    path, start, goal, _ = m
    return [plan, path, "--start", *start, "--goal", *goal, "--solver", "rbgs", "--tol", 0,
            "--max-sweeps", sweeps, "--balance", mode]


def _run(hosts, ranks, argv, during=None) -> dict:
    """One job; ``during(t0)`` runs in a thread while it does (the mid-run limit)."""
    t0 = time.time()
    proc = hosts.start(ranks, argv)
    th = None
    if during is not None:
        th = threading.Thread(target=during, args=(t0,), daemon=True)
        th.start()
    try:
        out, err = proc.communicate(timeout=600)
    except Exception:
        proc.kill()
        proc.communicate()
        raise
    if th is not None:
        th.join(timeout=60)
    try:
        res = json.loads(out)
    except ValueError:
        return {"error": f"exit {proc.returncode}: {err.strip()[-400:]}"}
    row = {"exit": proc.returncode, "solve_seconds": res.get("solve_seconds"),
           "sweeps": res.get("sweeps"), "sweep_seconds": (res.get("timing") or {}).get("sweep_seconds"),
           "wall_seconds": time.time() - t0, "hosts": res.get("hosts"),
           "rows": (res.get("decomposition") or {}).get("rows")}
    if "balance" in res:
        row["balance"] = res["balance"]
    return row


def _ratio(a, b):
    return a / b if a and b else None


def _repeated(hosts, ranks, plan, m, sweeps, reps) -> dict:
    """Each mode ``reps`` times, the modes alternating (the VM's noise drifts), and the
    median run of each (by solve seconds) as the mode's run; every run is kept."""
    tries = {mode: [] for mode in MODES}
    for _ in range(reps):
        for mode in MODES:
            tries[mode].append(_run(hosts, ranks, _argv(plan, m, sweeps, mode)))
    runs = {}
    for mode, rows in tries.items():
        ok = sorted((r for r in rows if r.get("solve_seconds")), key=lambda r: r["solve_seconds"])
        runs[mode] = dict(ok[len(ok) // 2]) if ok else rows[0]
        runs[mode]["all_solve_seconds"] = [r.get("solve_seconds") for r in rows]
        runs[mode]["all_sweep_seconds"] = [r.get("sweep_seconds") for r in rows]
    return runs


def _median_run(rows, key):
    rows = sorted(rows, key=lambda r: r.get(key) or math.inf)
    out = dict(rows[len(rows) // 2])
    out["all_" + key] = [r.get(key) for r in rows]
    return out


def _reference(hosts, plan, m, sweeps, reps) -> dict:
    """Nobody held: one slave (``mpiexec -n 2``) and two (``-n 3``), the medians of
    ``reps`` runs; the per-sweep times the ideals divide."""
    return {"one_slave": _median_run([_run(hosts, 2, _argv(plan, m, sweeps, "none"))
                                      for _ in range(reps)], "sweep_seconds"),
            "two_slaves": _median_run([_run(hosts, 3, _argv(plan, m, sweeps, "none"))
                                       for _ in range(reps)], "sweep_seconds")}


def _ideal(ref: dict, speeds) -> float | None:
    """The sweep time of slaves of these relative speeds with the work split perfectly
    and the exchanges free: the lone full-speed slave's, over the sum of speeds."""
    t = ref["one_slave"].get("sweep_seconds")
    return t / sum(speeds) if t else None


def _machine_ideal(ref: dict, speeds) -> float | None:
    """What this machine allows: two full-speed slaves' sweep time (their exchanges,
    the shared cores included) scaled by 2 / the sum of speeds."""
    t = ref["two_slaves"].get("sweep_seconds")
    return t * 2 / sum(speeds) if t else None


def _held(hosts, plan, m, sweeps, ref, reps) -> dict:
    hosts.limit(hosts.names[2], 0.5)
    try:
        runs = _repeated(hosts, 3, plan, m, sweeps, reps)
    finally:
        hosts.limit(hosts.names[2], None)
    even = runs["none"].get("solve_seconds")
    out = {"limits": [1.0, 0.5], "runs": runs,
           "static_over_even": _ratio(runs["static"].get("solve_seconds"), even),
           "dynamic_over_even": _ratio(runs["dynamic"].get("solve_seconds"), even)}
    ideal, machine = _ideal(ref, [1.0, 0.5]), _machine_ideal(ref, [1.0, 0.5])
    out["ideal_sweep_seconds"], out["machine_ideal_sweep_seconds"] = ideal, machine
    for mode in MODES:
        out[f"{mode}_sweep_over_ideal"] = _ratio(runs[mode].get("sweep_seconds"), ideal)
        out[f"{mode}_sweep_over_machine_ideal"] = _ratio(runs[mode].get("sweep_seconds"), machine)
    out["ideal_over_even"] = (1 / 1.5) / (0.5 / 0.5)
    rates = (runs["dynamic"].get("balance") or {}).get("rates")
    if rates and min(rates) > 0:
        # with the kernel rates the slaves measured: all cells at their sum, against the
        # slowest holding half
        out["ideal_over_even_measured_rates"] = (1 / sum(rates)) / (0.5 / min(rates))
    return out


def _slowed(hosts, plan, m, sweeps, held: dict, ref: dict) -> dict:
    """Three times the sweeps, the limit a second into the loop: the job's set-up
    (start, calibration, blocks) is read off the held run, its wall time less its loop."""
    at = {}
    even = held["runs"]["none"]
    setup = max(0.5, (even.get("wall_seconds") or 2.0) - (even.get("sweep_seconds") or 0) * sweeps)

    def slow_down(t0):
        time.sleep(setup + 1.0)
        at["unix"] = time.time()
        hosts.limit(hosts.names[2], 0.5)

    try:
        run = _run(hosts, 3, _argv(plan, m, 3 * sweeps, "dynamic"), during=slow_down)
    finally:
        hosts.limit(hosts.names[2], None)
    out = {"limits": "1.0, 1.0, then 1.0, 0.5", "run": run, "slowed_unix": at.get("unix"),
           "sweeps": 3 * sweeps, "setup_seconds_estimate": setup}
    if log_starts_after(run, at.get("unix")):
        out["error"] = "the limit came before the loop began (set-up longer than estimated)"
    b = run.get("balance") or {}
    log, t_s = b.get("log") or [], at.get("unix")
    if not log or t_s is None or b.get("loop_end_unix") is None:
        out["error"] = "no balance log, or the limit came after the loop"
        return out
    moves = [e for e in log if e["moved"] and e["unix"] > t_s]
    out["repartition_seconds"] = moves[0]["unix"] - t_s if moves else None
    before = [e for e in log if e["unix"] <= t_s]
    after = [e for e in log if e["unix"] > t_s]
    # sweeps done when the limit came: interpolated between the log rows around it
    if before and after:
        a, c = before[-1], after[0]
        f = (t_s - a["unix"]) / max(c["unix"] - a["unix"], 1e-9)
        done = a["sweeps"] + f * (c["sweeps"] - a["sweeps"])
    else:
        done = 0.0
    rest_sweeps = (run.get("sweeps") or 3 * sweeps) - done
    per_sweep, machine = _ideal(ref, [1.0, 0.5]), _machine_ideal(ref, [1.0, 0.5])
    static = held["runs"]["static"].get("sweep_seconds")
    out["rest_sweeps"] = rest_sweeps
    out["rest_seconds"] = b["loop_end_unix"] - t_s
    out["machine_ideal_rest_seconds"] = rest_sweeps * machine if machine else None
    out["rest_over_machine_ideal"] = _ratio(out["rest_seconds"], out["machine_ideal_rest_seconds"])
    out["rest_over_ideal"] = _ratio(out["rest_seconds"], rest_sweeps * per_sweep if per_sweep else None)
    out["rest_over_static_held"] = _ratio(out["rest_seconds"], rest_sweeps * static if static else None)
    out["ideal_from"] = ("the sweeps left x two free slaves' sweep time x 2 / 1.5 (what this machine "
                         "allows)")
    return out


def log_starts_after(run, t_s) -> bool:
    log = (run.get("balance") or {}).get("log") or []
    return bool(log and t_s and log[0]["unix"] - log[0]["t"] > t_s)


def _three(hosts, plan, m, sweeps, ref, reps) -> dict:
    limits = [1.0, 0.5, 0.25]
    for h, share in zip(hosts.names[1:], limits):
        hosts.limit(h, None if share == 1.0 else share)
    try:
        runs = _repeated(hosts, 4, plan, m, sweeps, reps)
    finally:
        for h in hosts.names[1:]:
            hosts.limit(h, None)
    out = {"limits": limits, "runs": runs,
           "dynamic_over_even": _ratio(runs["dynamic"].get("solve_seconds"),
                                       runs["none"].get("solve_seconds"))}
    ideal, machine = _ideal(ref, limits), _machine_ideal(ref, limits)
    out["ideal_sweep_seconds"], out["machine_ideal_sweep_seconds"] = ideal, machine
    out["sweep_seconds"] = runs["dynamic"].get("sweep_seconds")
    for mode in MODES:
        out[f"{mode}_over_ideal"] = _ratio(runs[mode].get("sweep_seconds"), ideal)
        out[f"{mode}_over_machine_ideal"] = _ratio(runs[mode].get("sweep_seconds"), machine)
    out["ideal_over_even"] = (1 / 1.75) / ((1 / 3) / 0.25)
    # what this machine allows: the three held shares fit its cores (1.75 of them), but
    # the slaves' exchanges with the held ranks wait for their CFS slices
    out["machine_cores"] = os.cpu_count()
    out["ideal_note"] = ("ideal: the lone full-speed slave's sweep time / 1.75 (the work split "
                         "perfectly, the exchanges free); machine ideal: two full-speed slaves' "
                         "sweep time x 2 / 1.75 (this machine's exchanges and shared cores kept)")
    return out


MODEL_SIZES = [1024, 4096, 8192]


def model(pp_networks, rate: float, comm_seconds) -> dict:
    """One rbgs sweep on H hosts of relative speeds s_h (1 = this machine's rate,
    ``rate`` cells per second): even strips take c N / H / min s, balanced ones
    c N / sum s, plus ``comm_seconds(n, H, net)``: bench_scaling's exchange and
    reduction terms."""
    c = 1.0 / rate
    speeds = np.concatenate([np.full(k, s) for k, s in MIXED])
    hosts = [1, 2, 4, 8, 16, 32, 64]
    tables = []
    for net in pp_networks:
        for n in MODEL_SIZES:
            rows = []
            for h in hosts:
                # the first h hosts of the mix, fastest first, then the slower ones spread in
                s = np.sort(speeds[np.linspace(0, len(speeds) - 1, h).round().astype(int)])[::-1]
                comm = comm_seconds(n, h, net)
                even = c * n * n / h / s.min() + comm
                bal = c * n * n / s.sum() + comm
                rows.append({"hosts": h, "speeds_sum": float(s.sum()), "even_seconds": even,
                             "balanced_seconds": bal, "balanced_over_even": bal / even,
                             "speedup_over_one_fast_host": c * n * n / bal})
            tables.append({"network": net["name"], "n": n, "rows": rows})
    return {"formula": "t = c N / H / min(s) + E (alpha + bytes/bandwidth) + ceil(log2 H) alpha / 8 (even); "
                       "c N / sum(s) + the same (balanced)",
            "mix": [{"hosts": k, "speed": s} for k, s in MIXED],
            "host_choice": "H hosts drawn evenly from the 64-host mix (fast, half, quarter speed)",
            "c_seconds_per_cell": c, "c_from": "the fast slave's rate in the held-from-start dynamic run",
            "tables": tables}


def bench_balance(tmp: Path, pp_networks, quick: bool, plan: str, mpiexec: str, comm_seconds) -> dict:
    why = why_not(mpiexec, plan)
    if why:
        return {"error": f"no namespace hosts: {why}"}
    n, sweeps, reps = (512, 1200, 2) if quick else (1024, 500, 3)
    m = _map(tmp, n)
    out = {"n": n, "sweeps": sweeps, "cells": m[3], "solver": "rbgs", "repeats": reps,
           "hosts": "network namespaces on one bridge (scripts/nshosts.py); rank 0 on the first, "
                    "one slave on each other; a held host's cgroup: cpu.cfs_quota_us / cfs_period_us "
                    f"= share x {PERIOD_US} us / {PERIOD_US} us"}
    with NsHosts(4) as hosts:
        ref = out["reference"] = _reference(hosts, plan, m, sweeps, reps)
        out["held_from_start"] = _held(hosts, plan, m, sweeps, ref, reps)
        out["slowed_mid_run"] = _slowed(hosts, plan, m, sweeps, out["held_from_start"], ref)
        out["three_unequal"] = _three(hosts, plan, m, sweeps, ref, reps)
    rates = ((out["held_from_start"]["runs"]["dynamic"].get("balance") or {}).get("rates")) or []
    if rates and rates[0] > 0:
        out["model"] = model(pp_networks, rates[0], comm_seconds)
    return out


def _f(x):
    return "n/a" if x is None else f"{x:.3f}"


def targets(bal: dict) -> list:
    def row(name, value, limit, ok, detail=""):
        return {"name": name, "measured": value, "limit": limit,
                "pass": value is not None and bool(ok(value)), "detail": detail}
    if "error" in bal:
        return [row("balance", None, "", bool, bal["error"])]
    held, slowed, three = bal["held_from_start"], bal["slowed_mid_run"], bal["three_unequal"]
    return [
        row("(bal-a) two slaves, one held to 50%: dynamic/even",
            held.get("dynamic_over_even"), "<= 0.75", lambda v: v <= 0.75,
            f"ideal 0.67; static/even {_f(held.get('static_over_even'))}; dynamic's sweep "
            f"{_f(held.get('dynamic_sweep_over_machine_ideal'))} of the machine's ideal, even's "
            f"{_f(held.get('none_sweep_over_machine_ideal'))}"),
        row("(bal-b) slowed to 50% mid-run: s to the first move", slowed.get("repartition_seconds"),
            "<= 2", lambda v: v <= 2.0),
        row("(bal-c) slowed mid-run: rest / machine's ideal", slowed.get("rest_over_machine_ideal"),
            "<= 1.15", lambda v: v <= 1.15,
            f"{slowed.get('ideal_from', '')}; against the lone slave's ideal "
            f"{_f(slowed.get('rest_over_ideal'))}, against the static run held from the start "
            f"{_f(slowed.get('rest_over_static_held'))}"),
        row("(bal-d) 100/50/25%: sweep / machine's ideal", three.get("dynamic_over_machine_ideal"),
            "<= 1.2", lambda v: v <= 1.2,
            f"against the lone slave's ideal {_f(three.get('dynamic_over_ideal'))}; static "
            f"{_f(three.get('static_over_machine_ideal'))}, even "
            f"{_f(three.get('none_over_machine_ideal'))} of the machine's ideal; dynamic/even "
            f"{_f(three.get('dynamic_over_even'))} (ideal/even {_f(three.get('ideal_over_even'))})"),
    ]


def draw(bal: dict, axes) -> None:
    """Shares and rates over time: the three-slave and mid-run dynamic runs."""
    for ax_share, (name, run) in zip(axes, [("slowed mid-run", bal["slowed_mid_run"].get("run", {})),
                                            ("100/50/25%", bal["three_unequal"]["runs"]["dynamic"])]):
        b = run.get("balance") or {}
        log = b.get("log") or []
        if not log:
            ax_share.set_title(f"{name}: no log")
            continue
        t = np.array([e["t"] for e in log])
        cuts = np.array([e["cuts"] for e in log], dtype=float)
        share = np.diff(cuts, axis=1) / cuts[:, -1:]
        rates = np.array([e["rates"] for e in log]) / 1e6
        for k in range(share.shape[1]):
            ax_share.step(t, share[:, k], where="post", label=f"rank {b['ranks'][k]} rows share")
        ax_rate = ax_share.twinx()
        for k in range(rates.shape[1]):
            ax_rate.plot(t, rates[:, k], ":", marker=".", label=f"rank {b['ranks'][k]} rate")
        if name == "slowed mid-run" and bal["slowed_mid_run"].get("slowed_unix") and log:
            t_s = bal["slowed_mid_run"]["slowed_unix"] - (log[0]["unix"] - log[0]["t"])
            ax_share.axvline(t_s, color="k", lw=0.8)
            ax_share.text(t_s, 0.95, " held to 50%", fontsize=7, va="top")
        ax_share.set_xlabel("seconds into the loop")
        ax_share.set_ylabel("share of the rows")
        ax_rate.set_ylabel("rate, M cells / kernel s")
        ax_share.set_ylim(0, 1)
        ax_share.set_title(f"balance, {name} (n={bal['n']}, rbgs)", fontsize=9)
        ax_share.legend(fontsize=6, loc="upper left")
        ax_rate.legend(fontsize=6, loc="upper right")
