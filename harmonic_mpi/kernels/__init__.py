"""Relaxation kernels.  Two backends with one signature each: ``numba`` (used) and
``numpy`` (the reference in tests).  Pick one with ``backend(name)``; a backend is
imported when first asked for (numba's import alone costs about 0.3 s)."""
import importlib

from .layout import DI, DJ, KERNELS, LEVEL_BITS, LN2, STEP, colour_of, kernel_weights

BACKENDS = {"numba": "numba_kernels", "numpy": "numpy_kernels"}     # name -> module


def backend(name: str = "numba"):
    try:
        module = BACKENDS[name]
    except KeyError:
        raise ValueError(f"unknown kernel backend {name!r}: choose {', '.join(BACKENDS)}") from None
    return importlib.import_module(f"{__name__}.{module}")


__all__ = ["BACKENDS", "DI", "DJ", "KERNELS", "LEVEL_BITS", "LN2", "STEP", "backend",
           "colour_of", "kernel_weights"]
