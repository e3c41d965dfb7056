"""The ghost nodes of a relaxed coarse level: their values swapped with the parts
that own them (``partition.PartLevel``), as ``mpi.halo`` swaps ghost cells.

Two kinds of swap, each to every neighbour at once and then waited on under the
job's deadline: ``nodes`` (per-node arrays: the iterate before and after a sweep,
and the masses a coarser level is built from) into the ghosts' run of each array,
and ``cross`` (the transposed couplings of the entries to ghosts, which the
neighbour's rows hold) into the tail of the level's coupling array.
"""
from __future__ import annotations

import time

from ..mpi.tags import node_tag

CROSS = 15             # the tag's array index of the transposed couplings


class NodeHalo:
    """``wait(requests, what)`` waits under the job's deadline (``what``: a function of
    the pending requests' indices naming the lost ranks); ``rank_of``: a part's world
    rank, for that message."""

    def __init__(self, comm, plevel, level: int, wait, rank_of):
        self.comm, self.pl, self.level, self.wait, self.rank_of = comm, plevel, level, wait, rank_of
        self.seconds = 0.0

    def nodes(self, *arrays) -> None:
        """Each array's ghost values from their owners (own values out to them)."""
        pl = self.pl
        moves = []
        for i, a in enumerate(arrays):
            for nb in pl.neighbours:
                lo = pl.n_own + nb.ghost_at
                moves.append((nb.part, node_tag(self.level, i), a[lo:lo + nb.ghosts],
                              a[nb.send_nodes]))
        self._swap(moves, "node halo")

    def cross(self, data) -> None:
        """The transposed couplings of the entries to ghosts, after ``data``'s own."""
        pl = self.pl
        tag = node_tag(self.level, CROSS)
        moves = [(nb.part, tag, data[pl.entries + nb.cross_at:pl.entries + nb.cross_at + nb.cross],
                  data[nb.send_entries]) for nb in pl.neighbours]
        self._swap(moves, "coupling halo")

    def _swap(self, moves, what) -> None:
        """``moves``: (peer, tag, receive view, packed values to send); the packed
        arrays live here until every request is done."""
        if not moves:
            return
        t0 = time.perf_counter()
        reqs, peers = [], []
        for peer, tag, into, out in moves:
            reqs += [self.comm.Irecv(into, source=peer, tag=tag),
                     self.comm.Isend(out, dest=peer, tag=tag)]
            peers += [peer, peer]

        def lost(pending):
            names = sorted({self.rank_of(peers[i]) for i in pending})
            return f"lost rank {', '.join(map(str, names))} (multigrid {what})"
        self.wait(reqs, lost)
        self.seconds += time.perf_counter() - t0
