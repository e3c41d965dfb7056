"""Anytime planning (single process): fields at several resolutions iterate together,
and a trajectory vector is always available from the finest level that can be
trusted.

Level 0 is the planning grid; level k merges 2^k x 2^k cells, built from level
k-1 so that walls and passages keep their topology (``coarse_level``: a one-cell
wall becomes a cut coupling instead of vanishing).  Every ``step`` gives each
unconverged level one sweep of four-colour Gauss-Seidel, so coarse levels, being small, converge first.  With
``seed``, a level that converges restarts the next finer one from its field,
interpolated.  Measured on the office map, that costs sweeps rather than saving
them (a 2x2 goal block holds far more potential than the one goal cell, so the
coarse field is no close estimate of the fine one); it is off by default.
Control climbs from coarse to fine by one of the paper's rules, and an update of
the map or the goal drops it back to the coarsest level.

``solver="direct"`` solves one level exactly per ``step`` instead, coarsest first,
each starting from the next coarser solution (the scaled LU needs only a fair
estimate of log V, and interpolating a solved coarse level is cheaper than the
corridor estimate on large windows).  With ``warm`` (default), a map update with the
same goal starts every level from its previous field where the cell is still
reachable; a new goal starts cold.

Where each part lives: ``pyramid`` (the levels' grids, ``coarse_level``, ``refine``),
``level`` (``Level`` and its vector, ``Focus``), ``switching`` (the rules, ``switch_level``),
``planner`` (``AnytimePlanner``).
"""
from .level import Focus, Level
from .planner import LEVEL_SOLVERS, AnytimePlanner
from .pyramid import coarse_level, pyramid, refine
from .switching import RULES, angle, switch_level

__all__ = ["LEVEL_SOLVERS", "RULES", "AnytimePlanner", "Focus", "Level",
           "angle", "coarse_level", "pyramid", "refine", "switch_level"]
