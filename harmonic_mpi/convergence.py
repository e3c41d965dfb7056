"""Convergence: how a relaxation measures its residual and tunes its over-relaxation.

The residual is the largest change of log V a sweep makes, ``log(1 + gap)`` of the
kernels' relative gap, so that it means the same at every dynamic range.
"""
from __future__ import annotations

import math


def log_gap(gap: float) -> float:
    """The kernels' largest relative change ``gap`` as a change of log V."""
    return math.log1p(gap) if math.isfinite(gap) else math.inf


class AdaptiveOmega:
    """Hageman-Young adaptive SOR: from the residual's decay rate q per sweep under the
    current omega, estimate rho_J^2 = (q + omega - 1)^2 / (q omega^2) and move omega to
    2 / (1 + sqrt(1 - rho_J^2)); halve the over-relaxation whenever the residual grows
    over a window.  ``observe`` takes the residual every ``sweeps`` sweeps (1 in one
    process; the reduction interval in the MPI job)."""

    WINDOW = 8          # sweeps per decision
    CAP = 1.95

    def __init__(self, fixed=None):
        self.fixed = fixed is not None
        self.omega = float(fixed) if self.fixed else 1.0
        self.seen = []          # (sweep, gap)

    def observe(self, gap, sweeps=1):
        last = self.seen[-1][0] if self.seen else 0
        now = last + sweeps
        self.seen.append((now, gap))
        # decide once per WINDOW sweeps, after a first window of plain Gauss-Seidel
        if self.fixed or now < 2 * self.WINDOW or now // self.WINDOW == last // self.WINDOW:
            return
        n0, a = next(((n, g) for n, g in reversed(self.seen) if now - n >= self.WINDOW), (0, None))
        b = gap
        if a is None or not (math.isfinite(a) and math.isfinite(b) and a > 0 and b > 0):
            return
        if b >= a:
            self.omega = 1.0 + 0.5 * (self.omega - 1.0)
            return
        q, w = (b / a) ** (1.0 / (now - n0)), self.omega
        if q <= w - 1.0:                      # already at (or past) the optimum
            return
        rho2 = (q + w - 1.0) ** 2 / (q * w * w)
        if rho2 < 1.0:
            self.omega = max(w, min(2.0 / (1.0 + math.sqrt(1.0 - rho2)), self.CAP))
