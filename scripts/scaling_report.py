"""bench_scaling's plot (``--png``) and text summary: Figures 6 and 5 and the sweep
model, the multigrid and balance rows beside them where those ran, and the targets."""
from __future__ import annotations

import numpy as np

import balance_section
from scaling_common import NOISY_OTHER_CPU, TOL, fmt
from scaling_model import MODEL_HOSTS, MODEL_SIZES
from scaling_multigrid import draw_multigrid, print_multigrid
from scaling_relaxation import FIG6_SOLVER, PAPER_SETUP, REPEATS, TARGET_N, fig6_point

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
