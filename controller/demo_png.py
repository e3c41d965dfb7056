"""``spott-demo --png``: the a-priori map, the planner's final field, the obstacles the
controller found and the trajectory, in one picture (matplotlib, Agg)."""
from __future__ import annotations


def draw_png(path: str, map_file: str, detail: dict | None, field: dict | None,
             start, goal) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from harmonic_mpi.maps import load_map
    grid = load_map(map_file)
    res, (ox, oy) = grid.resolution, grid.origin
    h, w = grid.blocked.shape
    extent = (ox, ox + w * res, oy, oy + h * res)
    fig, ax = plt.subplots(figsize=(10, 10 * h / max(w, 1) + 0.8))
    if field is not None:
        from harmonic_mpi.service.protocol import unpack_field
        log_v, fblocked = unpack_field(field)
        fres = float(field["resolution"])
        fx0, fy0 = field["origin"]          # top-left cell of the window, in map cells
        fh, fw = log_v.shape
        cres = fres / int(field.get("factor", 1))
        left, top = ox + fx0 * cres, oy + (h - fy0) * cres
        shown = np.where(np.isfinite(log_v), log_v, np.nan)
        ax.imshow(shown, extent=(left, left + fw * fres, top - fh * fres, top),
                  cmap="viridis", alpha=0.8, interpolation="nearest")
    ax.imshow(np.ma.masked_where(~grid.blocked, grid.blocked), extent=extent,
              cmap="gray_r", vmin=0, vmax=1, interpolation="nearest")
    detail = detail or {}
    cells = detail.get("discovered") or detail.get("obstacles") or []
    if cells:
        xy = np.asarray(cells, dtype=float)
        ax.scatter(xy[:, 0], xy[:, 1], s=6, c="red", marker="s", label="discovered")
    traj = detail.get("trajectory") or []
    if traj:
        t = np.asarray(traj, dtype=float)
        ax.plot(t[:, 1], t[:, 2], "-", color="orange", lw=1.5, label="trajectory")
    ax.plot(*start[:2], "go", label="start")
    ax.plot(*goal, "r*", ms=12, label="goal")
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_aspect("equal")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title("SPOTT demo")
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
