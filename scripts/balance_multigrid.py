"""bench_scaling's multigrid balance (``--only multigrid``; issue 21, item 4): two
slaves on namespace hosts (scripts/nshosts.py), the default solver for a fixed
number of cycles (``--tol 0``), the second slave's host held to 50% by its cgroup a
few cycles into the solve, with ``--balance dynamic`` (multigrid's cuts move between
cycles, ``multigrid.replan``) and ``--balance none`` (they stay) side by side.

Target: the rest of the dynamic solve (from the hold to the loop's end) within 20%
of the machine's ideal: the cycles left x two free slaves' cycle time x 2 / 1.5
(the work split perfectly over speeds 1 and 0.5, this machine's exchanges kept).
"""
from __future__ import annotations

import time
from pathlib import Path

from balance_section import _run
from nshosts import NsHosts, why_not

N, N_QUICK = 4096, 1024
CYCLES, CYCLES_QUICK = 12, 40       # the reference's; the held runs do three times as many
HOLD = 0.5
REST_MAX = 1.2


def _argv(plan, m, cycles, mode):
    return [plan, m["path"], "--start", *m["start"], "--goal", *m["goal"], "--solver", "multigrid",
            "--tol", 0, "--max-sweeps", cycles, "--balance", mode, "--mpi-timeout", 120]


def _cycles_at(log, t_s) -> float:
    """Cycles done when the hold came: interpolated between the log rows around it."""
    before = [e for e in log if e["unix"] <= t_s]
    after = [e for e in log if e["unix"] > t_s]
    if not (before and after):
        return 0.0
    a, c = before[-1], after[0]
    f = (t_s - a["unix"]) / max(c["unix"] - a["unix"], 1e-9)
    return a["sweeps"] + f * (c["sweeps"] - a["sweeps"])


def _held_mid_run(hosts, plan, m, cycles, mode, delay, per_cycle, before=3) -> dict:
    """One run held ``delay`` s after its start (``before`` cycles into its loop, by
    the reference's set-up and cycle time).  A dynamic run's log says when its loop
    ended and how many cycles were left at the hold; ``none`` logs nothing, so its
    rest is its loop less ``before`` free cycles (an estimate, marked as one)."""
    at = {}

    def hold(_t0):
        time.sleep(delay)
        at["unix"] = time.time()
        hosts.limit(hosts.names[2], HOLD)

    try:
        run = _run(hosts, 3, _argv(plan, m, 3 * cycles, mode), during=hold)
    finally:
        hosts.limit(hosts.names[2], None)
    out = {"mode": mode, "run": run, "held_unix": at.get("unix"), "cycles": 3 * cycles}
    if mode == "none" and run.get("sweep_seconds"):
        rest = (run.get("sweeps") or 3 * cycles) - before
        ideal = rest * per_cycle * 2 / (1 + HOLD)
        seconds = run["sweep_seconds"] * (rest + before) - before * per_cycle
        out.update(rest_cycles=rest, rest_seconds=seconds, rest_is_estimate=True,
                   machine_ideal_rest_seconds=ideal, rest_over_machine_ideal=seconds / ideal)
        return out
    b, t_s = run.get("balance") or {}, at.get("unix")
    end = b.get("loop_end_unix")
    log = b.get("log") or []
    if t_s is None or end is None or not log or log[0]["unix"] - log[0]["t"] > t_s or end < t_s:
        out["error"] = "the hold missed the loop (no log, or it came before or after it)"
        return out
    rest = (run.get("sweeps") or 3 * cycles) - _cycles_at(log, t_s)
    ideal = rest * per_cycle * 2 / (1 + HOLD)
    out.update(rest_cycles=rest, rest_seconds=end - t_s, machine_ideal_rest_seconds=ideal,
               rest_over_machine_ideal=(end - t_s) / ideal if ideal else None,
               moves=[{"t": e["unix"] - t_s, "cuts": e["cuts"]} for e in log if e["moved"]])
    return out


def bench_mg_balance(tmp: Path, quick: bool, plan: str, mpiexec: str, mg_map) -> dict:
    why = why_not(mpiexec, plan)
    if why:
        return {"error": f"no namespace hosts: {why}"}
    n, cycles = (N_QUICK, CYCLES_QUICK) if quick else (N, CYCLES)
    m = mg_map(tmp, n)
    out = {"n": n, "cycles": cycles, "hold": HOLD, "solver": "multigrid", "tol": 0,
           "hosts": "network namespaces on one bridge (scripts/nshosts.py); rank 0 on the first, one "
                    "slave on each other; the held host's cgroup quota: 50% of a core",
           "ideal": "the cycles left after the hold x the free two-slave run's cycle time x 2 / 1.5"}
    with NsHosts(3) as hosts:
        ref = out["reference"] = _run(hosts, 3, _argv(plan, m, cycles, "none"))
        per_cycle = ref.get("sweep_seconds")
        if not per_cycle:
            out["error"] = f"the reference run failed: {ref.get('error')}"
            return out
        setup = max(1.0, ref["wall_seconds"] - per_cycle * cycles)
        delay = setup + 3 * per_cycle            # three cycles into the loop
        out["hold_after_seconds"] = delay
        for mode in ("dynamic", "none"):
            out[mode] = _held_mid_run(hosts, plan, m, cycles, mode, delay, per_cycle, 3)
    m["path"].unlink(missing_ok=True)
    d, e = out["dynamic"].get("rest_seconds"), out["none"].get("rest_seconds")
    out["dynamic_rest_over_none"] = d / e if d and e else None
    return out


def mg_balance_target(bal: dict) -> dict:
    dyn = (bal or {}).get("dynamic") or {}
    v = dyn.get("rest_over_machine_ideal")
    none = ((bal or {}).get("none") or {}).get("rest_over_machine_ideal")
    detail = (bal or {}).get("error") or dyn.get("error") or ""
    if not detail and dyn.get("moves"):
        detail = f"{len(dyn['moves'])} move(s), the first {dyn['moves'][0]['t']:.1f} s after the hold"
    elif not detail:
        detail = "no move"
    if none is not None:
        detail += f"; --balance none: {none:.3f} of the ideal"
    return {"name": f"(mg-e) multigrid n={bal.get('n')}: held to 50% mid-solve, rest / machine's ideal",
            "measured": v, "limit": f"<= {REST_MAX}", "pass": v is not None and v <= REST_MAX,
            "detail": detail}
