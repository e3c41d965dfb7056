"""A simulated Nomad 200: synchro drive, a 0.23 m cylinder, a ring of 16 sonars.

Pure simulation, no sockets (the UDP server is ``sim_robot.server``). World frame:
metres, x right, y up, theta in radians from the x axis, counter-clockwise; the
world is an occupancy grid whose cells are squares (``harmonic_mpi.maps``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from harmonic_mpi.errors import UserError
from harmonic_mpi.geometry import wrap_angle
from harmonic_mpi.maps import Raycaster, load_map

RADIUS = 0.23                  # Nomad 200 body radius, metres
SONAR_COUNT = 16
SONAR_SPACING = 2 * math.pi / SONAR_COUNT      # 22.5 degrees
BUMPER_MARGIN = 0.02           # metres clear of every wall before a contact ends


@dataclass(frozen=True)
class Limits:
    """Drive limits (Nomad 200: about 0.6 m/s and 60 deg/s)."""
    v_max: float = 0.6         # m/s, translation
    w_max: float = 1.0         # rad/s, steering
    accel: float = 0.5         # m/s^2
    alpha: float = 2.0         # rad/s^2
    brake: float = 2.5         # m/s^2, an emergency stop (the watchdog): 0.2 s from 0.5 m/s
    brake_alpha: float = 8.0   # rad/s^2, the same for steering


@dataclass(frozen=True)
class SonarModel:
    """Polaroid-like sonar ring; ranges are measured from the transducer on the rim."""
    cone: float = math.radians(25.0)
    rays: int = 9              # rays per cone; the reading is their minimum
    min_range: float = 0.15
    max_range: float = 6.5
    noise_rel: float = 0.01    # sigma = noise_rel * range + noise_abs
    noise_abs: float = 0.01


class World(Raycaster):
    """The true world: blocked square cells in metres, the outside counts as blocked.

    Casting, ``blocked_at`` and the padded bottom-up layout are the map's
    (``harmonic_mpi.maps.raycast.Raycaster``); the world adds loading, obstacles and
    the robot disc's overlap test.
    """

    @classmethod
    def load(cls, path, resolution: float | None = None) -> World:
        """Any map file ``harmonic_mpi.maps.load_map`` reads (MapError names the problem)."""
        return cls.from_grid(load_map(path), resolution)

    @property
    def blocked(self) -> np.ndarray:
        """A copy as ``OccupancyGrid.blocked``: [y, x], row 0 at the top."""
        return self.cells[1:-1, 1:-1][::-1].copy()

    def add_box(self, x0: float, y0: float, x1: float, y1: float) -> None:
        """Block every cell that overlaps the world rectangle [x0, x1] x [y0, y1]."""
        (i0, j0), (i1, j1) = self.index(min(x0, x1), min(y0, y1)), self.index(max(x0, x1), max(y0, y1))
        self.cells[max(j0, 1):min(j1, self.height) + 1, max(i0, 1):min(i1, self.width) + 1] = True

    def disc_overlaps(self, x: float, y: float, r: float) -> bool:
        """Whether a disc overlaps a blocked cell; touching is not overlapping."""
        (i0, j0), (i1, j1) = self.index(x - r, y - r), self.index(x + r, y + r)
        sub = self.cells[j0:j1 + 1, i0:i1 + 1]
        if not sub.any():
            return False
        jj, ii = np.nonzero(sub)
        res = self.resolution
        left = self.origin[0] + (ii + i0 - 1) * res
        bottom = self.origin[1] + (jj + j0 - 1) * res
        dx = np.maximum(np.maximum(left - x, x - left - res), 0.0)
        dy = np.maximum(np.maximum(bottom - y, y - bottom - res), 0.0)
        return bool((dx * dx + dy * dy < r * r).any())


class Robot:
    """The robot on a :class:`World`; ``command`` then ``step`` at a fixed dt.

    Odometry integrates the translation actually taken and the rotation; with
    ``odom_drift`` = sigma > 0 each step's distance gets a relative error of
    sigma and its heading an error of sigma rad per metre travelled (seeded), so
    the odometry pose wanders off the true one. With 0 (default) they are equal.
    """

    def __init__(self, world: World, pose=(0.0, 0.0, 0.0), *, limits: Limits = Limits(),
                 radius: float = RADIUS, sonar: SonarModel = SonarModel(), seed: int = 0,
                 odom_drift: float = 0.0):
        x, y, theta = (float(p) for p in pose)
        if not all(map(math.isfinite, (x, y, theta))):
            raise UserError(f"start pose {pose}: must be finite numbers")
        if world.disc_overlaps(x, y, radius):
            raise UserError(f"start pose ({x:g}, {y:g}): the {radius:g} m robot disc overlaps "
                            "a blocked cell or the map edge")
        if not (math.isfinite(odom_drift) and odom_drift >= 0):
            raise UserError(f"odometry drift {odom_drift!r}: must be a non-negative number")
        self.world, self.limits, self.radius, self.sonar_model = world, limits, radius, sonar
        self.x, self.y, self.theta = x, y, wrap_angle(theta)
        self.odom = [x, y, self.theta]
        self.v = self.w = 0.0                  # actual speeds
        self.v_cmd = self.w_cmd = 0.0
        self.braking = False                   # an emergency stop until the next command
        self.t = 0.0
        self.bumper = False
        self.collisions = 0
        self.odom_drift = odom_drift
        self._rng = np.random.default_rng(seed)
        self._odom_rng = np.random.default_rng([seed, 1])   # own stream: sonar noise unchanged
        k = sonar.rays
        self._ray_offsets = np.linspace(-sonar.cone / 2, sonar.cone / 2, k) if k > 1 else np.zeros(1)

    @property
    def pose(self) -> tuple[float, float, float]:
        return self.x, self.y, self.theta

    def command(self, v: float, w: float) -> tuple[float, float]:
        """Set the commanded speeds, clipped to the limits; ValueError if not finite."""
        v, w = float(v), float(w)
        if not (math.isfinite(v) and math.isfinite(w)):
            raise ValueError("speeds must be finite numbers")
        lim = self.limits
        self.v_cmd = min(max(v, -lim.v_max), lim.v_max)
        self.w_cmd = min(max(w, -lim.w_max), lim.w_max)
        self.braking = False
        return self.v_cmd, self.w_cmd

    def emergency_stop(self) -> None:
        """Brake to rest at the emergency limits (``Limits.brake``), not the
        acceleration limits, until the next command."""
        self.v_cmd = self.w_cmd = 0.0
        self.braking = True

    def step(self, dt: float = 0.02) -> None:
        """Advance dt seconds: speeds toward the commands at the acceleration limits
        (the braking limits in an emergency stop),
        rotate (a cylinder's footprint does not change), then translate unless the
        disc would overlap a blocked cell anywhere along the step."""
        lim = self.limits
        a, alpha = (lim.brake, lim.brake_alpha) if self.braking else (lim.accel, lim.alpha)
        self.v += min(max(self.v_cmd - self.v, -a * dt), a * dt)
        self.w += min(max(self.w_cmd - self.w, -alpha * dt), alpha * dt)
        dth = self.w * dt
        mid = self.theta + dth / 2             # midpoint rule along the arc
        ds = self.v * dt
        nx, ny = self.x + ds * math.cos(mid), self.y + ds * math.sin(mid)
        blocked = ds != 0 and self._path_overlaps(nx, ny, abs(ds))
        if blocked:
            ds, self.v = 0.0, 0.0               # the step is not taken: the robot stops here
        else:
            self.x, self.y = nx, ny
        self.theta = wrap_angle(self.theta + dth)
        self._odometry(ds, dth)
        # One contact episode lasts until the robot is clear of every wall by a margin
        # (plus one full-speed step, the gap a refused step can leave).
        if blocked:
            self.collisions += not self.bumper
            self.bumper = True
        elif self.bumper:
            self.bumper = self.world.disc_overlaps(self.x, self.y,
                                                   self.radius + BUMPER_MARGIN + lim.v_max * dt)
        self.t += dt

    def _path_overlaps(self, nx: float, ny: float, length: float) -> bool:
        # Sub-steps of at most a quarter cell so that no step jumps over a thin wall.
        n = max(1, int(math.ceil(length / (self.world.resolution / 4))))
        for k in range(1, n + 1):
            f = k / n
            if self.world.disc_overlaps(self.x + f * (nx - self.x), self.y + f * (ny - self.y),
                                        self.radius):
                return True
        return False

    def _odometry(self, ds: float, dth: float) -> None:
        if self.odom_drift and ds:
            e = self._odom_rng.normal(0.0, self.odom_drift, 2)
            ds, dth = ds * (1 + e[0]), dth + e[1] * abs(ds)
        ox, oy, oth = self.odom
        mid = oth + dth / 2
        self.odom = [ox + ds * math.cos(mid), oy + ds * math.sin(mid), wrap_angle(oth + dth)]

    def sonar_angles(self) -> np.ndarray:
        """World bearing of each sonar: sonar 0 looks ahead, the index grows counter-clockwise."""
        return self.theta + np.arange(SONAR_COUNT) * SONAR_SPACING

    def sonar(self, noise: bool = True) -> np.ndarray:
        """The 16 ranges in metres from the rim, clipped to [min_range, max_range].

        A reading is the nearest blocked cell over the cone's rays, plus Gaussian
        noise; nothing within max_range reads exactly max_range.
        """
        m = self.sonar_model
        bearing = self.sonar_angles()
        sx = self.x + self.radius * np.cos(bearing)
        sy = self.y + self.radius * np.sin(bearing)
        rays = (bearing[:, None] + self._ray_offsets[None, :]).ravel()
        d = self.world.cast(np.repeat(sx, len(self._ray_offsets)), np.repeat(sy, len(self._ray_offsets)),
                            rays, m.max_range).reshape(SONAR_COUNT, -1).min(axis=1)
        seen = np.isfinite(d)
        if noise:
            sigma = m.noise_rel * np.where(seen, d, 0.0) + m.noise_abs
            d = np.where(seen, d + self._rng.normal(0.0, 1.0, SONAR_COUNT) * sigma, d)
        return np.where(seen, np.clip(d, m.min_range, m.max_range), m.max_range)
