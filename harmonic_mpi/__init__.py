"""SPOTT harmonic-function path planner: kernels, solvers, decomposition, planner service."""
__version__ = "0.1.0"
