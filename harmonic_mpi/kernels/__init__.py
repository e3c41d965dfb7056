"""Relaxation kernels.  Two backends with one signature each: ``numba`` (used) and
``numpy`` (the reference in tests).  Pick one with ``backend(name)``."""
from . import numba_kernels, numpy_kernels
from .layout import DI, DJ, KERNELS, LEVEL_BITS, LN2, STEP, colour_of, kernel_weights

BACKENDS = {"numba": numba_kernels, "numpy": numpy_kernels}


def backend(name: str = "numba"):
    try:
        return BACKENDS[name]
    except KeyError:
        raise ValueError(f"unknown kernel backend {name!r}: choose {', '.join(BACKENDS)}") from None


__all__ = ["BACKENDS", "DI", "DJ", "KERNELS", "LEVEL_BITS", "LN2", "STEP", "backend",
           "colour_of", "kernel_weights"]
