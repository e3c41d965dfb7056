"""``harmonic-plan``: plan one path on a map with a harmonic field.

Exit status: 0 with a path, 2 when start and goal are not connected, 1 with a
one-line message on stderr for invalid input, 3 when the field was left unconverged
(--max-sweeps) and descent stalled short of the goal.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from dataclasses import dataclass, field

import numpy as np

from ..api import place
from ..anytime import LEVEL_SOLVERS, RULES, AnytimePlanner, pyramid
from ..anytime.planner import EXACT
from ..errors import ArgumentParser as _Parser, UserError
from ..estimate import ESTIMATES
from ..jit import without_numba
from ..lines import write_line
from ..maps import inflate, load_map
from ..mpi.balance import BALANCE_MODES
from ..mpi.config import LEVEL_RANKS        # loads no MPI: mpi4py only under mpiexec
from ..paths import plan as make_plan
from ..problem import Problem
from ..solver_limits import direct_serves
from ..solvers import DEFAULT_SOLVER, SOLVERS, SolveResult, solve
from ..window import SlidingWindow
from ..windowed import window_goals

# numba, scipy and mpi4py are imported where a kernel, a direct solve or an MPI job
# first runs, and matplotlib only for --png: the start-up of a small plan is mostly
# imports (``scripts/bench_solvers.py``, section ``startup``).


# -- what a plan run produces ------------------------------------------------------

@dataclass
class LevelReport:
    """One level of the anytime pyramid at the end of the run."""
    level: int
    factor: int
    shape: list                 # [width, height] in cells
    sweeps: int                 # direct: LU solves (+ polish sweeps)
    converged: bool
    residual: float
    seconds: float


@dataclass
class MpiLevelReport(LevelReport):
    ranks: list = field(default_factory=list)    # the ranks that held the level
    start_vector: dict = None                   # the master's gradient request at the start
    balance: dict = None                        # the level's Balance.fields(), with --balance


@dataclass
class Steering:
    """The level that steers at the end of the run and its unit vector at the start."""
    level: int
    rule: str
    direction: list = None                      # [dx, dy], or None where the level has none
    focus: bool = None                          # steered by a focus patch (one process only)


@dataclass
class MpiJob:
    """How the MPI job ran (the decomposition and after are absent when nothing was solved)."""
    ranks: int
    decomposition: dict = None                  # Decomposition.describe() and relaxed_levels
    start_vector: dict = None
    timing: dict = None
    hosts: list = None                          # host name per rank
    level_ranks: str = None                     # --level-ranks, with --levels
    balance: dict = None                        # the finest level's Balance.fields()

    def fields(self) -> dict:
        if self.decomposition is None:            # start and goal not connected: no job ran
            return {"ranks": self.ranks}
        out = dataclasses.asdict(self)
        for optional in ("level_ranks", "balance"):
            if out[optional] is None:
                del out[optional]
        return out


@dataclass
class PlanRun:
    """What a solve gives the report: the finest field's ``SolveResult`` (None when start
    and goal are not connected), the levels and steering with --levels, how the MPI
    job ran, and the live planner that --png draws (never written out)."""
    result: SolveResult = None
    levels: list = None                         # [LevelReport]
    steering: Steering = None
    mpi: MpiJob = None
    planner: AnytimePlanner = None
    compile_seconds: float = 0.0                # numba's, on a fresh cache: not solve time

    def fields(self) -> dict:
        """The run's part of the JSON answer (``_answer`` adds the plan's)."""
        out = {"compile_seconds": round(self.compile_seconds, 3)}
        if self.mpi is not None:
            out.update(self.mpi.fields())
        if self.levels is not None:
            out["levels"] = [dataclasses.asdict(lv) for lv in self.levels]
        if self.steering is not None:
            out["steering"] = dataclasses.asdict(self.steering)
            if self.steering.focus is None:
                del out["steering"]["focus"]
        return out


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="harmonic-plan", description="Plan a path down a harmonic potential field.")
    p.add_argument("map", help="map file: Moving AI .map, ROS .yaml, .png/.pgm image, or .npy")
    p.add_argument("--start", nargs=2, type=float, metavar=("X", "Y"), help="required without --scen")
    p.add_argument("--goal", nargs=2, type=float, metavar=("X", "Y"), help="required without --scen")
    p.add_argument("--scen", metavar="FILE.scen",
                   help="answer a Moving AI scenario file's queries, one field per goal "
                        "(under mpiexec the goals are farmed out to the slaves); "
                        "docs/scenarios.md")
    p.add_argument("--world", action="store_true",
                   help="start and goal in metres (map resolution and origin), not cells")
    p.add_argument("--format", choices=("json", "text", "csv"), default="json",
                   help="csv: --scen's records only")
    p.add_argument("--png", metavar="FILE", help="draw map, field, paths, start and goal")
    p.add_argument("--solver", choices=sorted(SOLVERS), default=None,
                   help=f"default {DEFAULT_SOLVER}; under mpiexec multigrid")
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
    any_ = p.add_argument_group("anytime planning")
    any_.add_argument("--levels", type=int, default=1, metavar="L",
                      help="relax L fields at once, a factor-2 pyramid (level k merges 2^k x 2^k "
                           "cells); the path comes from the finest (default 1)")
    any_.add_argument("--rule", choices=RULES, default="residual",
                      help="which level steers: the finest converged (residual) or the finest whose "
                           "vector agrees with the next coarser one within 10 degrees (agreement)")
    any_.add_argument("--window", type=int, metavar="W",
                      help="the field covers a W x W window centred on the start; a goal outside "
                           "it is projected onto the window border along the room graph's route")
    any_.add_argument("--rooms", metavar="FILE",
                      help="room graph (JSON or YAML) for --window; default: extracted from the map")
    mpi = p.add_argument_group("under mpiexec")
    mpi.add_argument("--decomposition", choices=("strips", "blocks"), default="strips",
                     help="strips of rows (default) or a 2-D grid of blocks")
    mpi.add_argument("--blocks", nargs=2, type=int, metavar=("ROWS", "COLS"),
                     help="the block grid for --decomposition blocks (default: MPI.Compute_dims)")
    mpi.add_argument("--check-every", type=int, default=8, metavar="K",
                     help="reduce the residual across ranks every K sweeps")
    mpi.add_argument("--level-ranks", choices=LEVEL_RANKS, default="shared",
                     help="with --levels: every slave holds a part of every level (shared, "
                          "default) or each level has its own slaves (split)")
    mpi.add_argument("--balance", choices=BALANCE_MODES, default="dynamic",
                     help="strips follow the slaves' measured speeds: none (equal cells), "
                          "static (a calibration at the start) or dynamic (default: also "
                          "moving the cuts when the speeds drift; sor, rbgs, jacobi)")
    mpi.add_argument("--mpi-timeout", type=float, default=30.0, metavar="S",
                     help="a rank silent for S seconds is lost: the job ends, naming it")
    return p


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
    if args.levels < 1:
        raise UserError(f"--levels {args.levels}: must be at least 1")
    if args.window is not None and args.window < 3:
        raise UserError(f"--window {args.window}: must be at least 3 cells")
    if args.rooms and not args.window:
        raise UserError("--rooms needs --window (the room graph projects far goals onto it)")
    if args.save_field and not args.save_field.endswith(".npy"):
        raise UserError(f"--save-field {args.save_field}: the file name must end in .npy")
    grid = load_map(args.map, unknown_blocked=not args.unknown_free)
    padding = args.radius / grid.resolution
    if padding:
        grid = inflate(grid, padding)
    start = place(grid, args.start, "start", padding, args.world)   # the API's checks and messages
    goal = place(grid, args.goal, "goal", padding, args.world)
    scene = _Scene(grid, start, goal)
    if args.window:
        _place_window(args, scene)
    # one LU serves: the whole plan without numba, whose load is most of its time
    scene.quick = args.levels == 1 and direct_serves(scene.local.blocked, args.solver)
    with without_numba(scene.quick):
        scene.problem = Problem.build(scene.local.blocked, scene.goals, kernel=args.kernel)
    return scene


class _Scene:
    """What is planned: the global map, start and goal, and the local grid the field
    covers (the whole map, or the window) with start and goal cells in it."""

    def __init__(self, grid, start, goal):
        self.grid, self.start, self.goal = grid, start, goal
        self.local, self.origin = grid, (0, 0)
        self.local_start, self.goals = start, [goal]
        self.goal_in_window = True
        self.problem = None
        self.quick = False              # one LU serves: planned without numba (``direct_serves``)

    def to_global(self, x, y):
        return x + self.origin[0], y + self.origin[1]


def _place_window(args, scene):
    """Crop to the window around the start; project a far goal onto its border."""
    from ..maps import OccupancyGrid
    grid = scene.grid
    try:
        win = SlidingWindow(grid.blocked.shape, args.window)
    except ValueError as e:
        raise UserError(f"--window {args.window}: {e}") from None
    win.origin = win.centred_on(*scene.start)
    (x0, y0), (w, h) = win.origin, win.extent
    scene.origin = (x0, y0)
    scene.local = OccupancyGrid(win.view(grid.blocked), resolution=grid.resolution, name=grid.name)
    scene.local_start = win.to_local(*scene.start)

    def graph():
        from ..rooms import extract_graph, load_graph
        return load_graph(args.rooms, grid.blocked.shape) if args.rooms else extract_graph(grid.blocked)

    cells = window_goals(win, grid.blocked, graph, scene.start, scene.goal)
    if not cells:
        raise UserError(f"goal {scene.goal} is outside the {w}x{h} window and the room graph "
                        f"has no route to it from {scene.start}")
    scene.goals = [win.to_local(x, y) for x, y in cells]
    scene.goal_in_window = win.contains(*scene.goal)


UNITS = {"direct": "LU solves", "multigrid": "cycles"}      # what a solver's "sweeps" count


def _solver_options(args) -> dict:
    kw = {"tol": args.tol, "max_sweeps": args.max_sweeps}
    if args.estimate:
        kw["estimate"] = args.estimate
    return kw


def _one_path(args) -> None:
    if args.start is None or args.goal is None:
        raise UserError("--start X Y and --goal X Y are required (or --scen FILE)")
    if args.format == "csv":
        raise UserError("--format csv is for --scen's records; one path is json or text")


def run(args) -> int:
    if args.scen:
        from .scen_batch import run_local
        return run_local(args)
    _one_path(args)
    if args.levels > 1:
        args.solver = args.solver or "multigrid"
        if args.solver not in LEVEL_SOLVERS:
            raise UserError(f"--levels {args.levels} in one process needs --solver "
                            f"{' or '.join(LEVEL_SOLVERS)} (under mpiexec: jacobi, rbgs or sor)")
    args.solver = args.solver or DEFAULT_SOLVER
    scene = _setup(args)
    with without_numba(scene.quick):
        if not scene.problem.reachable(*scene.local_start):   # answered before any solve
            return _report(args, scene, PlanRun())
        if scene.quick:                                     # no numba, so no compile to time
            run = PlanRun(solve(scene.problem, args.solver, backend="numpy", **_solver_options(args)))
        else:
            from ..kernels.compile_clock import compile_clock
            with compile_clock() as compiling:            # first use in a fresh install
                if args.levels > 1:
                    run = _solve_levels(args, scene)
                else:
                    run = PlanRun(solve(scene.problem, args.solver, **_solver_options(args)))
            run.compile_seconds = compiling.seconds
            if run.result is not None:                  # compiling is not solving
                run.result.seconds = max(0.0, run.result.seconds - compiling.seconds)
        return _report(args, scene, run)


def _solve_levels(args, scene):
    """The anytime planner in one process, run until its finest level converges."""
    import time
    ap = AnytimePlanner(scene.local.blocked, scene.goals, scene.local_start, levels=args.levels,
                        tol=args.tol, rule=args.rule, estimate=args.estimate or "corridor",
                        solver=args.solver, kernel=args.kernel)
    t0 = time.perf_counter()
    while not ap.converged and (args.solver in EXACT or ap.levels[0].sweeps < args.max_sweeps):
        ap.step()
    seconds = time.perf_counter() - t0
    level, vector = ap.vector()
    fine = ap.levels[0]
    res = SolveResult(fine.log_v(), args.solver, fine.sweeps, seconds, fine.residual, fine.converged)
    levels = [LevelReport(k, lev.factor, [lev.problem.shape[1], lev.problem.shape[0]], lev.sweeps,
                          lev.converged, lev.residual, lev.seconds) for k, lev in enumerate(ap.levels)]
    steer = Steering(level, args.rule, None if vector is None else [round(vector[0], 6), round(vector[1], 6)],
                     focus=ap.steered_by_focus)
    return PlanRun(res, levels, steer, planner=ap)


def _answer(args, scene, run: PlanRun, plan) -> dict:
    """The JSON answer: the one place a run and its plan become JSON."""
    grid, res = scene.grid, run.result
    out = {"reachable": bool(scene.problem.reachable(*scene.local_start)), "arrived": False,
           "path": [], "length": 0.0, "smooth_path": [], "solver": args.solver, "sweeps": 0,
           "solve_seconds": 0.0, "grid": [grid.width, grid.height], "start": list(scene.start),
           "goal": list(scene.goal), "kernel": args.kernel, **run.fields()}
    if args.window:
        out["window"] = {"origin": list(scene.origin), "size": [scene.local.width, scene.local.height],
                         "goal_inside": scene.goal_in_window,
                         "local_goal": [list(scene.to_global(x, y)) for x, y in scene.goals]}
    if res is not None:
        ox, oy = scene.origin
        out.update(arrived=plan.arrived, path=[[x + ox, y + oy] for x, y in plan.path],
                   length=plan.length,
                   smooth_path=[[round(x + ox, 3), round(y + oy, 3)] for x, y in plan.smooth_path],
                   smooth_length=plan.smooth_length, sweeps=res.sweeps,
                   solve_seconds=res.seconds, residual=res.residual, converged=res.converged,
                   solved_by=res.solver, notes=list(getattr(res, "notes", [])))
        if args.world:
            out["world"] = {"path": [grid.cell_to_world(x, y) for x, y in out["path"]],
                            "smooth_path": [grid.cell_to_world(x, y) for x, y in out["smooth_path"]]}
    return out


def _report(args, scene, run: PlanRun) -> int:
    """Plan on the solved field, write the files, print the answer; the exit status."""
    grid, problem, start, res = scene.grid, scene.problem, scene.local_start, run.result
    connected = bool(problem.reachable(*start))
    log_v = res.log_v if res is not None else np.where(problem.goal, 0.0, -np.inf)
    plan = make_plan(problem, log_v, start)
    out = _answer(args, scene, run, plan)
    planner = run.planner
    if args.save_field:
        _write(lambda: np.save(args.save_field, log_v), args.save_field)
    if args.png:
        from ..render import levels_png, plan_png
        title = f"{grid.name or args.map}: {args.solver}, {out['sweeps']} sweeps"
        if planner is not None:                       # --levels: the levels side by side
            _write(lambda: levels_png(args.png, planner, start, title), args.png)
        else:
            goal = scene.goals[0]
            _write(lambda: plan_png(args.png, scene.local, log_v, plan, start, goal, title), args.png)
    _print(out, args.format)
    if not connected:
        return 2
    if not plan.arrived:
        x, y = scene.to_global(*plan.path[-1])
        print(f"harmonic-plan: error: descent stalled at ({x}, {y}): the field is not converged "
              f"(residual {res.residual:.1e} after {res.sweeps} sweeps); raise --max-sweeps",
              file=sys.stderr)
        return 3
    return 0


def run_mpi(args, master) -> int:
    """Under mpiexec, on rank 0 (the master): it answers; the other ranks relax."""
    from ..mpi.config import DISTRIBUTED_SOLVERS, JobConfig, mpi_default_solver
    from ..solver_limits import MAX_CYCLES
    from ..solvers import initial_field
    comm = master.comm
    try:
        _one_path(args)
        args.solver = args.solver or mpi_default_solver(args.decomposition, args.levels)
        if args.solver not in DISTRIBUTED_SOLVERS:
            raise UserError(f"--solver {args.solver} runs in one process only; under mpiexec "
                            f"choose {', '.join(DISTRIBUTED_SOLVERS)}")
        scene = _setup(args)
    except UserError as e:
        master.fail(str(e), exit_code=1)
        raise
    start = scene.local_start
    if not scene.problem.reachable(*start):
        master.fail(None, exit_code=2)
        return _report(args, scene, PlanRun(mpi=MpiJob(comm.Get_size())))
    estimate = args.estimate or ("corridor" if args.solver in ("sor", "multigrid") or args.levels > 1
                                 else "flat")
    levels = [(1, scene.problem)] if args.levels == 1 else \
        pyramid(scene.local.blocked, scene.goals, start, args.levels, args.kernel)
    initials = [initial_field(p, estimate) for _, p in levels]
    cycles = min(args.max_sweeps, MAX_CYCLES) if args.solver == "multigrid" else args.max_sweeps
    job = JobConfig(args.solver, args.tol, cycles, args.check_every,
                    decomposition=args.decomposition, blocks=args.blocks, sharing=args.level_ranks,
                    balance=args.balance)
    result, error = master.solve_levels([p for _, p in levels], initials, job)
    if error:
        raise UserError(error)
    vectors = [master.gradient(k, start[0] // f, start[1] // f)
               if p.reachable(start[0] // f, start[1] // f) else None
               for k, (f, p) in enumerate(levels)]
    master.stop()
    fine = result.levels[0]
    res = SolveResult(fine.field.to_log(), args.solver, fine.sweeps, result.seconds,
                      fine.residual, fine.converged, omega=fine.omega)
    layout = {**fine.decomposition.describe(), "relaxed_levels": fine.relaxed}
    run = PlanRun(res, mpi=MpiJob(comm.Get_size(), layout, vectors[0],
                                  dataclasses.asdict(result.timing), result.hosts,
                                  balance=fine.balance.fields() if fine.balance else None))
    if args.levels > 1:
        run.mpi.level_ranks = args.level_ranks
        run.levels = [MpiLevelReport(k, f, [p.shape[1], p.shape[0]], lv.sweeps, lv.converged,
                                     lv.residual, lv.done_seconds, lv.ranks, vec,
                                     lv.balance.fields() if lv.balance else None)
                      for k, ((f, p), lv, vec) in enumerate(zip(levels, result.levels, vectors))]
        run.steering = _steering(args.rule, run.levels)
    return _report(args, scene, run)


def _steering(rule, levels) -> Steering:
    """The level that steers at the end of the run, by the chosen rule."""
    from ..anytime import switch_level
    vec = [lv.start_vector["direction"] if lv.start_vector else None for lv in levels]
    vec = [v if v and any(v) else None for v in vec]
    unit = [None if v is None else (v[0] / np.hypot(*v), v[1] / np.hypot(*v)) for v in vec]
    k = switch_level(rule, [lv.converged for lv in levels], unit, len(levels) - 1)
    return Steering(k, rule, None if unit[k] is None else [round(unit[k][0], 6), round(unit[k][1], 6)])


def _write(fn, path):
    try:
        fn()
    except OSError as e:
        raise UserError(f"{path}: cannot write: {e.strerror or e}") from None


def _print(out, fmt):
    if fmt == "json":
        write_line(json.dumps(out))
        return
    if not out["reachable"]:
        print(f"no path: start {tuple(out['start'])} is not connected to goal {tuple(out['goal'])}")
        return
    print(f"path from {tuple(out['start'])} to {tuple(out['goal'])} on a "
          f"{out['grid'][0]}x{out['grid'][1]} grid")
    print(f"  descent: {len(out['path'])} cells, length {out['length']:.2f}")
    print(f"  gradient path: {len(out['smooth_path'])} points, length {out['smooth_length']:.2f}")
    unit = UNITS.get(out.get("solved_by", out["solver"]), "sweeps")
    print(f"  solver {out['solver']}: {out['sweeps']} {unit}, {out['solve_seconds']:.3f} s, "
          f"residual {out['residual']:.1e}{'' if out['converged'] else ' (NOT converged)'}")
    for lv in out.get("levels", []):
        print(f"  level {lv['level']} (factor {lv['factor']}, {lv['shape'][0]}x{lv['shape'][1]}): "
              f"{lv['sweeps']} {UNITS.get(out['solver'], 'sweeps')}, "
              f"{lv['seconds']:.3f} s, {'converged' if lv['converged'] else 'NOT converged'}")
    if "window" in out:
        win = out["window"]
        print(f"  window {win['size'][0]}x{win['size'][1]} at {tuple(win['origin'])}"
              + ("" if win["goal_inside"] else f", goal projected onto {len(win['local_goal'])} border cells"))


def main(argv=None) -> int:
    from ..mpi.roles import dispatch
    from .scen_batch import farm
    return dispatch("harmonic-plan", lambda: build_parser().parse_args(argv), run, run_mpi, farm=farm)


if __name__ == "__main__":
    sys.exit(main())
