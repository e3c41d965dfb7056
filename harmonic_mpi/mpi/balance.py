"""Load balancing across unequal hosts (the paper's PVM did it for SPARC and SGI
workstations): each slave's share of a level follows its measured speed.

- ``static``: before the first round rank 0 asks every slave for a short
  calibration (``calibrate``: the strip kernel on a fixed block, ``CALIBRATE_SECONDS``),
  and splits the strips in proportion to the rates; the service's later rounds
  split by the rates its slaves measured in the round before.
- ``dynamic``: as static, and while a level relaxes its slaves measure their own
  rate (cells relaxed per second of relaxing, so halo waits do not count, but time
  the host took from the process inside a wait does) over windows of at least
  ``WINDOW_SECONDS``; when the predicted time of the slowest
  strip exceeds the balanced one by ``DRIFT`` they move the cut rows between
  neighbours (``LevelBlock.migrate``).

Everything a decision needs is reduced or gathered over the level's slaves first,
so every part computes the same cuts from the same numbers.  Pure functions here;
the messages are in ``level_block`` and ``slave``."""
from __future__ import annotations

import time

import numpy as np

BALANCE_MODES = ("none", "static", "dynamic")
CALIBRATE_SECONDS = 0.3     # long enough to span a few CFS periods of a throttled host
WINDOW_SECONDS = 0.5        # a rate is measured over at least this much of the loop
WINDOWS_KEPT = 3            # a strip's cuts follow the median of this many windows' rates
DRIFT = 0.10                # repartition when the slowest strip is 10% over the balance
# multigrid's move rebuilds every part's levels on rank 0 (``multigrid.replan``) and
# costs each part a switch of 1.4 to 1.6 s at 4096^2: only a large imbalance pays for
# that, and only one that two windows in a row show (``leans_alike``): one cycle's rates
# on this 2-core VM dipped by 30 to 40% now and then, and a move made on such a dip
# split two equal slaves 62/38 (bench_scaling, 2026-12-22: 40.7 s against 34 to 38 s)
MG_DRIFT = 0.25
LOG_ENTRIES = 256           # balance exchanges a level logs (time, cuts, rates)


def LOG_WIDTH(parts: int) -> int:  # noqa: N802 (a size, as the constants above)
    """Doubles in one log row: t, unix time, sweeps, moved, parts + 1 cuts, parts rates."""
    return 4 + 2 * parts + 1


def weighted_split(weights, shares, pair: bool = False, min_lines: int = 1, step: int = 0) -> list:
    """Split lines 0..n-1 into len(shares) contiguous ranges whose weights are in
    proportion to ``shares`` (each at least ``min_lines`` lines; ``step``: cuts on
    multiples of it only, for multigrid's whole blocks of nodes; ``pair``: a step
    of 2, level 1's 2x2 blocks)."""
    w = np.asarray(weights, dtype=float) + 1e-9          # every line costs a little
    shares = np.asarray(shares, dtype=float)
    parts, n = len(shares), len(w)
    step = step or (2 if pair else 1)
    if parts < 1 or parts * max(min_lines, step) > n + (step - 1):
        raise ValueError(f"cannot split {n} lines into {parts} parts")
    if not np.all(np.isfinite(shares)) or np.any(shares <= 0):
        shares = np.ones(parts)
    cum = np.concatenate([[0.0], np.cumsum(w)])
    targets = cum[-1] * np.cumsum(shares)[:-1] / shares.sum()
    lo_gap = max(min_lines, step)
    cuts = [0]
    for k, target in enumerate(targets, start=1):
        c = int(np.searchsorted(cum, target))
        if c > 0 and target - cum[c - 1] < cum[c] - target:
            c -= 1
        c = step * round(c / step)
        hi = n - (parts - k) * lo_gap
        hi -= hi % step
        c = min(max(c, cuts[-1] + lo_gap), hi)
        cuts.append(c)
    cuts.append(n)
    return [(a, b) for a, b in zip(cuts, cuts[1:])]


def split_shares(rates, solver: str):
    """The speeds a level's first split follows (None: even).  The calibration times
    the strip kernel for 0.3 s: on an even machine its rates differed by up to 15%
    (4096^2, where multigrid's own rates then agreed within 2%), so multigrid's split
    follows it only where a move between cycles would: its slowest part ``MG_DRIFT``
    faster than on the even split."""
    rates = [float(r) for r in rates]
    if solver == "multigrid" and sum(rates) < (1 + MG_DRIFT) * len(rates) * min(rates):
        return None
    return rates


