"""What bench_anytime's sections share: the level solvers compared, the planning
windows and the shared maps they are cut from, the numbers of map changes, the
numba warm-up of the planner, and the number format of the summaries."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from benchlib import log
from benchlib import warm_up as warm_up_solvers
from harmonic_mpi.scenarios import make_scenario, replay

OFFICE = Path(__file__).resolve().parents[1] / "harmonic_mpi" / "data" / "office.map"

SOLVERS = ("multigrid", "direct", "rbgs")

# planning windows: (name, map, size, rows, cols); cropped to rows x cols, then padded
# with blocked cells to size x size
WINDOWS = [
    {"name": "den520d-256", "map": "den520d", "size": 256, "rows": 256, "cols": 256},
    {"name": "Berlin_1_256", "map": "Berlin_1_256", "size": 256, "rows": 256, "cols": 256},
    {"name": "AR0603SR", "map": "AR0603SR", "size": 512, "rows": 512, "cols": 512},
    {"name": "brc202d-512", "map": "brc202d", "size": 512, "rows": 481, "cols": 512},
]
QUICK_WINDOWS = ("den520d-256", "AR0603SR")
PAIR_DISTANCE = 150.0              # robot to goal at the start, cells (Euclidean)
EVENTS_FULL = {"obstacle": 3, "goal": 2}
EVENTS_QUICK = {"obstacle": 2, "goal": 1}
ESTIMATE_PAIR_DISTANCE = 40.0


# ---------------------------------------------------------------------------- maps

def load_blocked(maps_dir: Path, name: str):
    """A shared map's blocked array (``office``: the repository's), or None if missing."""
    from harmonic_mpi.maps import load_map
    path = OFFICE if name == "office" else Path(maps_dir) / f"{name}.map"
    return (load_map(path).blocked, str(path)) if path.exists() else (None, str(path))


def present_maps(maps_dir: Path, names, out: dict):
    """(name, blocked, path) of each map that is there; each missing one goes into
    ``out["maps"]`` as skipped, with the reason."""
    for name in names:
        blocked, path = load_blocked(maps_dir, name)
        if blocked is None:
            out["maps"].append({"map": name, "available": False, "reason": f"{path} missing: skipped"})
            log(f"  {name}: skipped ({path} missing)")
            continue
        yield name, blocked, path


def load_window(maps_dir: Path, spec: dict):
    """The window's blocked array (crop, then pad with blocked cells), or None."""
    b, path = load_blocked(maps_dir, spec["map"])
    if b is None:
        return None, path
    b = b[:spec["rows"], :spec["cols"]]
    n = spec["size"]
    out = np.ones((n, n), dtype=bool)
    out[:b.shape[0], :b.shape[1]] = b[:n, :n]
    return out, path


# ---------------------------------------------------------------------------- warm-up

def warm_up_planner():
    """Compile / load every numba function the planner and this script use."""
    from harmonic_mpi.paths import plan
    from harmonic_mpi.estimate import ESTIMATES
    warm_up_solvers()
    b = np.zeros((40, 40), dtype=bool)
    b[10:30, 20] = True
    states, _ = make_scenario(b, (3, 20), (36, 20), 1, 1, side=3)
    for s in SOLVERS:
        replay(states, s, 10.0)
    plan(states[0]["problem"], states[0]["log_v"], (3, 20))
    for est in ESTIMATES.values():
        est(states[0]["problem"])


# ---------------------------------------------------------------------------- format

def fmt(x, spec=".3f"):
    return "n/a" if x is None else format(x, spec)
