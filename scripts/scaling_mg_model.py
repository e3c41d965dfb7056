"""The alpha-beta model of a multigrid cycle with the coarse levels distributed.

A cycle on H slaves (strips, one slave a host) costs

    t(H) = fine + relaxed + gathered + exchanges

- fine = c_f N / H: each slave's restriction, correction and smoothing of its cells;
- relaxed = sum over the relaxed levels l = 1..D of k_l N_l v_l / H: their relaxation,
  build and correction, spread over the parts; level l is visited v_l = 2^(l-1) times
  a cycle (a V-cycle from the grid, a W-cycle below level 1);
- gathered = c G(D): the coarse rank's solve of level D+1 and below, which the other
  slaves wait for; G(D) = 2^D sum_m N_(D+1+m) 2^m node visits a cycle (D = 0, one slave:
  the whole coarse hierarchy);
- exchanges: the cells' halo, each relaxed level's node swaps (3 a visit, 8 B a ghost
  node) and shares (2 messages a visit of the level above: 16 B a ghost node, 8 B a
  cross entry), level D+1's gathers (6 messages from each other slave, serial at the
  coarse rank, 14 doubles a node) and scatters (8 B a node), and 2 reductions of
  ceil(log2 H) latencies.

D(H) is ``partition.choose_distributed``'s: a level is relaxed while it has
DISTRIBUTE_ABOVE nodes a part and each strip keeps two aligned blocks of rows.
Every constant is fitted from one run's cycle breakdown (the slaves' clocks) at the
largest n measured: c_f and the one-slave c from the one-slave run, k_l and the
gathered c from the two-slave run.  Larger maps scale the measured levels' node
counts by the cells, and add levels at the measured ratio until one holds at most
``COARSEST`` nodes.
"""
from __future__ import annotations

import math

import numpy as np

from scaling_model import networks
from scaling_pingpong import used_fit

MODEL_SIZES = [4096, 16384]
MODEL_HOSTS = list(range(1, 65))
TARGET = {"n": 16384, "hosts": 64, "network": "100 Gbit/s switched", "min_speedup": 30.0}
COARSEST = 96                   # hierarchy.build's coarsest level, nodes
GHOST_ROWS = 2                  # the cells' halo: config.ghost_depth for strips of 4+ rows
CELL_EXCHANGES = 3              # a cycle: after the correction, in the sweep, after the narrow pass
BYTES_PER_CELL = 10             # float64 mantissa + int16 level
SWAPS_PER_VISIT = 3             # part._visit: after each relax and after the correction
SHARE_MESSAGES = 2              # part._share: the cross couplings, then sm and sl
CROSS_PER_GHOST = 3             # transposed couplings a ghost node brings (its diagonal neighbours too)
GATHER_MESSAGES = 6             # part._gather: data, diag, rhs, lam, sm, sl
GATHER_DOUBLES = 14             # per node: ~9 couplings + diag, rhs, lam, sm, sl
REDUCTIONS = 2                  # a cycle: the gap, then the true residual


def relaxed_levels(nodes, n: int, hosts: int, above: int) -> int:
    """``partition.choose_distributed`` for ``hosts`` strips of an n-row map."""
    if hosts < 2:
        return 0
    d, rows = 0, n // hosts
    while d < len(nodes) - 1 and nodes[d] >= above * hosts:
        if rows < 2 * 2 ** (d + 2):
            break
        d += 1
    return d


def gathered_visits(nodes, d: int) -> float:
    """G(D): node visits a cycle of the levels the coarse rank solves."""
    return 2.0 ** d * sum(nodes[d + m] * 2.0 ** m for m in range(len(nodes) - d))


def scaled_nodes(nodes, n_fit: int, n: int) -> list:
    """Each level's nodes at n from those measured at n_fit, the levels added below
    at the mean ratio of the measured levels' shrinking."""
    f = (n / n_fit) ** 2
    out = [x * f for x in nodes]
    ratios = [b / a for a, b in zip(nodes[1:-1], nodes[2:-1])] or [0.25]
    r = float(np.mean(ratios))
    while out[-1] * r > COARSEST and f > 1:
        out.append(out[-1] * r)
    return out


