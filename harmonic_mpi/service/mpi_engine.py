"""The service's field under mpiexec: the slaves relax the levels, rank 0 serves.

Rank 0 keeps what ``FieldEngine`` keeps (the window, the level problems, the
switching rule, the focus patch) but never sweeps: its levels are a mirror of
what the slaves hold.  Every restart of the field (a new goal, map or window)
starts a *round* of the MPI job (``mpi.round.Round``) on the new levels, ending the
round in progress first.  While a round runs:

- a level arrives whole at rank 0 as soon as its slaves finish it, and only then
  counts as converged here (so the focus patch reads a whole converged field);
- ``vector`` asks the owners of the robot's cell, for each unconverged level, for
  the 3x3 cells around it (answered after the sweep in progress) and applies the
  rule to the mirror: a request never waits for convergence;
- ``field`` asks the finest level's slaves for their parts.

A coarse level of at most ``solver_limits.LEVEL_DIRECT_BELOW`` relaxing cells is no
work for the slaves: rank 0 solves it directly, one level a turn between requests,
before the round starts (as the one-process planner's first steps do), so that a
cold start steers by a solved field within one solve's time (~10 ms at 128 x 128),
not after the round's set-up.  The finest level always goes to the slaves.

Between rounds rank 0 pings the idle slaves and they answer, so every wait keeps a
deadline on both sides, and a slave lost while the job idles is noticed too.
"""
from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from ..field import ExtField
from ..mpi.config import JobConfig
from ..mpi.guard import LostRank
from ..mpi.master import warm_setup
from ..mpi.round import Round
from ..mpi.wire import POLL
from ..solver_limits import LEVEL_DIRECT_BELOW, MAX_CYCLES
from .engine import IDLE_POLL_MS, FieldEngine

ROUND_POLL_MS = 2          # while the slaves relax: how often rank 0 looks at the job
MAX_SWEEPS = 10_000_000    # a service level relaxes until it converges (or is restarted)


@dataclass
class Running:
    """The round in progress and the generation of the levels it relaxes: once the
    engine's generation moves on, what the round sends is stale."""
    round: Round
    generation: int


