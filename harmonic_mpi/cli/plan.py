"""``harmonic-plan``: plan one path on a map with a harmonic field.

Exit status: 0 with a path, 2 when start and goal are not connected, 1 with a
one-line message on stderr for invalid input, 3 when the field was left unconverged
(--max-sweeps) and descent stalled short of the goal.
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from ..errors import UserError
from ..estimate import ESTIMATES
from ..maps import inflate, load_map
from ..paths import plan as make_plan
from ..problem import Problem
from ..solvers import DEFAULT_SOLVER, SOLVERS, solve


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse exits 2; 2 means "unreachable" here
        raise UserError(message)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="harmonic-plan", description="Plan a path down a harmonic potential field.")
    p.add_argument("map", help="map file: Moving AI .map, ROS .yaml, .png/.pgm image, or .npy")
    p.add_argument("--start", nargs=2, type=float, required=True, metavar=("X", "Y"))
    p.add_argument("--goal", nargs=2, type=float, required=True, metavar=("X", "Y"))
    p.add_argument("--world", action="store_true",
                   help="start and goal in metres (map resolution and origin), not cells")
    p.add_argument("--format", choices=("json", "text"), default="json")
    p.add_argument("--png", metavar="FILE", help="draw map, field, paths, start and goal")
    p.add_argument("--solver", choices=sorted(SOLVERS), default=None,
                   help=f"default {DEFAULT_SOLVER}; under mpiexec sor")
    p.add_argument("--estimate", choices=sorted(ESTIMATES), default=None,
                   help="initial estimate (default: the solver's own)")
    p.add_argument("--kernel", type=int, choices=(9, 5), default=9,
                   help="nine-point (the paper's) or five-point kernel")
    p.add_argument("--radius", type=float, default=0.0,
                   help="robot radius in metres: obstacles are padded by it")
    p.add_argument("--tol", type=float, default=1e-6,
                   help="largest residual of the log-space equation at convergence")
    p.add_argument("--max-sweeps", type=int, default=200_000)
    p.add_argument("--unknown-free", action="store_true",
                   help="treat unknown cells of ROS and image maps as free (default blocked)")
    p.add_argument("--save-field", metavar="FILE.npy", help="write log V (float64, -inf blocked)")
    mpi = p.add_argument_group("under mpiexec")
    mpi.add_argument("--decomposition", choices=("strips", "blocks"), default="strips",
                     help="strips of rows (default) or a 2-D grid of blocks")
    mpi.add_argument("--blocks", nargs=2, type=int, metavar=("ROWS", "COLS"),
                     help="the block grid for --decomposition blocks (default: MPI.Compute_dims)")
    mpi.add_argument("--check-every", type=int, default=8, metavar="K",
                     help="reduce the residual across ranks every K sweeps")
    mpi.add_argument("--mpi-timeout", type=float, default=30.0, metavar="S",
                     help="a rank silent for S seconds is lost: the job ends, naming it")
    return p


def _cell(grid, xy, world, what, padding):
    if world:
        x, y = grid.world_to_cell(*xy)
    else:
        if any(v != int(v) for v in xy):
            raise UserError(f"{what} {xy[0]:g} {xy[1]:g}: cell coordinates must be integers")
        x, y = int(xy[0]), int(xy[1])
    if not grid.inside(x, y):
        raise UserError(f"{what} ({x}, {y}) is outside the {grid.width}x{grid.height} map")
    if grid.blocked[y, x]:
        why = f" after padding by {padding:g} cells" if padding else ""
        raise UserError(f"{what} ({x}, {y}) is on a blocked cell{why}")
    return x, y


def _setup(args):
    """Validate the options, load and pad the map, place start and goal."""
    if args.radius < 0 or not np.isfinite(args.radius):
        raise UserError(f"--radius {args.radius:g}: must be a non-negative number of metres")
    if not args.tol >= 0:
        raise UserError(f"--tol {args.tol:g}: must be non-negative (0 runs --max-sweeps sweeps)")
    if args.max_sweeps < 0:
        raise UserError(f"--max-sweeps {args.max_sweeps}: must be non-negative")
    if args.blocks and (args.decomposition != "blocks" or min(args.blocks) < 1):
        raise UserError("--blocks ROWS COLS needs --decomposition blocks and positive sizes")
    if args.check_every < 1:
        raise UserError(f"--check-every {args.check_every}: must be at least 1")
    if not args.mpi_timeout > 0:
        raise UserError(f"--mpi-timeout {args.mpi_timeout:g}: must be positive")
    if args.save_field and not args.save_field.endswith(".npy"):
        raise UserError(f"--save-field {args.save_field}: the file name must end in .npy")
    grid = load_map(args.map, unknown_blocked=not args.unknown_free)
    padding = args.radius / grid.resolution
    if padding:
        grid = inflate(grid, padding)
    start = _cell(grid, args.start, args.world, "start", padding)
    goal = _cell(grid, args.goal, args.world, "goal", padding)
    problem = Problem.build(grid.blocked, [goal], kernel=args.kernel)
    return grid, problem, start, goal


def _solver_options(args) -> dict:
    kw = {"tol": args.tol, "max_sweeps": args.max_sweeps}
    if args.estimate:
        kw["estimate"] = args.estimate
    return kw


def run(args) -> int:
    args.solver = args.solver or DEFAULT_SOLVER
    grid, problem, start, goal = _setup(args)
    res = None
    if problem.reachable(*start):       # an unconnected start is answered before any solve
        res = solve(problem, args.solver, **_solver_options(args))
    return _report(args, grid, problem, res, start, goal, {})


def _report(args, grid, problem, res, start, goal, extra) -> int:
    """Plan on the solved field, write the files, print the answer; the exit status."""
    connected = bool(problem.reachable(*start))
    out = {"reachable": connected, "arrived": False, "path": [], "length": 0.0, "smooth_path": [],
           "solver": args.solver, "sweeps": 0, "solve_seconds": 0.0,
           "grid": [grid.width, grid.height], "start": list(start), "goal": list(goal),
           "kernel": args.kernel, **extra}
    if res is not None:
        log_v = res.log_v
        plan = make_plan(problem, log_v, start)
        out.update(arrived=plan.arrived, path=plan.path, length=plan.length,
                   smooth_path=[[round(x, 3), round(y, 3)] for x, y in plan.smooth_path],
                   smooth_length=plan.smooth_length, sweeps=res.sweeps,
                   solve_seconds=res.seconds, residual=res.residual, converged=res.converged)
        if args.world:
            out["world"] = {"path": [grid.cell_to_world(x, y) for x, y in plan.path],
                            "smooth_path": [grid.cell_to_world(x, y) for x, y in plan.smooth_path]}
    else:
        log_v = np.where(problem.goal, 0.0, -np.inf)
        plan = make_plan(problem, log_v, start)
    if args.save_field:
        _write(lambda: np.save(args.save_field, log_v), args.save_field)
    if args.png:
        from ..render import plan_png
        title = f"{grid.name or args.map}: {args.solver}, {out['sweeps']} sweeps"
        _write(lambda: plan_png(args.png, grid, log_v, plan, start, goal, title), args.png)
    _print(out, args.format)
    if not connected:
        return 2
    if not plan.arrived:
        x, y = plan.path[-1]
        print(f"harmonic-plan: error: descent stalled at ({x}, {y}): the field is not converged "
              f"(residual {res.residual:.1e} after {res.sweeps} sweeps); raise --max-sweeps",
              file=sys.stderr)
        return 3
    return 0


def run_mpi(args) -> int:
    """Under mpiexec: rank 0 is the master and answers; the other ranks relax."""
    from ..mpi import job
    from ..solvers import SolveResult, initial_field
    comm = job.world()
    if comm.Get_rank() != 0:
        return job.slave_main(args.mpi_timeout)
    master = job.Master(comm, args.mpi_timeout)
    try:
        args.solver = args.solver or job.DEFAULT_MPI_SOLVER
        if args.solver not in job.DISTRIBUTED_SOLVERS:
            raise UserError(f"--solver {args.solver} runs in one process only; under mpiexec "
                            f"choose {', '.join(job.DISTRIBUTED_SOLVERS)}")
        grid, problem, start, goal = _setup(args)
    except UserError as e:
        master.fail(str(e), exit_code=1)
        raise
    if not problem.reachable(*start):
        master.fail(None, exit_code=2)
        return _report(args, grid, problem, None, start, goal, {"ranks": comm.Get_size()})
    estimate = args.estimate or ("corridor" if args.solver == "sor" else "flat")
    initial = initial_field(problem, estimate)
    try:
        result, error = master.solve(problem, initial, args.solver, args.tol, args.max_sweeps,
                                     args.decomposition, args.check_every, blocks=args.blocks)
        if error:
            raise UserError(error)
        vector = master.gradient(result["decomposition"], *start)
        master.stop()
    except job.LostRank as e:
        job.abort(comm, f"rank 0: {e}")
        return 3
    res = SolveResult(result["field"].to_log(), args.solver, result["sweeps"], result["seconds"],
                      result["residual"], result["converged"], omega=result["omega"])
    extra = {"ranks": comm.Get_size(), "decomposition": result["decomposition"].describe(),
             "start_vector": vector, "timing": result["timing"], "hosts": result["hosts"]}
    return _report(args, grid, problem, res, start, goal, extra)


def _write(fn, path):
    try:
        fn()
    except OSError as e:
        raise UserError(f"{path}: cannot write: {e.strerror or e}") from None


def _print(out, fmt):
    if fmt == "json":
        print(json.dumps(out))
        return
    if not out["reachable"]:
        print(f"no path: start {tuple(out['start'])} is not connected to goal {tuple(out['goal'])}")
        return
    print(f"path from {tuple(out['start'])} to {tuple(out['goal'])} on a "
          f"{out['grid'][0]}x{out['grid'][1]} grid")
    print(f"  descent: {len(out['path'])} cells, length {out['length']:.2f}")
    print(f"  gradient path: {len(out['smooth_path'])} points, length {out['smooth_length']:.2f}")
    print(f"  solver {out['solver']}: {out['sweeps']} sweeps, {out['solve_seconds']:.3f} s, "
          f"residual {out['residual']:.1e}{'' if out['converged'] else ' (NOT converged)'}")


def main(argv=None) -> int:
    from ..mpi.job import under_mpiexec
    if under_mpiexec():
        from ..mpi.sentinel import supervised
        return supervised(lambda: _main(argv, distributed=True))
    return _main(argv, distributed=False)


def _main(argv, distributed: bool) -> int:
    try:
        args = build_parser().parse_args(argv)
        return run_mpi(args) if distributed else run(args)
    except UserError as e:
        if not distributed or _rank() == 0:       # every rank sees it; one says it
            print(f"harmonic-plan: error: {e}", file=sys.stderr)
        return 1


def _rank() -> int:
    from ..mpi.job import world
    return world().Get_rank()


if __name__ == "__main__":
    sys.exit(main())
