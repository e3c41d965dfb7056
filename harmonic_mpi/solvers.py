"""Solvers of the discrete harmonic problem, all on the same kernels.

Convergence: the largest residual of the discrete equation in the log
representation, max |log V_i - log sum_j w_ij V_j| over relaxing cells, below ``tol``.
"""
from __future__ import annotations

import functools
import importlib
import time
from dataclasses import dataclass, field

import numpy as np

from .convergence import AdaptiveOmega, StopRule, true_residual
from .estimate import ESTIMATES
from .field import ExtField
from .kernels import backend as get_backend
from .problem import Problem
from .solver_limits import DIRECT_BELOW, DIRECT_LIMIT, MAX_CYCLES


@dataclass
class SolveResult:
    log_v: np.ndarray            # log V = log(1 - U): 0 at the goal, -inf where unreachable
    solver: str
    sweeps: int
    seconds: float
    residual: float
    converged: bool
    history: list = field(default_factory=list)   # (sweep, monitored residual)
    omega: float = 1.0
    factorisations: int = 0
    notes: list = field(default_factory=list)     # fallbacks taken, in order


def initial_field(problem: Problem, estimate) -> ExtField:
    """The starting field: a named estimate, or a log V array (restricted to the
    cells connected to the goal, the goal set to 0)."""
    if isinstance(estimate, np.ndarray):
        log_v = np.where(problem.reach, estimate, -np.inf)
    else:
        try:
            log_v = ESTIMATES[estimate](problem)
        except KeyError:
            raise ValueError(f"unknown estimate {estimate!r}: choose {', '.join(ESTIMATES)}") from None
    log_v = log_v.copy()
    log_v[problem.goal] = 0.0
    return ExtField.from_log(log_v)


def _run(name, problem, fld, kb, tol, max_sweeps, step, first_check=False):
    """Drive ``step(sweep) -> gap`` until converged or out of sweeps."""
    stop = StopRule(tol, lambda: true_residual(kb, fld, problem))
    sweeps = 0
    # nothing relaxes (the goal alone), or a direct solve already converged
    converged = not problem.links_p.any() or (first_check and stop.true_residual() < tol)
    while not converged and sweeps < max_sweeps:
        gap = step(sweeps)
        sweeps += 1
        converged = stop.check(gap, sweeps)
    res = stop.true_residual() if problem.links_p.any() else 0.0
    return SolveResult(fld.to_log(), name, sweeps, 0.0, res, converged, stop.history)


def _timed(*modules):
    """``seconds`` is the whole solve: estimate, set-up, sweeps (or factorisation); not
    the import of the kernel backend or of ``modules`` (numba's and scipy's imports
    are deferred to the first solve that needs them)."""
    def decorate(fn):
        @functools.wraps(fn)
        def wrapper(*args, **kw):
            get_backend(kw.get("backend", "numba"))
            for name in modules:
                importlib.import_module(name, __package__)
            t0 = time.perf_counter()
            res = fn(*args, **kw)
            res.seconds = time.perf_counter() - t0
            return res
        return wrapper
    return decorate


@_timed()
def solve_jacobi(problem, tol=1e-6, max_sweeps=200_000, estimate="flat", backend="numba"):
    """The paper's iteration: every cell from its neighbours' previous values."""
    kb = get_backend(backend)
    fld = initial_field(problem, estimate)
    spare = fld.copy()
    we, wd = problem.weights

    def step(k):
        # _run watches ``fld``: swap so that it always holds the newest sweep
        gap = kb.jacobi(fld.m, fld.lev, spare.m, spare.lev, problem.links_p, we, wd)
        fld.m, spare.m = spare.m, fld.m
        fld.lev, spare.lev = spare.lev, fld.lev
        return gap

    return _run("jacobi", problem, fld, kb, tol, max_sweeps, step)


@_timed()
def solve_gauss_seidel(problem, tol=1e-6, max_sweeps=200_000, estimate="flat", backend="numba"):
    """Four-colour Gauss-Seidel (red-black generalised so that diagonal neighbours
    never share a colour, as the nine-point kernel needs)."""
    kb = get_backend(backend)
    fld = initial_field(problem, estimate)
    we, wd = problem.weights

    def step(k):
        return kb.sweep(fld.m, fld.lev, problem.links_p, we, wd, 1.0, 0, 0)

    return _run("rbgs", problem, fld, kb, tol, max_sweeps, step)


@_timed()
def solve_sor(problem, tol=1e-6, max_sweeps=200_000, estimate="corridor", backend="numba",
              omega=None):
    """SOR over the cells in order of their estimated distance from the goal (see
    ``kernels.ordered_pass``); ``omega=None`` adapts it to the observed convergence."""
    kb = get_backend(backend)
    fld = initial_field(problem, estimate)
    we, wd = problem.weights
    order = _outward_order(problem, fld)
    adapt = AdaptiveOmega(fixed=omega)

    def step(k):
        gap = kb.ordered_pass(fld.m, fld.lev, problem.links_p, order, we, wd, adapt.omega)
        adapt.observe(gap)
        return gap

    res = _run("sor", problem, fld, kb, tol, max_sweeps, step)
    res.omega = adapt.omega
    return res


def _outward_order(problem, fld) -> np.ndarray:
    """Flat block indices of the relaxing cells, largest estimated potential first."""
    ii, jj = np.nonzero(problem.links_p)
    log_v = fld.to_log()[ii - 1, jj - 1]
    return (ii * problem.links_p.shape[1] + jj)[np.argsort(-log_v, kind="stable")].astype(np.int64)