def fit(runs: list, nodes: list, n: int) -> dict:
    """The constants from the one- and two-slave runs at ``n`` (their breakdowns)."""
    def run(slaves):
        return next((r for r in runs if r["n"] == n and r.get("slaves") == slaves
                     and r.get("breakdown") and "error" not in r), None)
    one, two = run(1), run(2)
    if one is None or two is None:
        return {"error": f"no one- and two-slave runs with a breakdown at n={n}"}
    cells = one["cells"]

    def total(r, level, phases):
        return 1e-3 * sum(b["ms_per_cycle"].get(f"{level}:{p}", 0.0)
                          for b in r["breakdown"] for p in phases)
    c_f = total(one, 0, ("restrict", "prolong", "smooth")) / cells
    c_one = total(one, 1, ("solve",)) / gathered_visits(nodes, 0)
    d = two.get("relaxed_levels") or 0
    k = [total(two, lv, ("relax", "build", "correct")) / (nodes[lv - 1] * 2.0 ** (lv - 1))
         for lv in range(1, d + 1)]
    c_gathered = (total(two, d + 1, ("solve",)) / gathered_visits(nodes, d)) if d else c_one
    return {"n": n, "cells": cells, "level_nodes": list(nodes), "relaxed_levels_fitted": d,
            "c_f_seconds_per_cell": c_f, "k_seconds_per_node_visit": k,
            "c_gathered_seconds_per_node_visit": c_gathered,
            "c_one_slave_seconds_per_node_visit": c_one,
            "measured_seconds_per_cycle": {"1": one["seconds_per_cycle"], "2": two["seconds_per_cycle"]},
            "method": "c_f: the one-slave run's level-0 restrict + prolong + smooth / cells; "
                      "c (one slave): its level-1 solve / G(0); k_l: the two-slave run's level-l "
                      "relax + build + correct, both parts, / (N_l 2^(l-1)); c (gathered): its "
                      "level D+1 solve / G(D); the node counts from hierarchy.build of the map"}


def predict(f: dict, nodes: list, cells: float, n: int, hosts: int, net: dict, above: int) -> dict:
    a, bw = net["alpha_s"], net["bandwidth_Bps"]
    share = hosts if net["shared"] else 1             # every message crosses the one medium
    d = relaxed_levels(nodes, n, hosts, above)
    k = f["k_seconds_per_node_visit"] or [f["c_gathered_seconds_per_node_visit"]]
    relaxed = sum(k[min(lv, len(k)) - 1] * nodes[lv - 1] * 2.0 ** (lv - 1)
                  for lv in range(1, d + 1)) / hosts
    c = f["c_gathered_seconds_per_node_visit"] if d else f["c_one_slave_seconds_per_node_visit"]
    out = {"relaxed_levels": d, "fine": f["c_f_seconds_per_cell"] * cells / hosts,
           "relaxed": relaxed, "gathered": c * gathered_visits(nodes, d),
           "halo": 0.0, "node_swaps": 0.0, "gather_scatter": 0.0, "reduce": 0.0}
    if hosts > 1:
        out["halo"] = CELL_EXCHANGES * (a + share * GHOST_ROWS * (n + 2) * BYTES_PER_CELL / bw)
        for lv in range(1, d + 1):
            ghosts = nodes[lv - 1] * 2 ** lv / n           # one block row of nodes along a cut
            visits = 2.0 ** (lv - 1)
            out["node_swaps"] += visits * SWAPS_PER_VISIT * (a + share * 8 * ghosts / bw)
            out["node_swaps"] += max(1.0, visits / 2) * (
                SHARE_MESSAGES * a + share * (16 + 8 * CROSS_PER_GHOST) * ghosts / bw)
        g = nodes[d]                                       # level D+1
        away = g * (hosts - 1) / hosts
        gathers = max(1.0, 2.0 ** (d - 1))
        out["gather_scatter"] = gathers * ((GATHER_MESSAGES + 1) * (hosts - 1) * a
                                           + (GATHER_DOUBLES + 1) * 8 * away / bw)
        out["reduce"] = REDUCTIONS * math.ceil(math.log2(hosts)) * a
    out["seconds"] = sum(v for key, v in out.items() if key != "relaxed_levels")
    return out


