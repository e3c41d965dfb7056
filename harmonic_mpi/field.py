"""The field in extended-exponent form and its conversion to and from log V.

V = 1 - U lies in (0, 1]; far from the goal it falls far below float64's range
(e^-745), so it is held as mantissa ``m`` and level ``lev`` with
V = m * 2**(LEVEL_BITS * lev).  The kernels renormalise as they go.
"""
from __future__ import annotations

import numpy as np

from .kernels.layout import LEVEL_BITS, LN2

_LEVEL_LOG = LEVEL_BITS * LN2


_ROWS = 256             # rows of ``lev`` widened to float64 at a time


def log_of(m: np.ndarray, lev: np.ndarray) -> np.ndarray:
    """log V of mantissas and levels (any slice of a field): -inf where m is 0.
    The levels are added a band of rows at a time: widened whole, they cost a second
    float64 array the size of the field, and at the end of a solve that was the
    process's peak (8 of its 165 B a cell at 4096^2)."""
    with np.errstate(divide="ignore"):
        out = np.log(m)
    if out.ndim == 0:
        return out + float(lev) * _LEVEL_LOG
    for a in range(0, out.shape[0], _ROWS):
        band = out[a:a + _ROWS]
        band += lev[a:a + _ROWS] * _LEVEL_LOG
    return out


class ExtField:
    """Mantissa and level arrays of a block with one ghost layer (Dirichlet ghosts: V=0)."""

    def __init__(self, m_p: np.ndarray, lev_p: np.ndarray):
        self.m = m_p
        self.lev = lev_p

    @classmethod
    def from_log(cls, log_v: np.ndarray) -> "ExtField":
        """From log V (-inf where V = 0) on the H x W interior."""
        h, w = log_v.shape
        m = np.zeros((h + 2, w + 2))
        lev = np.zeros((h + 2, w + 2), dtype=np.int16)
        ok = np.isfinite(log_v)
        level = np.zeros((h, w))
        level[ok] = np.round(log_v[ok] / _LEVEL_LOG)
        mant = np.where(ok, np.exp(np.where(ok, log_v - level * _LEVEL_LOG, 0.0)), 0.0)
        m[1:-1, 1:-1] = mant
        lev[1:-1, 1:-1] = level.astype(np.int16)
        return cls(m, lev)

    def to_log(self) -> np.ndarray:
        return log_of(self.m[1:-1, 1:-1], self.lev[1:-1, 1:-1])

    def copy(self) -> "ExtField":
        return ExtField(self.m.copy(), self.lev.copy())