class MpiEngine(FieldEngine):
    def __init__(self, master, blocked, window=None, levels: int = 3, solver: str = "multigrid",
                 tol: float = 1e-6, sharing: str = "shared", check_every: int = 8,
                 balance: str = "dynamic"):
        # Rank 0's levels are kept as one process's multigrid planner keeps them: a
        # restart computes no estimate for the finer levels (they start from the
        # coarser solution, or the previous field).  As rbgs levels every restart paid
        # for three corridor estimates before the first reply (15-30 ms of a 512²
        # window's 25-55), which the slaves' multigrid did not need.
        super().__init__(blocked, window, levels=levels, solver="multigrid", tol=tol)
        self.master = master
        steps = MAX_CYCLES if solver == "multigrid" else MAX_SWEEPS
        # rounds never move their cuts (the master's patches need a fixed owner): each
        # round's strips follow the rates its slaves measured in the round before
        self.job = JobConfig(solver, tol, steps, check_every, sharing=sharing, persistent=True,
                             balance=balance)
        self.balance = None                 # the finest level's Balance of the last round
        self.rebalanced = 0                 # rounds whose strips moved from the round before
        self._rows = None                   # the finest level's strips in the last round
        self.running: Running | None = None
        self.generation = 0                 # bumped by every restart; a round keeps its own
        self.dirty = False                  # the levels changed since the last round started
        self.rounds = 0
        self.done_steps = 0                 # steps of the rounds already over
        self.rates = deque()                # (monotonic, steps) over the last second
        self.contact = time.monotonic()     # the last word rank 0 had with the slaves

    # -- restarts --------------------------------------------------------------------

    def _changed(self):
        self.generation += 1
        self.dirty = True

    def _restarted(self):
        super()._restarted()
        self._changed()

    def drop_field(self, e):
        super().drop_field(e)
        self._changed()

    def clear_goal(self):
        super().clear_goal()
        self._changed()

    # -- the service's turn ----------------------------------------------------------

    @property
    def iterating(self) -> bool:
        return False                        # rank 0 never sweeps: no step to interleave

    @property
    def relaxing(self) -> bool:
        """The slaves relax the current levels."""
        run = self.running
        return run is not None and not run.round.finished and not run.round.ending \
            and run.generation == self.generation

    def poll_ms(self) -> int:
        return ROUND_POLL_MS if self.running is not None or self.dirty else IDLE_POLL_MS

    def tick(self):
        self._advance()
        if self.running is None and self.dirty:
            if self.planner is not None and self._solve_local():
                return                      # one solve a turn: requests come between
            self.dirty = False
            if self.planner is not None:
                self._start()
        elif self.running is None:
            self.master.check_pings()
            if time.monotonic() - self.contact > self.master.timeout / 4:
                self.master.ping()
                self.contact = time.monotonic()

    def _advance(self):
        """Take what the round has sent; end it if the levels changed; close it when over."""
        run = self.running
        if run is None:
            return
        r, current = run.round, run.generation == self.generation
        over = r.poll()
        self.contact = time.monotonic()
        for a in r.arrived:
            if current:
                lev = self._levels()[a.level]
                lev.field = a.field
                lev.sweeps, lev.residual, lev.converged = a.sweeps, a.residual, a.converged
                lev.changed()
        r.arrived.clear()
        self._rate(self.done_steps + r.steps)
        if over:
            self._take_balance(r)
            r.release()
            self.done_steps += r.steps
            self.running = None
        elif not current:
            r.end()

    def warm_up(self, sweep: bool = True):
        """As the one-process engine's, rank 0's side of a round's set-up, and the
        slaves' calibration, now, before the socket is bound, not in the first goal's
        round.  Rank 0's multigrid set-up builds the hierarchy: from a cache that lacks
        its kernels (the compose image, whose build solves a map too small for
        multigrid) the first round's set-up compiled for 12 s with every request
        waiting, and the first get_command timed out."""
        super().warm_up(sweep)
        warm_setup(self.job.solver)
        if self.job.balance != "none":
            self.master.rates = self.master.calibrate()
            self.contact = time.monotonic()

    def _take_balance(self, r):
        b = r.balances()[0]
        if b is None:
            return
        rows = [tuple(c) for c in r.levels[0].decomposition.row_ranges]
        if self._rows is not None and len(self._rows) == len(rows) and self._rows != rows:
            self.rebalanced += 1
        self._rows, self.balance = rows, b

    def balance_status(self):
        """status.balance: the mode, and per slave of the finest level its share of the
        cells and its rate in the last round; None before a round is over."""
        if self.balance is None:
            return {"mode": self.job.balance} if self.job.balance != "none" else None
        b = self.balance.fields()
        del b["log"], b["move_seconds"], b["loop_end_unix"]
        b["repartitions"] = self.rebalanced
        return b

    def _levels(self) -> list:
        """The anytime levels rank 0 mirrors (the windowed planner's)."""
        return self.planner.levels

    def _slave_levels(self) -> int:
        """How many levels, finest first, the slaves relax: the others are small
        coarse ones that rank 0 solves (the levels shrink with k, so they are the last)."""
        levels = self._levels()
        n = len(levels)
        while n > 1 and np.count_nonzero(levels[n - 1].problem.links_p) <= LEVEL_DIRECT_BELOW:
            n -= 1
        return n

    def _relaxed_by(self, k: int) -> str:
        return "slaves" if k < self._slave_levels() else "server"

    def _solve_local(self) -> bool:
        """Solve the coarsest unsolved level that rank 0 keeps, if any (True)."""
        levels = self._levels()
        todo = [k for k in range(self._slave_levels(), len(levels)) if not levels[k].converged]
        if not todo:
            return False
        self.planner.planner.solve_coarsest()     # todo[-1], the anytime planner's
        return True

    def _start(self):
        levels = self._levels()[:self._slave_levels()]
        for k in reversed(range(len(levels))):  # coarsest first: each starts from the coarser
            lev = levels[k]
            if lev.field is None:
                lev.field = ExtField.from_log(self.planner.planner.start_of(k))
                lev.start = None
                lev.changed()
        rnd, error = self.master.start_levels([lev.problem for lev in levels],
                                              [lev.field for lev in levels], self.job)
        self.contact = time.monotonic()
        if error:
            self.drop_field(error)
            self.dirty = False
            return
        self.running = Running(rnd, self.generation)
        self.rounds += 1

    def _rate(self, steps):
        now = time.monotonic()
        if not self.rates or self.rates[-1][1] != steps:
            self.rates.append((now, steps))
        while len(self.rates) > 2 and self.rates[0][0] < now - 1.0:
            self.rates.popleft()

    @property
    def steps(self) -> int:
        """The slaves' steps over every round (from their heartbeats)."""
        return self.done_steps + (self.running.round.steps if self.running is not None else 0)

    def sweeps_per_second(self) -> float:
        if len(self.rates) < 2 or time.monotonic() - self.rates[-1][0] > 1.0:
            return 0.0
        (t0, s0), (t1, s1) = self.rates[0], self.rates[-1]
        return (s1 - s0) / max(t1 - t0, 1e-9)

    # -- answers ---------------------------------------------------------------------

    def vector(self):
        if self.planner is None:
            return None, None
        self._advance()
        if self.relaxing:
            self._refresh_patches()
        return self.planner.vector()

    def _refresh_patches(self):
        levels = self._levels()[:self._slave_levels()]
        x, y = self.planner.window.to_local(*self.robot)
        asks = []
        for k, lev in enumerate(levels):
            cx, cy = x // lev.factor, y // lev.factor
            h, w = lev.problem.shape
            if not lev.converged and 0 <= cx < w and 0 <= cy < h and lev.problem.reach[cy, cx]:
                asks.append((k, cx, cy))
        if not asks:
            return
        for (k, cx, cy), patch in zip(asks, self.running.round.patches(asks)):
            lev = levels[k]
            lev.field.m[cy:cy + 3, cx:cx + 3] = patch.m    # padded rows cy..cy+2: the cell +-1
            lev.field.lev[cy:cy + 3, cx:cx + 3] = patch.lev
            lev.sweeps, lev.residual = patch.sweeps, patch.residual
            lev.changed()

    def field(self, level: int = 0):
        if self.planner is not None:
            self._advance()
            lev = self._levels()[level]
            if self.relaxing and level < self._slave_levels() and not lev.converged:
                lev.field = self.running.round.snapshot(level)
                lev.changed()
        return super().field(level)

    def round_count(self) -> int:
        """Rounds the slaves have started (each a field's relaxation between changes)."""
        return self.rounds

    def hosts(self) -> list:
        """Rank 0's host, then each slave's (known from the first round on)."""
        return self.master.hosts or super().hosts() + [None] * self.master.slaves

    def close(self):
        """End the round in progress and let the slaves exit."""
        if self.running is not None:
            r = self.running.round
            r.end()
            deadline = time.monotonic() + self.master.timeout
            while not r.poll():
                if time.monotonic() > deadline:
                    raise LostRank("the slaves did not end their round")
                time.sleep(POLL)
            r.release()
            self.running = None
        self.master.fail(None, exit_code=0)
