"""The job's configuration: how the levels are relaxed (``JobConfig``, the
commands' options), who holds which part of each level (``LevelConfig``), and
what every slave receives at the start of a round (``RoundSetup``).

Importing this module loads no MPI: the commands read ``LEVEL_RANKS`` and
``DISTRIBUTED_SOLVERS`` at start-up."""
from __future__ import annotations

from dataclasses import dataclass

from .decomposition import Decomposition

DISTRIBUTED_SOLVERS = ("jacobi", "rbgs", "sor", "multigrid")
DEFAULT_MPI_SOLVER = "multigrid"
LEVEL_RANKS = ("shared", "split")


@dataclass(frozen=True)
class JobConfig:
    """How to relax the levels of one round.  ``blocks``: the process grid for
    ``decomposition="blocks"`` when a level has every slave (None: chosen).
    ``sharing``: see ``assign_groups``.  ``persistent`` (the planner service): the
    slaves send each level as it finishes, stop early when told, and wait for
    another round afterwards."""
    solver: str
    tol: float
    max_sweeps: int
    check_every: int = 8
    omega: float | None = None
    decomposition: str = "strips"
    blocks: tuple | None = None
    sharing: str = "shared"
    persistent: bool = False
    balance: str = "none"        # none | static | dynamic (``balance``)


@dataclass(frozen=True)
class LevelConfig:
    """One level's layout: its parts, ghost depth, kernel weights (we, wd) and the
    slaves (0-based) holding it, part s on ``group[s]``.  ``line_cells``: the
    relaxing cells of each row (for moving the strips' cuts; empty when they stay).
    ``relaxed``: multigrid's coarse levels relaxed on the parts (``multigrid.partition``)."""
    decomposition: Decomposition
    depth: int
    group: list
    weights: tuple
    line_cells: tuple = ()
    relaxed: int = 0

    def owner(self, x: int, y: int) -> int:
        """The world rank of the slave that owns cell (x, y)."""
        return self.group[self.decomposition.owner(x, y)] + 1

    @property
    def ranks(self) -> list:
        """The world ranks holding the level."""
        return [s + 1 for s in self.group]


@dataclass(frozen=True)
class RoundSetup:
    """Broadcast to every slave at the start of a round (pickled, set-up only)."""
    job: JobConfig
    levels: tuple
    timeout: float


def mpi_default_solver(decomposition: str, levels: int) -> str:
    """The solver under mpiexec when none is named: multigrid, on strips or blocks
    and any number of levels (each with its own hierarchy)."""
    return DEFAULT_MPI_SOLVER


def ghost_depth(solver: str, dec) -> int:
    """Two ghost rows let strip Gauss-Seidel/SOR swap halos once a sweep (see
    ``LevelBlock._strip_sweep``); that needs strips of at least four rows."""
    if solver != "jacobi" and dec.dims[1] == 1 and dec.parts > 1 and dec.min_rows() >= 4:
        return 2
    return 1


def assign_groups(work, slaves: int, sharing: str) -> list:
    """The slaves (0-based) that hold each level.  ``shared``: every slave holds a
    part of every level.  ``split``: disjoint groups, one level each, sized by the
    level's relaxing cells; with fewer slaves than levels the coarsest levels share
    the last slave."""
    n = len(work)
    if sharing not in LEVEL_RANKS:
        raise ValueError(f"unknown level sharing {sharing!r}: choose {', '.join(LEVEL_RANKS)}")
    if sharing == "shared" or n == 1:
        return [list(range(slaves)) for _ in range(n)]
    if slaves <= n:
        return [[min(k, slaves - 1)] for k in range(n)]
    counts = [1] * n
    for _ in range(slaves - n):
        k = max(range(n), key=lambda k: work[k] / counts[k])
        counts[k] += 1
    groups, s = [], 0
    for c in counts:
        groups.append(list(range(s, s + c)))
        s += c
    return groups
