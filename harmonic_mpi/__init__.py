"""SPOTT harmonic-function path planner: kernels, solvers, decomposition, planner service.

The Python API (docs/api.md)::

    import harmonic_mpi as hm
    grid = hm.load_map("office.map")
    p = hm.plan(grid, start=(5, 5), goal=(90, 60))

Its names are loaded on first use, so that a command line which needs none of them
(``harmonic-planner``, ``spott-node``) does not pay for their imports."""
from __future__ import annotations

from typing import TYPE_CHECKING

__version__ = "0.1.0"

_API = ("Field", "OccupancyGrid", "Plan", "UserError", "load_map", "plan")
__all__ = ["__version__", *_API]

if TYPE_CHECKING:
    from .api import Field, OccupancyGrid, Plan, UserError, load_map, plan


def __getattr__(name: str):
    if name in _API:
        from . import api
        return getattr(api, name)
    raise AttributeError(f"module 'harmonic_mpi' has no attribute {name!r}")


def __dir__():
    return sorted([*globals(), *_API])
