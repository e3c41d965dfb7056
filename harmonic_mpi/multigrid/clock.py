"""Where a multigrid solve's time goes: seconds and calls by level and phase.

A benchmark hands a ``CycleClock`` to ``Multigrid`` (or ``solve_multigrid``); without
one the cycle times nothing.  Level 0 is the fine grid; a coarse level k's phases
are those run while level k is the current one (its own sweeps, the build of level
k+1 from it, its correction from level k+1), so the rows add up to the cycles' time
with nothing counted twice.

Phases:
  fine grid   ``smooth`` (the four-colour sweep and the ordered pass), ``restrict``
              (level 1's equations from the field), ``prolong`` (the field times
              level 1's factors);
  coarse      ``relax`` (Gauss-Seidel), ``build`` (level k+1's equations from level
              k's), ``correct`` (level k's iterate times level k+1's), ``solve`` (the
              coarsest level's exact solve);
  set-up      ``estimate``, ``hierarchy``, ``order`` (level "setup");
  under mpiexec (``part.PartMultigrid``) also ``swap`` (a relaxed level's ghost
              nodes), and at the gathered level ``gather``, ``solve`` (the coarse
              rank's) and ``scatter`` (where the others wait for that solve).
What a solve spends beyond the rows is its convergence tests between cycles.
"""
from __future__ import annotations

import time
from collections import defaultdict
from contextlib import contextmanager, nullcontext

_IDLE = nullcontext()


class CycleClock:
    def __init__(self):
        self.seconds = defaultdict(float)
        self.calls = defaultdict(int)

    @contextmanager
    def _timing(self, level, phase):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[level, phase] += time.perf_counter() - t0
            self.calls[level, phase] += 1

    def phase(self, level, phase):
        return self._timing(level, phase)

    def total(self, setup: bool = True) -> float:
        return sum(s for (lv, _), s in self.seconds.items() if setup or lv != "setup")

    def rows(self, per: float = 1.0) -> list[dict]:
        """One row per (level, phase), in level order: seconds, calls and
        ``seconds / per`` (a benchmark passes the work unit's seconds times cycles)."""
        def key(item):
            (lv, ph), _ = item
            return (1 << 30 if lv == "setup" else lv, ph)
        return [{"level": lv, "phase": ph, "seconds": s, "calls": self.calls[lv, ph],
                 "per": s / per} for (lv, ph), s in sorted(self.seconds.items(), key=key)]


def timer(clock: CycleClock | None, level, phase):
    """``clock.phase(level, phase)``, or a context that times nothing."""
    return _IDLE if clock is None else clock.phase(level, phase)
