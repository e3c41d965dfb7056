"""Multiplicative aggregation multigrid for the harmonic field (see ``docs/numerics.md``).

``hierarchy``: which nodes merge at each level (the structure, once per problem);
``galerkin``: the coarse equations from the current field, and the corrections;
``cycle``: the cycle that ties them to the fine kernels.
"""
from .cycle import Multigrid, Options

__all__ = ["Multigrid", "Options"]
