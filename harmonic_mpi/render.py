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
