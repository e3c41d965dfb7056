"""PNG figures of a planned field: map, log-scale field, both paths, start and goal."""
from __future__ import annotations

import numpy as np


def plan_png(path, grid, log_v, plan, start, goal, title=""):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    h, w = grid.blocked.shape
    fig, ax = plt.subplots(figsize=(7, 7 * h / max(w, 1) + 0.6), dpi=110)
    field = np.ma.masked_invalid(np.where(np.isfinite(log_v), log_v, np.nan))
    im = ax.imshow(field, cmap="viridis", interpolation="nearest", origin="upper")
    ax.imshow(np.ma.masked_where(~grid.blocked, grid.blocked), cmap="gray_r", vmin=0, vmax=1,
              interpolation="nearest", origin="upper")
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04, label="log V = log(1 - U)")
    if plan.path:
        p = np.asarray(plan.path)
        ax.plot(p[:, 0], p[:, 1], "-", color="white", lw=1.2, label=f"descent {plan.length:.1f}")
    if plan.smooth_path:
        s = np.asarray(plan.smooth_path)
        ax.plot(s[:, 0], s[:, 1], "--", color="orange", lw=1.2,
                label=f"gradient path {plan.smooth_length:.1f}")
    ax.plot(*start, "o", color="red", ms=6, label="start")
    ax.plot(*goal, "*", color="yellow", ms=11, mec="k", label="goal")
    ax.set_title(title, fontsize=9)
    ax.legend(loc="upper right", fontsize=7, framealpha=0.8)
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _cut_couplings(ax, p, f):
    """Walls between two free coarse cells (a coupling cut by ``coarse_level``) as
    grey segments on the cell border."""
    free = ~p.blocked
    mv = p.moves_p[1:-1, 1:-1]
    segs = []
    ys, xs = np.nonzero(free[:, :-1] & free[:, 1:] & ~(mv[:, :-1] & 1).astype(bool))   # east
    segs += [[((x + 1) * f - 0.5, y * f - 0.5), ((x + 1) * f - 0.5, (y + 1) * f - 0.5)]
             for y, x in zip(ys, xs)]
    ys, xs = np.nonzero(free[:-1, :] & free[1:, :] & ~(mv[:-1, :] & 8).astype(bool))   # south
    segs += [[(x * f - 0.5, (y + 1) * f - 0.5), ((x + 1) * f - 0.5, (y + 1) * f - 0.5)]
             for y, x in zip(ys, xs)]
    if segs:
        from matplotlib.collections import LineCollection
        ax.add_collection(LineCollection(segs, colors="0.55", linewidths=1.5))


def levels_png(path, planner, robot, title=""):
    """The anytime planner's levels side by side, as the paper's Figure 4: each
    level's log V at its own resolution over the same extent (obstacles grey,
    cells cut off from the goal white), the robot, the level's descent path from the
    robot's cell and its trajectory vector there.  The panel of the control level
    (the one that steered at the last ``planner.vector()``) is framed in red."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .paths import descend

    levels = planner.levels
    h, w = levels[0].problem.shape
    n = len(levels)
    panel = 4.6
    fig, axes = plt.subplots(1, n, figsize=(panel * n, panel * h / max(w, 1) + 1.2), dpi=110,
                             squeeze=False)
    rx, ry = int(robot[0]), int(robot[1])
    arrow = 0.12 * max(h, w)
    control = getattr(planner, "control", None)
    for k, (ax, lev) in enumerate(zip(axes[0], levels)):
        p, f = lev.problem, lev.factor
        ph, pw = p.shape
        extent = (-0.5, pw * f - 0.5, ph * f - 0.5, -0.5)   # coarse cell c covers fine c*f .. c*f+f-1
        if lev.field is None:
            ax.imshow(np.where(p.blocked, 1.0, 0.0), cmap="gray_r", vmin=0, vmax=2.5,
                      interpolation="nearest", extent=extent)
            ax.text(0.5, 0.5, "not solved yet", transform=ax.transAxes, ha="center", va="center")
        else:
            log_v = lev.log_v()
            field = np.ma.masked_invalid(np.where(p.reach & np.isfinite(log_v), log_v, np.nan))
            ax.imshow(field, cmap="viridis", interpolation="nearest", extent=extent)
            ax.imshow(np.ma.masked_where(~p.blocked, np.ones(p.shape)), cmap="gray", vmin=0, vmax=2.0,
                      interpolation="nearest", extent=extent)
            _cut_couplings(ax, p, f)
            cx, cy = rx // f, ry // f
            if 0 <= cy < ph and 0 <= cx < pw and p.reach[cy, cx]:
                cells = np.asarray(descend(p, log_v, (cx, cy)), dtype=float)
                ax.plot(cells[:, 0] * f + (f - 1) / 2, cells[:, 1] * f + (f - 1) / 2, "-",
                        color="white", lw=1.2, label="descent on this level")
        gy, gx = np.nonzero(p.goal)
        ax.plot(gx * f + (f - 1) / 2, gy * f + (f - 1) / 2, "*", color="yellow", ms=10, mec="k",
                ls="none", label="goal")
        ax.plot([rx], [ry], "o", color="red", ms=6, label="robot")
        v = lev.vector(rx, ry)
        if v is not None:
            ax.annotate("", xy=(rx + arrow * v[0], ry + arrow * v[1]), xytext=(rx, ry),
                        arrowprops=dict(arrowstyle="->", color="red", lw=2))
        state = "converged" if lev.converged else "not converged"
        unit = {"direct": "LU solves", "multigrid": "cycles"}.get(getattr(planner, "solver", "rbgs"),
                                                                "sweeps")
        ax.set_title(f"level {k}: factor {f} ({pw}x{ph}), {lev.sweeps} {unit}, {state}", fontsize=8)
        ax.set_xlim(-0.5, w - 0.5)
        ax.set_ylim(h - 0.5, -0.5)
        ax.set_xticks([])
        ax.set_yticks([])
        if k == control:
            for s in ax.spines.values():
                s.set_edgecolor("red")
                s.set_linewidth(2.5)
        if k == 0:
            ax.legend(loc="lower left", fontsize=6, framealpha=0.8)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
