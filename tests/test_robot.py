"""The simulated Nomad 200 in-process: drive limits, collisions, sonar."""
import math

import numpy as np
import pytest

from harmonic_mpi.errors import UserError
from sim_robot.robot import RADIUS, Limits, Robot, World

RES = 0.1


def open_world(width_m=10.0, height_m=20.0, wall_x=None) -> World:
    """A walled box of free cells at 0.1 m; optionally a full-height wall column at wall_x."""
    w, h = int(round(width_m / RES)), int(round(height_m / RES))
    b = np.zeros((h, w), dtype=bool)
    b[0, :] = b[-1, :] = b[:, 0] = b[:, -1] = True
    if wall_x is not None:
        b[:, int(round(wall_x / RES))] = True
    return World(b, RES)


def clearance(world: World, x: float, y: float) -> float:
    """Distance from (x, y) to the nearest blocked square, brute force over all cells."""
    b = world.blocked
    ys, xs = np.nonzero(b)
    left = world.origin[0] + xs * RES
    bottom = world.origin[1] + (b.shape[0] - 1 - ys) * RES
    dx = np.maximum(np.maximum(left - x, x - left - RES), 0)
    dy = np.maximum(np.maximum(bottom - y, y - bottom - RES), 0)
    return float(np.sqrt(dx * dx + dy * dy).min())


def run(robot: Robot, seconds: float, dt=0.02, each=None):
    for _ in range(int(round(seconds / dt))):
        robot.step(dt)
        if each:
            each(robot)


def test_commands_are_clipped_and_must_be_finite():
    r = Robot(open_world(), (3, 10, 0))
    assert r.command(5.0, -9.0) == (0.6, -1.0)
    assert r.command(-0.2, 0.3) == (-0.2, 0.3)
    for bad in (math.nan, math.inf):
        with pytest.raises(ValueError):
            r.command(bad, 0.0)


def test_speeds_approach_commands_at_the_acceleration_limits():
    lim = Limits()
    r = Robot(open_world(), (3, 10, 0))
    r.command(0.6, 1.0)
    run(r, 0.2)
    assert r.v == pytest.approx(lim.accel * 0.2)
    assert r.w == pytest.approx(lim.alpha * 0.2)
    run(r, 1.2)                               # past 0.6 / 0.5 s and 1.0 / 2.0 s
    assert (r.v, r.w) == (pytest.approx(0.6), pytest.approx(1.0))
    r.command(0.0, 0.0)
    run(r, 0.4)
    assert r.v == pytest.approx(0.6 - lim.accel * 0.4)
    assert r.w == pytest.approx(1.0 - 0.8)
    run(r, 1.0)
    assert (r.v, r.w) == (0.0, 0.0)


def test_an_emergency_stop_brakes_at_the_braking_limits_until_the_next_command():
    lim = Limits()
    r = Robot(open_world(), (3, 10, 0))
    r.command(0.6, 1.0)
    run(r, 2.0)
    r.emergency_stop()
    run(r, 0.1)
    assert r.v == pytest.approx(0.6 - lim.brake * 0.1)
    assert r.w == pytest.approx(max(1.0 - lim.brake_alpha * 0.1, 0.0))
    run(r, 0.2)                               # 0.6 / 2.5 = 0.24 s: at rest
    assert (r.v, r.w) == (0.0, 0.0)
    r.command(0.5, 0.0)                       # a command ends it: the acceleration limits again
    run(r, 0.2)
    assert r.v == pytest.approx(lim.accel * 0.2)
    r.emergency_stop()
    r.command(0.0, 0.0)
    run(r, 0.1)
    assert r.v == pytest.approx(lim.accel * 0.2 - lim.accel * 0.1)


def test_straight_drive_covers_the_expected_distance():
    r = Robot(open_world(), (2, 3, math.pi / 2))
    r.command(0.5, 0)
    run(r, 4.0)
    # 1 s ramp to 0.5 m/s (0.25 m) then 3 s at 0.5 m/s; the discrete ramp adds < 1 cm
    assert r.y - 3 == pytest.approx(1.75, abs=0.01)
    assert r.x == pytest.approx(2, abs=1e-9)
    assert r.odom == pytest.approx(list(r.pose))      # no drift by default


def test_turning_counter_clockwise_and_on_an_arc():
    r = Robot(open_world(), (5, 10, 0))
    r.command(0, 0.5)
    run(r, 2.0)
    assert r.theta == pytest.approx(0.0625 + 1.75 * 0.5, abs=0.01)   # ramp 0.25 s, then 0.5 rad/s
    assert (r.x, r.y) == (5, 10)                                     # turns on the spot
    r = Robot(open_world(), (5, 10, 0))
    r.command(0.3, 0.6)
    run(r, 1.0)                               # both at full command from here on
    cx, cy = r.x - 0.5 * math.sin(r.theta), r.y + 0.5 * math.cos(r.theta)   # radius v/w
    radii = []
    run(r, 4.0, each=lambda rb: radii.append(math.hypot(rb.x - cx, rb.y - cy)))
    assert r.y > 10                          # left turn
    assert np.allclose(radii, 0.5, atol=2e-3)


