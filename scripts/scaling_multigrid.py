"""bench_scaling's ``multigrid`` section: the multigrid solver on rooms maps in one
process, under ``mpiexec -n 2`` and ``-n 3`` (solve seconds, cycles, seconds per
cycle, coarse and halo fractions, the ranks' peak RSS), the alpha-beta model of a
cycle fitted to the one- and two-slave runs, its targets, its plot and its table."""
from __future__ import annotations

import json
import math
import os
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

from balance_multigrid import bench_mg_balance, mg_balance_target
from benchlib import log
from harmonic_mpi.multigrid.distributed import CLOCK_ENV
from harmonic_mpi.multigrid.partition import DISTRIBUTE_ABOVE
from scaling_common import MEM_POLL_SECONDS, NOISY_OTHER_CPU, fmt, last_json, run_cmd, tail
from scaling_mg_model import MODEL_SIZES, mg_model

MG_SIZES = [1024, 2048, 4096]
MG_SIZES_QUICK = [512, 1024]
MG_TARGET_N = 4096                         # the targets' size (--quick: its largest size)
MG_PLOT_HOSTS = [1, 2, 4, 8, 16, 32, 64]
MG_CALL_TIMEOUT = 600.0                    # 4096^2 takes about 2 minutes a run here
MG_MPI_TIMEOUT = 120                       # --mpi-timeout: a loaded 2-core host is slow, not lost
MG_SEED = 1
MG_WARMUP_N = 320                          # 99000 free cells: above one process's direct solve
MG_SPEEDUP_MIN = 1.7                       # issue 21: two slaves against one, rooms 4096^2
MG_SPEEDUP_2048_MIN = 1.6                  # and at 2048^2
MG_ONE_PROCESS_MIN = 1.6                   # two slaves against one process, 4096^2
MG_EXCHANGE_MAX = 0.20                     # exchanges + the agglomerated coarse solve, of a cycle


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


def mg_breakdown(folder: str, cycles: int) -> list:
    """Each slave's cycle by level and phase (``multigrid.part``'s clock): milliseconds
    a cycle, one record per rank."""
    out = []
    for f in sorted(Path(folder).glob("rank*.json")):
        d = json.loads(f.read_text())
        out.append({"rank": d["rank"], "part": d["part"], "relaxed": d["relaxed"],
                    "ms_per_cycle": {f"{r['level']}:{r['phase']}": 1e3 * r["seconds"] / cycles
                                     for r in d["rows"]}})
    return out


def mg_run(m: dict, ranks) -> dict:
    """One solve: ``ranks`` None = one process, else ``mpiexec -n ranks``."""
    plan = [sys.executable, "-m", "harmonic_mpi.cli.plan", m["path"], "--start", *m["start"],
            "--goal", *m["goal"], "--solver", "multigrid", "--format", "json"]
    cmd = plan if ranks is None else [shutil.which("mpiexec") or "mpiexec", "-n", ranks, *plan,
                                      "--mpi-timeout", MG_MPI_TIMEOUT]
    label = "1 process" if ranks is None else f"mpiexec -n {ranks}"
    load = os.getloadavg()
    clock_dir = tempfile.mkdtemp(prefix="mg-clock-") if ranks else None
    if clock_dir:                             # each slave writes its cycle's clock there
        os.environ[CLOCK_ENV] = clock_dir
    try:
        r = run_cmd(cmd, MG_CALL_TIMEOUT, memory=True)
    finally:
        os.environ.pop(CLOCK_ENV, None)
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
                   relaxed_levels=(out.get("decomposition") or {}).get("relaxed_levels"),
                   reported_ranks=out.get("ranks"))
        if rec["seconds_per_cycle"] is not None and cycles:
            rec["loop_seconds"] = rec["seconds_per_cycle"] * cycles
            rec["outside_loop_seconds"] = rec["solve_seconds"] - rec["loop_seconds"]
        if out.get("ranks") != ranks:
            rec["warning"] = f"the JSON says {out.get('ranks')} ranks"
        if cycles:
            rec["breakdown"] = mg_breakdown(clock_dir, cycles)
    if clock_dir:
        shutil.rmtree(clock_dir, ignore_errors=True)
    if out.get("solver") != "multigrid" or out.get("solved_by") not in (None, "multigrid"):
        rec["warning"] = f"solver {out.get('solver')}, solved by {out.get('solved_by')}"
    return rec


def mg_level_nodes(m: dict) -> list:
    """The nodes of each coarse level of the map ``m`` (``hierarchy.build``), for the model."""
    from harmonic_mpi.multigrid.hierarchy import build
    from harmonic_mpi.problem import Problem
    return [lv.n for lv in build(Problem.build(np.load(m["path"]), [m["goal"]]).links_p)]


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
        if n == max(sizes):
            out["level_nodes"] = mg_level_nodes(m)
        m["path"].unlink(missing_ok=True)
    out["loadavg_after"] = list(os.getloadavg())
    out["failed"] = [r["error"] for r in out["runs"] if "error" in r]
    out["disturbed_runs"] = [{"n": r["n"], "ranks": r["ranks"], "other_cpu_seconds": r["other_cpu_seconds"],
                              "wall_seconds": r["wall_seconds"]} for r in out["runs"]
                             if (r.get("other_cpu_seconds") or 0) > NOISY_OTHER_CPU * r["wall_seconds"]]
    big = max(out["maps"], key=lambda mm: mm["n"])
    out["model"] = mg_model(out["runs"], pp, big["free_cells"] / big["n"] ** 2, out.get("level_nodes"),
                            DISTRIBUTE_ABOVE)
    log("  balance: the second slave's host held to 50% mid-solve ...")
    out["balance"] = bench_mg_balance(tmp, quick, shutil.which("harmonic-plan"),
                                      shutil.which("mpiexec"), mg_map)
    return out