@_timed(".direct")
def solve_direct(problem, tol=1e-6, max_sweeps=1_000, estimate="corridor", backend="numba"):
    """Sparse LU in the estimate-scaled frame (see ``direct``); Gauss-Seidel polishes
    only if the residual is still above ``tol``.  ``sweeps`` counts the polish."""
    from . import direct                    # scipy: only for this solver
    kb = get_backend(backend)
    fld = initial_field(problem, estimate)
    try:
        log_v, factorisations = direct.solve_scaled(problem, fld.to_log())
    except (MemoryError, RuntimeError) as exc:
        # the fill-in of an LU of millions of cells: numpy's MemoryError, or SuperLU's
        # own "SUPERLU_MALLOC fails" (a RuntimeError, as its singular factor is)
        if isinstance(exc, RuntimeError) and "MALLOC" not in str(exc):
            raise
        cells = int(np.count_nonzero(problem.links_p))
        raise SolverFailed(f"direct: the sparse LU of {cells} relaxing cells needs more "
                           "memory than this process may use") from None
    fld = ExtField.from_log(log_v)
    we, wd = problem.weights

    def step(k):
        return kb.sweep(fld.m, fld.lev, problem.links_p, we, wd, 1.0, 0, 0)

    res = _run("direct", problem, fld, kb, tol, max_sweeps, step, first_check=True)
    res.factorisations = factorisations
    return res


@_timed(".multigrid")
def solve_multigrid(problem, tol=1e-6, max_sweeps=200, estimate="corridor", backend="numba",
                    direct_below=None, clock=None):
    """Multiplicative aggregation multigrid (see ``multigrid``): O(cells) a cycle and
    a rate that does not degrade with the grid.  ``sweeps`` counts cycles.

    A grid of at most ``direct_below`` (default ``DIRECT_BELOW``) relaxing cells is its
    own coarsest level: it is solved directly, as every coarsest level is (faster
    there; the result says so).  0 always cycles.  ``clock``: a
    ``multigrid.CycleClock`` that takes the seconds of every level and phase."""
    from .multigrid import Multigrid, Options, timer
    from .multigrid.hierarchy import HierarchyError
    relaxing = int(np.count_nonzero(problem.links_p))
    below = DIRECT_BELOW if direct_below is None else direct_below
    if relaxing <= below:
        try:
            res = solve_direct.__wrapped__(problem, tol=tol, estimate=estimate, backend=backend)
        except RuntimeError:                # SuperLU: singular; the cycles will do
            pass
        else:
            if res.converged:
                res.notes = [f"multigrid: {relaxing} relaxing cells, solved directly "
                             f"(at most {below})"]
                return res
    kb = get_backend(backend)
    with timer(clock, "setup", "estimate"):
        fld = initial_field(problem, estimate)
    try:
        mg = Multigrid(problem, kb, Options(), clock=clock)
    except HierarchyError as exc:
        raise SolverFailed(f"multigrid: {exc}") from None
    mg.set_order(fld)
    res = _run("multigrid", problem, fld, kb, tol, min(max_sweeps, MAX_CYCLES),
               lambda k: mg.step(fld))
    if not res.converged:
        raise SolverFailed(f"multigrid: residual {res.residual:.1e} after {res.sweeps} cycles",
                           res)
    return res




class SolverFailed(RuntimeError):
    """A solver gave up (a singular factor, an iteration out of cycles); ``partial`` is
    its last result, if it has one."""

    def __init__(self, message, partial=None):
        super().__init__(message)
        self.partial = partial


SOLVERS = {"jacobi": solve_jacobi, "rbgs": solve_gauss_seidel, "sor": solve_sor,
           "direct": solve_direct, "multigrid": solve_multigrid}
DEFAULT_SOLVER = "multigrid"
# where a solver fails, the next of its chain runs (each solver at most once)
FALLBACKS = {"multigrid": ("direct", "sor"), "direct": ("multigrid", "sor"),
             "sor": ("multigrid",), "rbgs": ("multigrid",), "jacobi": ("multigrid",)}


def solve(problem: Problem, solver: str = DEFAULT_SOLVER, **kw) -> SolveResult:
    """Solve with ``solver``; if it fails, with the next of its fallbacks, noting why in
    ``notes``.  Only when every one fails is ``SolverFailed`` raised."""
    if solver not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r}: choose {', '.join(SOLVERS)}")
    notes, last = [], None
    for name in (solver, *FALLBACKS[solver]):
        if name == "direct" and name != solver and problem.blocked.size > DIRECT_LIMIT:
            continue
        opts = dict(kw)
        if name != solver:                  # a fallback runs with its own defaults
            opts = {k: v for k, v in kw.items() if k in ("tol", "backend")}
        try:
            res = SOLVERS[name](problem, **opts)
        except SolverFailed as exc:
            notes.append(str(exc))
            last = exc.partial or last
            continue
        except RuntimeError as exc:         # SuperLU: "Factor is exactly singular"
            notes.append(f"{name}: {exc}")
            continue
        if not res.converged and name != solver:
            notes.append(f"{name}: residual {res.residual:.1e} after {res.sweeps} sweeps")
            last = res
            continue
        res.notes = notes + res.notes
        return res
    if last is not None:
        last.notes = notes
        return last
    raise SolverFailed("; ".join(notes))
