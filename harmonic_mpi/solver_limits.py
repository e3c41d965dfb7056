"""The solvers' limits, in one place: each under its own name, with the reason for
its value.  The one-shot solve (``solvers``, ``harmonic-plan``), the anytime
planner and the service all read them here, so that no two places give one name
two values.
"""
from __future__ import annotations

# one solve (``solvers.solve_multigrid``, ``harmonic-plan``, the MPI job)
MAX_CYCLES = 500              # multigrid cycles: a solve that has not converged by then never will
DIRECT_BELOW = 60_000         # relaxing cells: at or below, the LU is faster than the cycles
DIRECT_LIMIT = 1 << 21        # cells: above this an LU is no fallback (time and memory)
DENSE_LIMIT = 400             # multigrid's coarsest level is solved exactly up to this many nodes

# the anytime planner's steps (``anytime.planner``, the service)
LEVEL_RESTART_CYCLES = 200    # multigrid cycles of one level before it starts again
# a level of at most this many relaxing cells is solved directly in one step: less
# than DIRECT_BELOW, since a step holds up the service's requests, and an LU of
# 16000 cells takes about 20 ms, one cycle of 60000 about 15
LEVEL_DIRECT_BELOW = 16_000
DIRECT_POLISH = 1000          # Gauss-Seidel sweeps at most after a direct solve above tol


def direct_serves(blocked, solver: str) -> bool:
    """A solve by ``solver`` on this grid is one LU: multigrid's own coarsest level
    (at most DIRECT_BELOW relaxing cells, counted here as free cells, an upper
    bound) or ``direct`` on as small a grid.  Such a plan runs numba's twins
    (``jit.without_numba``): numba's load would cost more than the whole plan."""
    import numpy as np
    return solver in ("multigrid", "direct") and int(np.count_nonzero(~np.asarray(blocked))) <= DIRECT_BELOW
