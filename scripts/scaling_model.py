"""bench_scaling's ``model`` and ``targets`` of the relaxation: the alpha-beta model of
one sweep on H hosts for a few networks (beside the measured S = 1, 2), and the
speed-up of two slaves, the halo cost and the master's CPU against their limits.
The networks and the exchange's bytes serve the multigrid and balance models too."""
from __future__ import annotations

import math

import numpy as np

from scaling_pingpong import used_fit
from scaling_relaxation import FIG6_SOLVER, TARGET_N, Runner, fig6_point

MODEL_SIZES = [100, 300, 1024, 2048, 4096]
MODEL_HOSTS = [1, 2, 4, 8, 16, 32, 64]
# strip Gauss-Seidel: one exchange a sweep of two ghost rows; Jacobi: one of one row
EXCHANGES_PER_SWEEP = {"rbgs": 1, "jacobi": 1}
ROWS_PER_EXCHANGE = {"rbgs": 2, "jacobi": 1}
BYTES_PER_CELL = 10                        # one float64 (8 B) and one int16 (2 B) per ghost cell
CHECK_EVERY = 8                            # an Allreduce every 8 sweeps (the CLI default)

SPEEDUP_MIN = 1.8
HALO_MAX = 0.05
MASTER_CPU_MAX = 0.10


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
