"""Which sonar readings the a-priori map does not explain: those are the obstacles
the map database (``MapDB``) should learn.  Pure: a map in, ranges out; the
controller keeps no sonar state of its own for it."""
from __future__ import annotations

import math

import numpy as np

BEARINGS = [math.radians(22.5 * i) for i in range(16)]
MOUNT_RADIUS = 0.23         # the sonar ring's radius (sim-robot: ranges from the rim)
CONE_OFFSETS = np.linspace(-math.radians(12.5), math.radians(12.5), 9)   # a sonar's cone
EXPLAINED_M, EXPLAINED_REL = 0.1, 0.03   # a reading this close to the a-priori one is the map's
OVERLAP_SHIFT = math.radians(11.25)     # half-way to a neighbour's axis
ECHO_MAX_M = 2.5            # farther echoes are not integrated: a cone is too wide there
FRONT = (15, 0, 1)
SIDE_AXIS = math.radians(22.5)    # the axis of sonars 1 and 15
PATH_MARGIN = 0.05                # m beyond the radius that still counts as ahead


def front_range(sonar) -> float:
    """The least range of the front three sonars, leaving out a side sonar's echo
    that lies beside the robot's swept path (its axis point farther than the radius
    plus a margin from the heading line): passing a wall or a crate at a few cm must
    not read as a collision ahead."""
    out = sonar[0]
    for i in (FRONT[0], FRONT[2]):
        lateral = (sonar[i] + MOUNT_RADIUS) * math.sin(SIDE_AXIS)
        if lateral <= MOUNT_RADIUS + PATH_MARGIN:
            out = min(out, sonar[i])
    return out


class SonarFilter:
    """The readings of a ring of ``BEARINGS`` sonars that the map ``grid`` (an
    OccupancyGrid) explains, cast up to ``max_range`` metres."""

    def __init__(self, grid, max_range: float):
        from harmonic_mpi.maps import Raycaster
        self.rays, self.max_range = Raycaster.from_grid(grid), max_range

    def unexplained(self, pose, sonar) -> tuple[list, list, list, list]:
        """(ranges, bearings, echoes, clear): the readings the map does not explain, the
        others NaN (MapDB learns no echo from them); each one's bearing; whether each is
        an echo to learn; the explained readings, the others NaN (MapDB clears along
        them: without that, a misplaced echo in a hallway is never taken back).
        A wide cone echoes off walls at its edge, and MapDB puts an echo on the cone's
        axis: in a corridor that would be a phantom obstacle straight ahead.  Expected
        ranges are cast on the a-priori map over the same 25-degree cone."""
        x, y, th = pose
        bearing = th + np.asarray(BEARINGS)
        sx, sy = x + MOUNT_RADIUS * np.cos(bearing), y + MOUNT_RADIUS * np.sin(bearing)
        k = len(CONE_OFFSETS)
        rays = (bearing[:, None] + CONE_OFFSETS[None, :]).ravel()
        expected = self.rays.cast(np.repeat(sx, k), np.repeat(sy, k), rays,
                                  self.max_range).reshape(len(BEARINGS), k).min(axis=1)
        ranges, bearings, clear, n = [], [], [], len(sonar)
        for i, (r, e) in enumerate(zip(sonar, expected)):
            explained = math.isfinite(e) and r >= e - (EXPLAINED_M + EXPLAINED_REL * e)
            b = BEARINGS[i]
            if not explained:
                # an echo that a neighbour hears at the same range lies in the two cones'
                # overlap: put it there, not on the axis
                near = [abs(sonar[j] - r) < 0.05 + 0.03 * r for j in ((i - 1) % n, (i + 1) % n)]
                if near[0] != near[1]:
                    b += OVERLAP_SHIFT * (-1 if near[0] else 1)
            ranges.append(math.nan if explained or r > ECHO_MAX_M else r)
            # up to where the explained band starts: nearer than that nothing echoed
            clear.append(r - (EXPLAINED_M + EXPLAINED_REL * e) if explained else math.nan)
            bearings.append(b)
        echoes = [math.isfinite(r) and r < self.max_range - 1e-6 for r in ranges]
        return ranges, bearings, echoes, clear