def mg_point(mg, n, slaves):
    return next((r for r in (mg or {}).get("runs", []) if r["n"] == n and r["slaves"] == slaves
                 and "error" not in r), None)


def _ratio_target(name, a, b, limit, what="solve_seconds"):
    r = a[what] / b[what] if a and b else None
    return {"name": name, "measured": r, "limit": f">= {limit}", "pass": r is not None and r >= limit,
            "detail": (f"{what} {a[what]:.3f} -> {b[what]:.3f} ({a['cycles']} -> {b['cycles']} cycles; "
                       f"relaxed levels {b.get('relaxed_levels')})" if r else "run missing")}


def mg_targets(mg: dict) -> list:
    """Issue 21's scaling targets: two slaves against one and against one process
    (the whole solve, the hierarchy's build and the set-up on rank 0 included), the
    same at 2048^2, and the share of a cycle two slaves spend beyond their own work."""
    n = MG_TARGET_N if MG_TARGET_N in mg["sizes"] else max(mg["sizes"])
    one, s1, s2 = mg_point(mg, n, 0), mg_point(mg, n, 1), mg_point(mg, n, 2)
    out = [_ratio_target(f"(mg-a) multigrid n={n}: two slaves against one", s1, s2, MG_SPEEDUP_MIN),
           _ratio_target(f"(mg-a2) multigrid n={n}: two slaves against one, per cycle", s1, s2,
                         MG_SPEEDUP_MIN, "seconds_per_cycle"),
           _ratio_target(f"(mg-c) multigrid n={n}: one process against two slaves", one, s2,
                         MG_ONE_PROCESS_MIN)]
    m = 2048
    if m in mg["sizes"] and m != n:
        out.append(_ratio_target(f"(mg-d) multigrid n={m}: two slaves against one",
                                 mg_point(mg, m, 1), mg_point(mg, m, 2), MG_SPEEDUP_2048_MIN))
    ex = (s2["halo_fraction"] + s2["coarse_fraction"]) if s2 else None
    out.append({"name": f"(mg-b) multigrid n={n} S=2: exchanges + agglomerated coarse share", "measured": ex,
                "limit": f"<= {MG_EXCHANGE_MAX}", "pass": ex is not None and ex <= MG_EXCHANGE_MAX,
                "detail": (f"halo_fraction {s2['halo_fraction']:.3f} + coarse_fraction "
                           f"{s2['coarse_fraction']:.3f} of the loop: the time a slave spends not "
                           "on its own part's work (the cells' halo waits; the ghost nodes' swaps, the "
                           "gather, the coarse rank's solve or the wait for it, the scatter); each "
                           "fraction is the largest over the slaves" if s2 else "run missing")})
    if "target" in mg.get("model", {}):
        out.append(mg["model"]["target"])
    if "balance" in mg:
        out.append(mg_balance_target(mg["balance"]))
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
        ls = "-" if tab["n"] == MODEL_SIZES[0] else "--"
        kw = {"color": colours[tab["network"]]} if tab["network"] in colours else {}
        line, = b.plot(tab["hosts"], tab["speedup_vs_1"], ls, label=f"{tab['network']}, n={tab['n']}", **kw)
        colours[tab["network"]] = line.get_color()
        b.plot([tab["best_hosts"]], [tab["best_speedup"]], "*", color=line.get_color(), markersize=12,
               markeredgecolor="k")
    b.plot(MG_PLOT_HOSTS, MG_PLOT_HOSTS, ":", color="gray", label="ideal (H)")
    fit = model["fit"]
    s1, s2 = mg_point(mg, fit["n"], 1), mg_point(mg, fit["n"], 2)
    if s1 and s2:
        b.plot([2], [s1["seconds_per_cycle"] / s2["seconds_per_cycle"]], "kx", markersize=10, mew=2,
               label=f"measured here, n={fit['n']}")
    b.set(title=f"alpha-beta model of a multigrid cycle, coarse levels distributed\n(fitted at "
                f"n={fit['n']}): speed-up over one slave (star: best H)",
          xlabel="hosts H (one slave each)", ylabel="speed-up per cycle", xscale="log", yscale="log")
    b.set_xticks(MG_PLOT_HOSTS, [str(h) for h in MG_PLOT_HOSTS])
    b.set_xticks([], minor=True)
    b.legend(fontsize=6)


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
    k = ", ".join(f"{x * 1e9:.0f}" for x in f["k_seconds_per_node_visit"])
    print(f"  model (fit at n={f['n']}): c_f {f['c_f_seconds_per_cell'] * 1e9:.1f} ns/cell, k_l [{k}] ns "
          f"per node visit, the gathered solve {f['c_gathered_seconds_per_node_visit'] * 1e9:.1f} ns "
          f"(one slave's {f['c_one_slave_seconds_per_node_visit'] * 1e9:.1f} ns)")
    for c in f.get("check_this_machine", []):
        print(f"    S={c['slaves']}: measured {c['measured']:.4f} s/cycle, model {c['predicted']:.4f}")
    print(f"  {'network':38s} " + " ".join(f"{'n=' + str(n) + ' best H (x); at 64':>30}" for n in MODEL_SIZES))
    for net in mod["networks"]:
        cells = []
        for n in MODEL_SIZES:
            t = next(t for t in mod["tables"] if t["network"] == net["name"] and t["n"] == n)
            c = f"{t['best_hosts']} ({t['best_speedup']:.1f}x); {t['speedup_vs_1'][-1]:.1f}x"
            cells.append(f"{c:>30}")
        print(f"  {net['name']:38s} " + " ".join(cells))
    tg = mod["target"]
    print(f"  {tg['name']}: {fmt(tg['measured'], '.1f')}x ({tg['limit']})")
