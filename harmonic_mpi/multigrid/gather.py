"""Where each part's rows sit among the coarse rank's: the gather of the level
built on the parts (level 1, or the last distributed level) and the scatter of its
factors back.  A strip's nodes are one contiguous run of the global numbering
(its values are received in place); a block's are one run per block row, placed
and taken by the compiled loops below.
"""
from __future__ import annotations

import numpy as np

from ..jit import njit
from .partition import segments

NODE, ENTRY = 0, 1        # an array of the level with a value per node, or per CSR entry


def _index(ids):
    """A slice where the ids run contiguously (a strip's nodes: its values are sent
    and received in place), else the runs of consecutive ids, (starts, lengths): a
    block's nodes make one run per block row (the numbering is block-row-major)."""
    if not len(ids):
        return slice(0, 0)
    if ids[-1] - ids[0] + 1 == len(ids):
        return slice(int(ids[0]), int(ids[-1]) + 1)
    cut = np.flatnonzero(np.diff(ids) != 1) + 1
    first = np.concatenate([[0], cut])
    return ids[first].astype(np.int64), np.diff(np.concatenate([first, [len(ids)]])).astype(np.int64)


@njit(cache=True)
def _put_runs(full, values, starts, lens):
    """``values`` (compact) into ``full`` at the runs, where fancy indexing would read
    an index per value (measured at 1024^2, 1x2 blocks, the coarse rank's placing and
    taking of a cycle: 6.7 ms, by fancy indexing 9.9 ms, as plain copies 3.1 ms; the
    cycle takes ~190 ms under mpiexec -n 3)."""
    k = 0
    for r in range(starts.shape[0]):
        a = starts[r]
        for t in range(lens[r]):
            full[a + t] = values[k]
            k += 1


@njit(cache=True)
def _take_runs(full, starts, lens, out):
    k = 0
    for r in range(starts.shape[0]):
        a = starts[r]
        for t in range(lens[r]):
            out[k] = full[a + t]
            k += 1


class Layout:
    """Where each part's rows sit in the coarse rank's global level 1: its nodes
    (``order[starts[s]:starts[s + 1]]``, sorted) and their CSR entries, each a slice
    where contiguous (strips, blocks of one column) or runs (the other blocks: their
    values arrive compact and are placed)."""

    def __init__(self, order, starts, indptr):
        self.index = []
        for s in range(len(starts) - 1):
            ids = order[starts[s]:starts[s + 1]]
            self.index.append((_index(ids), _index(segments(indptr, ids)[1])))
        self.spare = {}

    def size(self, s, kind) -> int:
        ix = self.index[s][kind]
        return ix.stop - ix.start if isinstance(ix, slice) else int(ix[1].sum())

    def in_place(self, s, kind) -> bool:
        """Whether part s's values are received straight into the global array."""
        return isinstance(self.index[s][kind], slice)

    def target(self, full, s, kind, key):
        """Where part s's compact values of ``full`` are received: a view of it, or a
        buffer kept under ``key`` (then ``place`` it)."""
        if self.in_place(s, kind):
            return full[self.index[s][kind]]
        buf = self.spare.get(key)
        if buf is None or buf.dtype != full.dtype:
            buf = self.spare[key] = np.empty(self.size(s, kind), dtype=full.dtype)
        return buf

    def place(self, full, s, kind, values):
        ix = self.index[s][kind]
        if isinstance(ix, slice):
            full[ix] = values
        else:
            _put_runs(full, values, *ix)

    def take(self, full, s, kind):
        """Part s's values of ``full``, compact (a view where contiguous)."""
        ix = self.index[s][kind]
        if isinstance(ix, slice):
            return full[ix]
        out = np.empty(self.size(s, kind), dtype=full.dtype)
        _take_runs(full, *ix, out)
        return out
