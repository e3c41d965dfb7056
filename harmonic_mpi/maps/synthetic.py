"""Generated test and benchmark maps (True = blocked): the shapes that stress a solver.

``rooms``: square rooms behind one-cell walls, each wall with one door, a share of
the doors shut, and scattered blocked cells; the field spans thousands in log V.
``narrow_rooms``: rooms of varied sides with many narrow doors.
``serpentine``: a one-cell corridor winding back and forth, the longest path a grid
of its size can hold; V falls by e^-1.57 a cell, far below float64's range.
"""
from __future__ import annotations

import numpy as np


def rooms(n: int, room=64, door=6, open_share: float = 0.8,
          scatter: float = 0.002, seed: int = 0) -> np.ndarray:
    """An n x n map of ``room``-cell rooms with ``door``-cell doors, ``open_share`` of
    them open, and ``scatter`` of the cells blocked at random.  ``room`` and ``door``
    may each be a range (lo, hi): each room's side, and each door's width, drawn in it
    (``narrow_rooms``).  Whole numbers give the same map as they always have."""
    rng = np.random.default_rng(seed)
    blocked = rng.random((n, n)) < scatter
    if isinstance(room, tuple):
        sides = rng.integers(room[0], room[1] + 1, size=n // room[0] + 1)
        walls = np.cumsum(sides + 1) - 1
        walls = walls[walls < n]
    else:
        walls = np.arange(room, n, room)
    blocked[walls, :] = True
    blocked[:, walls] = True
    starts = np.concatenate(([0], walls + 1))
    ends = np.concatenate((walls, [n]))

    def width():
        return int(rng.integers(door[0], door[1] + 1)) if isinstance(door, tuple) else door

    for vertical in (False, True):       # one door per room side in each wall
        for w in walls:
            for a, b in zip(starts, ends):
                d_w = width()
                if b - a <= d_w or rng.random() >= open_share:
                    continue
                d = int(rng.integers(a, b - d_w))
                if vertical:
                    blocked[d:d + d_w, w] = False
                else:
                    blocked[w, d:d + d_w] = False
    return blocked


def narrow_rooms(n: int, seed: int = 0) -> np.ndarray:
    """Rooms of 48 to 80 cells with 5- to 7-cell doors, every one open: many narrow
    doors, the maps on which a cycle's rate is worst (issue 21's)."""
    return rooms(n, room=(48, 80), door=(5, 7), open_share=1.0, seed=seed)


def serpentine(height: int, width: int, pitch: int = 2) -> np.ndarray:
    """A one-cell corridor on every ``pitch``-th row, joined at alternate ends."""
    if pitch < 2:
        raise ValueError("a serpentine needs a pitch of at least 2")
    blocked = np.ones((height, width), dtype=bool)
    rows = list(range(0, height, pitch))
    for k, r in enumerate(rows):
        blocked[r, :] = False
        if k + 1 < len(rows):
            col = width - 1 if k % 2 == 0 else 0
            blocked[r:rows[k + 1] + 1, col] = False
    return blocked


def serpentine_ends(height: int, width: int, pitch: int = 2) -> tuple[tuple[int, int], tuple[int, int]]:
    """(x, y) of the two ends of ``serpentine(height, width, pitch)``'s corridor."""
    rows = list(range(0, height, pitch))
    k = len(rows) - 1
    joined = width - 1 if (k - 1) % 2 == 0 else 0      # where the last row meets the one before
    return (0, 0), ((0 if joined else width - 1) if k else width - 1, rows[-1])
