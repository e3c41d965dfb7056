"""Multigrid's cuts moving between cycles (dynamic balance, ``mpi.balance``).

A relaxation solver's strips move rows between neighbours and go on
(``LevelBlock.migrate``).  A multigrid part also holds its slices of the hierarchy
(``partition.plan_levels``), which only rank 0 has whole, and building them takes
rank 0 seconds at 4096^2.  So a move goes in two steps:

1. At a check where the parts agree that a move pays (``balance.MG_DRIFT``) and the
   window before leaned the same way (``balance.leans_alike``), the level's first
   part sends rank 0 the new cuts (``Move``).  Rank 0 builds every
   part's levels for them (``master_parts``), sends them as at the round's set-up
   and then a word to each part that they are there (``Replanner``).  Meanwhile
   the parts go on cycling on the old cuts: the build costs them nothing where rank
   0 has a core of its own.
2. At the first check where every part has that word (``Move.arrived``, reduced
   with the check), each part moves its cells' field and links to the new strips
   (``migrate``), receives its levels, and goes on from the moved field with the
   back-off, the clock and the waits it had (``PartMultigrid.carry``).  A move
   still under way when the loop ends is dropped: its levels are received and let
   go (``Move.drop``), so that rank 0's sends complete.

The cycle is rebuilt, not the field: the iterate after the move is the one
before, and the solve converges to the same field (within tol) as any other
decomposition's.  At the round's end the parts move back to the master's first
layout, as the strips do, so the gather and the owners of cells stay those rank 0
made.
"""
from __future__ import annotations

import numpy as np

from ..mpi.decomposition import Decomposition
from ..mpi.guard import wait
from ..mpi.tags import TAG_MG_REPLAN
from ..mpi.wire import POLL
from .distributed import master_parts, master_sends, receive_part, take_part


def request_words(world_size: int) -> int:
    """int64 words of a request: the level, its parts, then parts + 1 cuts (padded to
    the most parts a level can have)."""
    return 2 + world_size


class Move:
    """A part's side of a move of its level's cuts to ``ranges``: asked of rank 0
    at once, made by ``finish`` once every part's levels are there."""

    def __init__(self, part, ranges):
        b = self.b = part.b
        self.part, self.ranges = part, [tuple(r) for r in ranges]
        world = b.world
        self._word = np.zeros(1, dtype=np.int64)
        self._ready = world.Irecv(self._word, source=0, tag=TAG_MG_REPLAN)
        if b.part == 0:
            msg = np.zeros(request_words(world.Get_size()), dtype=np.int64)
            cuts = [a for a, _ in ranges] + [ranges[-1][1]]
            msg[:2 + len(cuts)] = [b.level, len(ranges), *cuts]
            part._wait([world.Isend(msg, dest=0, tag=TAG_MG_REPLAN)],
                       "lost rank 0 (multigrid move request)")

    def arrived(self) -> bool:
        """Rank 0 has sent this part its levels for the new cuts."""
        return bool(self._ready.Test())

    def finish(self):
        """Every part of the level calls this at the same check: the field moves to
        the new cuts, and the ``PartMultigrid`` for them is returned."""
        part, b = self.part, self.b
        part._wait([self._ready], "lost rank 0 (multigrid move)")
        b.migrate(self.ranges)
        new = receive_part(b.world, b, part._guard, part.timeout, part.sleep_arg)
        new.carry(part)
        new.begin()
        return new

    def drop(self) -> None:
        """Rank 0's levels for this move, received and let go: the cuts stay."""
        part, b = self.part, self.b
        part._wait([self._ready], "lost rank 0 (multigrid move)")
        shape = moved_shape(b.links.shape, b.dec.row_ranges[b.part], self.ranges[b.part])
        take_part(b.world, shape, b.part, part._guard, part.timeout)


def moved_shape(shape, old, new) -> tuple:
    """A strip's padded block shape once its rows ``old`` become ``new``: the ghost
    rows and the columns stay."""
    return (shape[0] - (old[1] - old[0]) + (new[1] - new[0]), shape[1])


class Replanner:
    """Rank 0's side: one standing receive per slave for a move request; each one
    answered with the level's parts for its new cuts, then the word (sent without
    waiting, so rank 0 goes on polling).  ``plans``: per level that may move, its problem, hierarchy and narrow
    links, kept from the set-up."""

    def __init__(self, comm, levels, plans: dict, timeout: float):
        self.comm, self.levels, self.plans, self.timeout = comm, levels, plans, timeout
        size = comm.Get_size()
        self.bufs = np.zeros((size, request_words(size)), dtype=np.int64)
        self.reqs = {r: self._listen(r) for r in range(1, size)}
        self.sending = []                       # (the sends, the arrays they send)
        self.asked = {}                         # per level, the moves built (made, or dropped at the end)

    def _listen(self, r):
        return self.comm.Irecv(self.bufs[r], source=r, tag=TAG_MG_REPLAN)

    def poll(self) -> None:
        from mpi4py import MPI
        for r, req in self.reqs.items():
            if req.Test():
                self._answer(self.bufs[r].copy())
                self.reqs[r] = self._listen(r)
        self.sending = [(reqs, keep) for reqs, keep in self.sending if not MPI.Request.Testall(reqs)]

    def _answer(self, msg) -> None:
        k, parts = int(msg[0]), int(msg[1])
        lv = self.levels[k]
        problem, levels, open_links = self.plans[k]
        cuts = [int(c) for c in msg[2:3 + parts]]
        first = lv.decomposition
        dec = Decomposition(first.shape, first.dims, list(zip(cuts[:-1], cuts[1:])), first.col_ranges)
        prepared = master_parts(problem, dec, lv.depth, levels, lv.relaxed, open_links)
        reqs = master_sends(self.comm, prepared, lv.group)
        word = np.ones(1, dtype=np.int64)          # after the sends: a part that sees it finds them
        reqs += [self.comm.Isend(word, dest=s + 1, tag=TAG_MG_REPLAN) for s in lv.group]
        self.sending.append((reqs, (prepared, word)))
        self.asked[k] = self.asked.get(k, 0) + 1

    def close(self) -> None:
        """The round is over: no request is left to come, every answer went."""
        for req in self.reqs.values():
            req.Cancel()
            req.Wait()
        for reqs, _ in self.sending:
            wait(reqs, self.timeout, "lost rank (multigrid move)", sleep=POLL)
        self.sending = []