def neighbour_cuts(row_weights, old: list, rates, min_rows: int, step: int = 1) -> list:
    """New strip ranges in proportion to ``rates``, each cut kept inside the two
    strips it separates (``min_rows`` from their far ends), so that every moved row
    comes from an adjacent strip: one exchange with each neighbour moves it.
    ``step``: cuts on its multiples only (multigrid's blocks of nodes)."""
    want = weighted_split(row_weights, rates, min_lines=min_rows, step=step)
    cuts = [0]
    for k in range(1, len(old)):
        lo = max(old[k - 1][0] + min_rows, cuts[-1] + min_rows)
        hi = old[k][1] - min_rows
        lo, hi = -(-lo // step) * step, hi // step * step
        cut = min(max(want[k][0], lo), hi) if lo <= hi else old[k][0]
        cuts.append(int(cut))
    cuts.append(old[-1][1])
    return [(a, b) for a, b in zip(cuts, cuts[1:])]


def damp_reversals(old: list, new: list, last_way: list, step: int = 1) -> list:
    """``new``'s cuts, each one that would go back the way its last move came (its sign
    in ``last_way``: -1, 0 or 1) taken only half-way there.  A host held by a CPU quota
    (a container's ``--cpus``, a cgroup) is as fast as the others while its strip's work
    fits in the quota and slow once it does not, so its rate is two-valued near that
    knee: a window read on the fast side took its cuts from 0.2 of the rows to 0.6 and
    the next one back (test_balance, held to 0.4 of a core).  Halving a reversal
    leaves the first move after a change in speed whole."""
    cuts = [new[0][0]]
    for k in range(1, len(old)):
        a, b = old[k][0], new[k][0]
        way = int(np.sign(b - a))
        if way and way == -last_way[k - 1]:
            b = a + way * max(step, (abs(b - a) // 2) // step * step)
        cuts.append(int(b))
    cuts.append(new[-1][1])
    return [(a, b) for a, b in zip(cuts, cuts[1:])]


def move_ways(old: list, new: list) -> list:
    """Each inner cut's way in a move: -1 (toward row 0), 0 or 1."""
    return [int(np.sign(y[0] - x[0])) for x, y in zip(old[1:], new[1:])]


def predicted_seconds(row_weights, ranges, rates) -> np.ndarray:
    """Each strip's time for one sweep at its rate (cells per second)."""
    cum = np.concatenate([[0.0], np.cumsum(row_weights)])
    work = np.array([cum[b] - cum[a] for a, b in ranges])
    return work / np.maximum(np.asarray(rates, dtype=float), 1e-9)


def worth_moving(row_weights, old, new, rates, drift: float = DRIFT) -> bool:
    """The slowest strip would be more than ``drift`` faster after the move."""
    if new == old:
        return False
    before = predicted_seconds(row_weights, old, rates).max()
    after = predicted_seconds(row_weights, new, rates).max()
    return after < before / (1 + drift)


def leans_alike(old, a, b) -> bool:
    """Would cuts ``a`` and ``b`` both move ``old``'s the same way (each cut up, down
    or kept, alike)?  A multigrid move is asked only when two windows in a row lean
    alike (``LevelBlock.rebalance``)."""
    return move_ways(old, a) == move_ways(old, b)


def strip_estimate(windows) -> np.ndarray:
    """The rates a strip's cuts follow: each part's median over its last windows
    (``WINDOWS_KEPT``), so that one window's outlier moves nothing."""
    return np.median(np.asarray(list(windows)[-WINDOWS_KEPT:], dtype=float), axis=0)


def calibrate(kb, seconds: float = CALIBRATE_SECONDS, n: int = 256) -> float:
    """This host's rate, cells per second, of the strip kernel on an open n x n block,
    measured over ``seconds`` of wall time (a throttled host's pauses count)."""
    m = np.full((n + 2, n + 2), 0.5)
    lev = np.zeros((n + 2, n + 2), dtype=np.int16)
    links = np.full((n + 2, n + 2), 255, dtype=np.uint8)
    links[0, :] = links[-1, :] = links[:, 0] = links[:, -1] = 0
    m[0, :] = m[-1, :] = m[:, 0] = m[:, -1] = 1.0
    kb.half_sweep(m, lev, links, 0, 1.0, 1.0, 1.0, 0, 0)          # loaded already: no compile
    cells, t0 = 0, time.perf_counter()
    while True:
        for parity in (0, 1):
            kb.half_sweep(m, lev, links, parity, 1.0, 1.0, 1.0, 0, 0)
        cells += n * n
        spent = time.perf_counter() - t0
        if spent >= seconds:
            return cells / spent


# This process's cells relaxed and relaxing seconds, over all its levels: a host's
# hold or load slows the process, not one level.  A level's own window of them was
# tried first: a throttled slave's pauses fell in whichever level's sweep or wait was
# running, so its small level (mostly waiting on its neighbour) took most of them,
# its rate fell as its strip shrank, and the cuts ran off to 2% of it on that host,
# while the large level looked unheld in some windows and moved its cuts back
_PROCESS = [0.0, 0.0]


class RateMeter:
    """A part's window onto this process's cells relaxed and relaxing seconds (every
    level's: ``add`` adds to the process's totals, ``take`` gives the rate since the
    part's window opened)."""

    def __init__(self):
        self.cells, self.seconds = _PROCESS
        self.opened = time.perf_counter()

    def add(self, cells: float, seconds: float):
        _PROCESS[0] += cells
        _PROCESS[1] += seconds

    def ready(self) -> bool:
        return time.perf_counter() - self.opened >= WINDOW_SECONDS and _PROCESS[1] > self.seconds

    def take(self) -> float:
        cells, seconds = _PROCESS[0] - self.cells, _PROCESS[1] - self.seconds
        self.__init__()
        return cells / seconds if seconds > 0 else 0.0
