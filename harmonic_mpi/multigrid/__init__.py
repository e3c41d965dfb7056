"""Multiplicative aggregation multigrid for the harmonic field (see ``docs/numerics.md``).

``hierarchy``: which nodes merge at each level (the structure, once per problem);
``galerkin``: the coarse equations from the current field, and the corrections;
``cycle``: the cycle that ties them to the fine kernels;
``clock``: where a solve's time goes, by level and phase (for the benchmarks);
``distributed``: the cycle under mpiexec.
"""
from .clock import CycleClock, timer
from .cycle import CoarseSolver, Multigrid, Options

__all__ = ["CoarseSolver", "CycleClock", "Multigrid", "Options", "timer"]
