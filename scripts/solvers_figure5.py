"""bench_solvers' ``figure5`` section: the paper's Figure 5 (open rooms, Jacobi from a
flat start) with the default direct solver beside it, and its plot (``--png``)."""
from __future__ import annotations

from benchlib import log, warm_up
from solvers_kernels import open_room
from solvers_maps import TOL, capped_solve, solver_entry

FIG5_SIZES = [35, 60, 75, 100, 120, 150, 200]
PAPER_FIG5 = [
    {"n": 35, "total_seconds": 2.0, "bound": "upper",
     "note": "the paper: 35 x 35 converged in under 2 s"},
    {"n": 200, "total_seconds": 300.0, "bound": "about",
     "note": "the paper: 200 x 200 about 300 s in total"},
]


# ---------------------------------------------------------------------------- figure 5

def bench_figure5(sizes, jacobi_cap, time_cap) -> dict:
    warm_up()
    rows = []
    for n in sizes:
        p = open_room(n)
        res, used, why = capped_solve(p, "jacobi", jacobi_cap, time_cap, estimate="flat")
        j = solver_entry(res, p, "flat", used, why)
        j["seconds_per_sweep"] = res.seconds / res.sweeps if res.sweeps else None
        res_d, _, _ = capped_solve(p, "direct", None, time_cap)
        d = solver_entry(res_d, p, "corridor", None, "sweeps")
        d["seconds_per_sweep"] = None
        d["note"] = "one sparse LU solve (+ polish sweeps, counted in sweeps); seconds is its total"
        rows.append({"n": n, "jacobi": j, "direct": d})
        log(f"  figure 5 n={n:3d}: jacobi {res.sweeps:6d} sweeps {res.seconds:7.2f}s"
            f"{'' if res.converged else ' (not converged)'}   direct {res_d.seconds:.4f}s")
    return {"room": "open n x n room, no obstacles inside, the outside (ghost layer) high, "
                    "goal at the centre cell (n // 2, n // 2)",
            "tol": TOL, "jacobi_sweep_cap": jacobi_cap, "time_cap_seconds": time_cap,
            "paper": PAPER_FIG5, "points": rows}


def draw_figure5(fig5: dict, path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    pts = fig5["points"]
    n = [q["n"] for q in pts]
    jt = [q["jacobi"]["seconds_per_sweep"] for q in pts]
    js = [q["jacobi"]["sweeps"] for q in pts]
    jT = [q["jacobi"]["seconds"] for q in pts]
    jc = [q["jacobi"]["converged"] for q in pts]
    dT = [q["direct"]["seconds"] for q in pts]
    ds = [q["direct"]["sweeps"] + q["direct"]["factorisations"] for q in pts]
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.5))
    ax[0].plot(n, jt, "o-", label="jacobi (per sweep)")
    ax[0].plot(n, dT, "s-", label="direct (whole solve)")
    ax[0].set(title="time per sweep", xlabel="n (n x n room)", ylabel="seconds", yscale="log")
    ax[1].plot(n, js, "o-", label="jacobi sweeps")
    ax[1].plot(n, ds, "s-", label="direct: LU solves + polish sweeps")
    ax[1].set(title="sweeps to converge (tol 1e-6)", xlabel="n", ylabel="sweeps", yscale="log")
    ax[2].plot(n, jT, "o-", label="jacobi total")
    ax[2].plot(n, dT, "s-", label="direct total")
    for q, c, t in zip(n, jc, jT):
        if not c:
            ax[2].annotate("capped", (q, t), textcoords="offset points", xytext=(3, 5), fontsize=8)
    for pp in fig5["paper"]:
        mk = "v" if pp["bound"] == "upper" else "*"
        ax[2].plot([pp["n"]], [pp["total_seconds"]], mk, color="red", markersize=11,
                   label=f"paper: n={pp['n']} {'< ' if pp['bound'] == 'upper' else '~ '}{pp['total_seconds']:g} s")
    ax[2].set(title="total time to converge", xlabel="n", ylabel="seconds", yscale="log")
    for a in ax:
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle("Figure 5 analogue: open rooms, Jacobi from a flat start vs the default direct solver")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
