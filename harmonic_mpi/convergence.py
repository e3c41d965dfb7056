"""Convergence: how a relaxation measures its residual, decides that it is done,
and tunes its over-relaxation.

The residual is the largest change of log V a sweep makes, ``log(1 + gap)`` of the
kernels' relative gap, so that it means the same at every dynamic range.  The stop
rule (``StopRule``): sweep, log the gap, and once it is under tol confirm with the
true residual of the discrete equation (a sweep's change can be small while the
field is still far from the solution only if the sweep moves little, so the cheap
gap decides when the dearer check runs).
"""
from __future__ import annotations

import math


def log_gap(gap: float) -> float:
    """The kernels' largest relative change ``gap`` as a change of log V."""
    return math.log1p(gap) if math.isfinite(gap) else math.inf


def true_residual(kb, fld, problem) -> float:
    """The largest residual of the discrete equation, as a change of log V, of the
    field ``fld`` on ``problem`` with the kernel backend ``kb``."""
    we, wd = problem.weights
    return log_gap(kb.residual(fld.m, fld.lev, problem.links_p, we, wd))


class StopRule:
    """Sweep, log the gap, confirm with the true residual.

    ``check(gap)`` takes the kernels' gap of the last sweep (in the MPI job: already
    reduced across the ranks) and returns whether the field has converged: the
    logged gap is under ``tol`` and so is ``true_residual()`` (a callable, asked only
    then; in the MPI job an allreduce that every rank calls alike, which holds since
    every rank sees the same reduced gap).  ``monitored`` is the last logged gap,
    ``residual`` the best-known residual (the true one once it was asked), and
    ``history`` the (sweep, logged gap) pairs when ``check`` is given the sweep."""

    def __init__(self, tol: float, true_residual):
        self.tol, self.true_residual = tol, true_residual
        self.monitored = self.residual = math.inf
        self.history = []

    def check(self, gap: float, sweep=None) -> bool:
        r = self.monitored = log_gap(gap)
        if sweep is not None:
            self.history.append((sweep, r))
        if r < self.tol:
            r = self.true_residual()
        self.residual = r
        return r < self.tol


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
