"""What the benchmark scripts share: the shared maps folder, logging, JSON cleaning,
output checks, the machine record and the numba warm-up.  The scripts import it as
their sibling (``python scripts/bench_x.py`` puts scripts/ first on sys.path) and
the project as the installed package."""
from __future__ import annotations

import datetime
import json
import math
import os
import platform
import sys
from pathlib import Path

import numpy as np

# the Moving AI benchmark maps: shared/ beside the checkout, not in the repository
DEFAULT_MAPS = Path(__file__).resolve().parents[2] / "shared" / "maps" / "movingai"


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def clean(x):
    """JSON-ready: numpy scalars and arrays to Python, non-finite floats to None."""
    if isinstance(x, dict):
        return {str(k): clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return clean(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if math.isfinite(x) else None
    return x


def check_writable(prog: str, path: str, what: str, created=None) -> bool:
    """Fail before the long run, not after it: create the file (access() says yes to
    root even where writing fails, e.g. /proc); on failure remove the files this check
    created before, say why in one line and exit 1.  True if it created the file."""
    p = Path(path)
    problem, existed = None, p.exists()
    if p.is_dir():
        problem = "is a directory"
    else:
        try:
            with open(p, "a"):
                pass
        except OSError as e:
            problem = e.strerror or str(e)
    if problem:
        for q in created or []:
            try:
                q.unlink()
            except OSError:
                pass
        print(f"{prog}: cannot write {what} {path}: {problem}", file=sys.stderr)
        sys.exit(1)
    return not existed


def add_common_args(ap, quick_help: str, png_help: str, maps_default) -> None:
    """The options every single-process benchmark takes."""
    ap.add_argument("--quick", action="store_true", help=quick_help)
    ap.add_argument("--json", required=True, metavar="FILE", help="write the results here")
    ap.add_argument("--png", metavar="FILE", help=png_help)
    ap.add_argument("--maps", metavar="DIR", default=str(maps_default),
                    help=f"folder of Moving AI .map files (default {maps_default})")


def check_outputs(prog: str, args) -> None:
    """``check_writable`` for --json and --png, before the long run."""
    created = [Path(args.json)] if check_writable(prog, args.json, "--json") else []
    if args.png:
        check_writable(prog, args.png, "--png", created)


def cpu_model():
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def machine_info(**extra) -> dict:
    """The CPU, caches and library versions and the date, for a benchmark's JSON;
    ``extra``: what one benchmark adds (the MPI library, say)."""
    import numba
    import scipy
    model = cpu_model()
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    l3 = None
    try:
        l3 = Path("/sys/devices/system/cpu/cpu0/cache/index3/size").read_text().strip()
    except OSError:
        pass
    return {"cpu_model": model or platform.processor() or None, "cores": os.cpu_count(),
            "cores_usable": usable, "l3_cache": l3, "platform": platform.platform(),
            "python": platform.python_version(), "numpy": np.__version__,
            "numba": numba.__version__, "scipy": scipy.__version__,
            "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"), **extra}


def warm_up(solvers=("multigrid", "direct", "sor", "rbgs", "jacobi"), tol: float = 1e-6) -> None:
    """Compile / load every numba function outside the timings (the solvers that
    bench_solvers times on maps, at its tolerance)."""
    from harmonic_mpi.estimate import _weighted_geodesic
    from harmonic_mpi.paths import plan, stuck_cells
    from harmonic_mpi.problem import Problem
    from harmonic_mpi.solvers import solve
    b = np.zeros((24, 24), dtype=bool)
    b[8:16, 10] = True
    p = Problem.build(b, [(20, 12)])
    for s in solvers:
        r = solve(p, s, tol=tol, max_sweeps=300, **({"direct_below": 0} if s == "multigrid" else {}))
        stuck_cells(p, r.log_v)
        plan(p, r.log_v, (2, 12))
    _weighted_geodesic(np.ones(b.shape), p.moves_p, p.goal)


def write_json(prog: str, result: dict, path: str) -> bool:
    """The results as JSON; on failure one line on stderr and False."""
    try:
        with open(path, "w", encoding="utf-8") as fh:
            json.dump(clean(result), fh, indent=1)
            fh.write("\n")
    except OSError as e:
        print(f"{prog}: cannot write --json {path}: {e.strerror or e}", file=sys.stderr)
        return False
    return True


def write_outputs(prog: str, result: dict, json_path: str, png_path, draw) -> int:
    """JSON, then the PNG if asked (``draw(path)``); the exit status."""
    if not write_json(prog, result, json_path):
        return 1
    if png_path:
        try:
            draw(png_path)
        except OSError as e:
            print(f"{prog}: cannot write --png {png_path}: {e.strerror or e}", file=sys.stderr)
            return 1
    return 0


def descendants(root: int) -> list:
    """(pid, parent pid) of ``root`` and every process below it (from /proc/PID/stat)."""
    kids = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            stat = Path(f"/proc/{d}/stat").read_text()
        except OSError:
            continue
        # the command name may hold spaces and parentheses: the fields follow the last ")"
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        kids.setdefault(ppid, []).append(int(d))
    out, todo = [], [(root, None)]
    while todo:
        p, parent = todo.pop()
        out.append((p, parent))
        todo += [(k, p) for k in kids.get(p, [])]
    return out


def mpi_rank(pid: int) -> int | None:
    """The MPI rank of process ``pid`` (its PMI_RANK), or None."""
    try:
        env = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
    except OSError:
        return None
    rank = next((e[len(b"PMI_RANK="):] for e in env if e.startswith(b"PMI_RANK=")), None)
    try:
        return None if rank is None else int(rank)
    except ValueError:
        return None


def rank_workers(root: int) -> dict:
    """{MPI rank: pid} of the processes doing the ranks' work below ``root``: each the
    child of its rank's sentinel (``mpi.sentinel``), which shares its PMI_RANK."""
    tree = descendants(root)
    ranks = {pid: r for pid, _ in tree if (r := mpi_rank(pid)) is not None}
    return {r: pid for pid, parent in tree
            if pid in ranks and ranks.get(parent) == (r := ranks[pid])}