def test_wall_stops_the_robot_with_one_collision_and_no_overlap():
    world = open_world(wall_x=5.0)           # wall column covers x in [5.0, 5.1]
    r = Robot(world, (3, 10, 0))
    r.command(0.6, 0)

    def never_overlaps(rb):
        assert clearance(world, rb.x, rb.y) >= RADIUS - 1e-9

    run(r, 6.0, each=never_overlaps)
    assert r.bumper and r.v == 0.0
    assert r.collisions == 1                 # pushing on for seconds is one contact
    assert 5.0 - RADIUS - r.x == pytest.approx(0.0, abs=0.6 * 0.02 + 1e-9)
    r.command(-0.3, 0)
    run(r, 1.0, each=never_overlaps)
    assert not r.bumper and r.collisions == 1
    r.command(0.6, 0)
    run(r, 3.0, each=never_overlaps)
    assert r.bumper and r.collisions == 2    # a new contact


def test_a_long_step_does_not_jump_through_a_thin_wall():
    world = open_world(wall_x=5.0)
    r = Robot(world, (4.6, 10, 0))
    r.v = r.v_cmd = 0.6
    r.step(1.0)                              # 0.6 m would land beyond the wall
    assert r.x == 4.6 and r.bumper and r.collisions == 1


def test_start_pose_overlapping_a_wall_is_refused():
    with pytest.raises(UserError, match="overlaps"):
        Robot(open_world(wall_x=5.0), (4.9, 10, 0))
    with pytest.raises(UserError, match="overlaps"):
        Robot(open_world(), (0.2, 10, 0))    # the border wall


def test_front_sonar_reads_a_wall_and_side_sonars_see_open_space():
    r = Robot(open_world(wall_x=5.0), (3, 10, 0), seed=1)
    exact = r.sonar(noise=False)
    assert exact[0] == pytest.approx(5.0 - 3 - RADIUS, abs=0.01)     # from the rim
    assert exact[8] == pytest.approx(3 - 0.1 - RADIUS, abs=0.01)     # border wall behind
    assert exact[4] == exact[12] == 6.5      # 10 m to the side walls: beyond range
    readings = np.array([r.sonar() for _ in range(200)])
    sigma = 0.01 * 1.77 + 0.01
    assert abs(readings[:, 0].mean() - 1.77) < 0.02
    assert 0.3 * sigma < readings[:, 0].std() < 3 * sigma
    assert (readings[:, 4] == 6.5).all()
    assert ((readings >= 0.15) & (readings <= 6.5)).all()


def test_sonar_noise_is_seeded():
    a = Robot(open_world(wall_x=5.0), (3, 10, 0), seed=7).sonar()
    b = Robot(open_world(wall_x=5.0), (3, 10, 0), seed=7).sonar()
    c = Robot(open_world(wall_x=5.0), (3, 10, 0), seed=8).sonar()
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_sonar_cone_sees_an_obstacle_off_the_axis_and_clips_close_ones():
    world = open_world()
    r = Robot(world, (3, 10, 0))
    assert r.sonar(noise=False)[4] == 6.5
    # seen from sonar 4's transducer (3, 10.23), 7 to 15 deg right of its axis (90 deg)
    world.add_box(3.1, 11.0, 3.2, 11.1)
    left = r.sonar(noise=False)
    assert left[4] == pytest.approx(math.hypot(0.1, 11.0 - 10 - RADIUS), abs=0.03)
    world.add_box(3.0, 9.6, 3.1, 9.7)        # 0.07 m from the right rim: below min range
    assert r.sonar(noise=False)[12] == 0.15


def test_obstacle_added_to_the_world_is_seen_and_blocks():
    world = open_world()
    r = Robot(world, (4, 10, 0))
    assert r.sonar(noise=False)[0] == pytest.approx(10 - 0.1 - 4 - RADIUS, abs=0.01)
    world.add_box(5.0, 9.8, 5.2, 10.2)
    assert r.sonar(noise=False)[0] == pytest.approx(5.0 - 4 - RADIUS, abs=0.01)
    r.command(0.6, 0)
    run(r, 4.0)
    assert r.bumper and r.collisions == 1 and r.x == pytest.approx(5.0 - RADIUS, abs=0.013)


def test_odometry_drift_wanders_but_true_pose_does_not():
    a = Robot(open_world(), (2, 3, math.pi / 2), odom_drift=0.05, seed=3)
    b = Robot(open_world(), (2, 3, math.pi / 2))
    for r in (a, b):
        r.command(0.5, 0)
        run(r, 4.0)
    assert a.pose == b.pose
    err = math.hypot(a.odom[0] - a.x, a.odom[1] - a.y)
    assert 0 < err < 0.2


def test_office_map_with_a_resolution_override():
    from tests.conftest import OFFICE
    world = World.load(OFFICE, resolution=0.1)
    assert (world.width, world.height, world.resolution) == (96, 64, 0.1)
    r = Robot(world, (0.5, 3.2, 0))          # the corridor is y in [2.8, 3.6]
    s = r.sonar(noise=False)
    assert s[4] == pytest.approx(3.6 - 3.2 - RADIUS, abs=0.01)
    assert s[12] == pytest.approx(3.2 - 2.8 - RADIUS, abs=0.01)
    with pytest.raises(ValueError, match="resolution"):
        World.load(OFFICE, resolution=-1)


def test_wrap_angle_is_exact_in_range_and_equal_modulo_a_turn():
    from harmonic_mpi.geometry import wrap_angle
    for a in (0.0, 0.3, -2.5, math.pi, -math.pi, 1e-300):
        assert wrap_angle(a) == a                        # already in range: unchanged
    for a in (3 * math.pi / 2, -7.0, 100.0, 2 * math.pi, -1e6):
        w = wrap_angle(a)
        assert -math.pi <= w <= math.pi and w != a
        assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
        assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)
