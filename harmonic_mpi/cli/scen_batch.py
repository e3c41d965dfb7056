"""``harmonic-plan MAP --scen FILE``: a Moving AI scenario batch (docs/scenarios.md),
in one process or, under mpiexec, its goals farmed out to the slaves.

Exit status: 0 when every query found a valid path, 2 when some did not (the
records and the summary say which), 1 with a one-line message for invalid input."""
from __future__ import annotations

import time

import numpy as np

from ..errors import UserError
from ..maps import load_map
from ..scen import Progress, answer_goal, by_goal, read_scen, records, summary, write

# options that plan one path, with no meaning for a batch of them
_ONE_PATH = (("start", None, "--start"), ("goal", None, "--goal"), ("world", False, "--world"),
             ("png", None, "--png"), ("save_field", None, "--save-field"),
             ("window", None, "--window"), ("rooms", None, "--rooms"), ("levels", 1, "--levels"))


def check(args) -> None:
    for name, unset, flag in _ONE_PATH:
        if getattr(args, name) != unset:
            raise UserError(f"{flag} plans one path; --scen takes its queries from the file")
    if args.radius:
        raise UserError("--radius with --scen: the file's optimal lengths are for a point "
                        "robot on the map as it is")
    if args.format == "text":
        raise UserError("--format text with --scen: choose json (records, then a summary "
                        "line) or csv")


def _options(args) -> dict:
    return {"kernel": args.kernel, "solver": args.solver, "tol": args.tol,
            "max_sweeps": args.max_sweeps, **({"estimate": args.estimate} if args.estimate else {})}


def _load(args):
    check(args)
    grid = load_map(args.map, unknown_blocked=not args.unknown_free)
    queries = read_scen(args.scen, grid, args.map)
    return grid, queries, by_goal(queries)


def _warm(options: dict) -> None:
    """The kernels loaded (numba's cache) before the clock starts: a 3x3 field."""
    from ..api import plan
    plan(np.zeros((3, 3), dtype=bool), (0, 0), (2, 2), **options)


def _finish(args, queries, groups, rows, seconds: float, ranks: int) -> int:
    recs = records(queries, rows)
    write(recs, summary(recs, seconds, len(groups), ranks), args.format)
    return 0 if all(r["found"] and r["valid"] for r in recs) else 2


def run_local(args) -> int:
    grid, queries, groups = _load(args)
    options = _options(args)
    _warm(options)
    progress, rows = Progress(len(queries)), []
    t0 = time.perf_counter()
    for goal, qs in groups:
        rows.append(answer_goal(grid, goal, qs, options))
        progress.add(len(qs))
    seconds = time.perf_counter() - t0
    progress.close()
    return _finish(args, queries, groups, np.concatenate(rows), seconds, 1)


def farm(args):
    """Under mpiexec: the job every rank runs for ``--scen`` (None without it)."""
    if not getattr(args, "scen", None):
        return None
    grid, queries, groups = _load(args)
    options = _options(args)

    def job(comm) -> int:
        from ..mpi import farm as mpi_farm
        if comm.Get_size() == 1:
            return run_local(args)
        _warm(options)
        comm.Barrier()                      # every rank warm: the clock is the batch's
        if comm.Get_rank() != 0:
            mpi_farm.slave(comm, grid, groups, options, args.mpi_timeout)
            return 0
        progress = Progress(len(queries))
        t0 = time.perf_counter()
        rows = mpi_farm.master(comm, groups, args.mpi_timeout, progress)
        seconds = time.perf_counter() - t0
        progress.close()
        return _finish(args, queries, groups, rows, seconds, comm.Get_size())
    return job
