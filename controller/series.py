"""The controller's run history, bounded: a robot that drives for hours must not grow
its controller without end (issue 22's soak). Each series keeps what its readers
need (docs/controller.md, "The run's history"):

- ``Thinned``: the whole run at a coarser step once full (the trajectory, the speeds,
  drawn by the views and written to ``--json``);
- ``Recent``: the latest entries, and a count of those let go (events, goals);
- ``TickTimes``: the loop's busy time, as mean and max over the run and p99 over the
  latest ticks.
"""
from __future__ import annotations

from collections import deque

import numpy as np

SERIES_KEPT = 20_000        # trajectory and speed samples kept (~17 min at 20 Hz in full)
EVENTS_KEPT = 2_000         # events and goal changes kept
TICKS_KEPT = 1 << 17        # ticks the p99 is taken over (~1.8 h at 20 Hz)


class Thinned(list):
    """A list that, on reaching ``cap`` entries, drops every other one and from then
    on keeps one sample in two of what is appended, so it spans the whole run at an
    even step; the newest entry is always kept, so the last pose is never lost.

    A plain ``list`` to its readers (json, msgpack, slicing)."""

    def __init__(self, cap: int = SERIES_KEPT):
        super().__init__()
        if cap < 4:
            raise ValueError("a thinned series keeps at least 4 entries")
        self.cap, self.stride, self._skipped = cap, 1, 0

    def append(self, item) -> None:
        self._skipped += 1
        if self._skipped < self.stride and len(self) > 1:
            self[-1] = item          # the newest stands in until the stride is made
            return
        self._skipped = 0
        super().append(item)
        if len(self) >= self.cap:
            del self[1:-1:2]         # keep the first and the newest, halve the rest
            self.stride *= 2


class Recent(deque):
    """The latest ``cap`` entries; ``dropped`` counts the older ones let go."""

    def __init__(self, items=(), cap: int = EVENTS_KEPT):
        super().__init__(items, maxlen=cap)
        self.dropped = 0

    def append(self, item) -> None:
        if len(self) == self.maxlen:
            self.dropped += 1
        super().append(item)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return list(self)[i]
        return super().__getitem__(i)


class TickTimes:
    """Seconds each tick spent working: count, mean and max over the run, p99 over
    the latest ``cap`` ticks (a ring, so an hour costs what a minute does)."""

    def __init__(self, cap: int = TICKS_KEPT):
        self.ring = np.zeros(cap)
        self.n, self.total, self.max = 0, 0.0, 0.0

    def append(self, seconds: float) -> None:
        self.ring[self.n % len(self.ring)] = seconds
        self.n += 1
        self.total += seconds
        if seconds > self.max:
            self.max = seconds

    def __len__(self) -> int:
        return self.n

    def summary_ms(self) -> dict:
        if not self.n:
            return {"mean": None, "p99": None, "max": None}
        recent = self.ring[:min(self.n, len(self.ring))]
        return {"mean": round(self.total / self.n * 1e3, 3),
                "p99": round(float(np.percentile(recent, 99)) * 1e3, 3),
                "max": round(self.max * 1e3, 3)}