def mg_model(runs: list, pp, free_share: float, nodes: list | None, above: int) -> dict:
    """The fitted model's tables: seconds a cycle on 1 to 64 hosts, per network and n."""
    if not nodes:
        return {"error": "no level node counts (the hierarchy of the largest map)"}
    sizes = sorted({r["n"] for r in runs if "error" not in r})
    f = fit(runs, nodes, max(sizes))
    if "error" in f:
        return f
    nets = networks(pp)
    alpha, bw = used_fit(pp)
    here = ({"name": "this machine", "alpha_s": alpha, "bandwidth_Bps": bw, "shared": False}
            if alpha is not None else None)
    if here is not None:
        f["check_this_machine"] = [
            {"slaves": h, "measured": f["measured_seconds_per_cycle"][str(h)],
             "predicted": predict(f, nodes, f["cells"], f["n"], h, here, above)["seconds"]}
            for h in (1, 2)]
    tables = []
    for net in nets:
        for n in MODEL_SIZES:
            lv = scaled_nodes(nodes, f["n"], n)
            cells = free_share * n * n
            pred = [predict(f, lv, cells, n, h, net, above) for h in MODEL_HOSTS]
            t = [p["seconds"] for p in pred]
            best = int(np.argmin(t))
            tables.append({"network": net["name"], "n": n, "cells": cells, "level_nodes": lv,
                           "hosts": MODEL_HOSTS, "seconds_per_cycle": t,
                           "speedup_vs_1": [t[0] / x for x in t],
                           "relaxed_levels": [p["relaxed_levels"] for p in pred],
                           "best_hosts": MODEL_HOSTS[best], "best_seconds": t[best],
                           "best_speedup": t[0] / t[best],
                           "best_at_range_edge": best == len(MODEL_HOSTS) - 1,
                           "terms_at_best": pred[best], "terms_at_64": pred[-1]})
    return {"formula": "t(H) = c_f N / H + sum_{l<=D} k_l N_l 2^(l-1) / H + c G(D) + exchanges, "
                       "G(D) = 2^D sum_m N_(D+1+m) 2^m, per cycle (scripts/scaling_mg_model.py)",
            "distribute_above": above, "fit": f, "networks": nets, "hosts": MODEL_HOSTS,
            "sizes": MODEL_SIZES, "free_share": free_share, "tables": tables,
            "target": model_target(tables)}


def model_target(tables: list) -> dict:
    t = next((x for x in tables if x["network"] == TARGET["network"] and x["n"] == TARGET["n"]), None)
    got = t["speedup_vs_1"][MODEL_HOSTS.index(TARGET["hosts"])] if t else None
    return {"name": f"(mg-m) model: {TARGET['hosts']} hosts at {TARGET['n']}^2 over "
                    f"{TARGET['network']}, against one host",
            "measured": got, "limit": f">= {TARGET['min_speedup']}",
            "pass": got is not None and got >= TARGET["min_speedup"],
            "detail": (f"{t['seconds_per_cycle'][0]:.3g} s a cycle on one host, "
                       f"{t['seconds_per_cycle'][MODEL_HOSTS.index(TARGET['hosts'])]:.3g} s on "
                       f"{TARGET['hosts']} ({t['relaxed_levels'][-1]} relaxed levels); terms "
                       + ", ".join(f"{k} {v:.3g}" for k, v in t["terms_at_64"].items()
                                   if k not in ("seconds", "relaxed_levels")) if t else "no table")}
