"""The sliding local window: it re-centres when the robot leaves the central region
and carries the overlapping field over as a warm start."""
import numpy as np
import pytest

from harmonic_mpi.estimate import corridor
from harmonic_mpi.maps import load_map
from harmonic_mpi.paths import stuck_cells
from harmonic_mpi.problem import Problem
from harmonic_mpi.solvers import solve
from harmonic_mpi.window import SlidingWindow
from conftest import OFFICE


def test_slides_only_outside_the_central_region():
    win = SlidingWindow((64, 96), 32, margin=0.25)
    win.origin = win.centred_on(40, 30)
    assert win.origin == (24, 14) and win.contains(40, 30)
    assert not win.needs_slide(40, 30) and not win.needs_slide(47, 37)
    assert win.needs_slide(49, 30) and win.needs_slide(40, 21)
    # at the map's edge the window cannot move further: no slide is asked for
    win.origin = win.centred_on(0, 0)
    assert win.origin == (0, 0) and not win.needs_slide(1, 1)


def test_window_clipped_to_a_small_map_and_bad_sizes():
    win = SlidingWindow((20, 10), 32)
    assert win.extent == (10, 20) and win.centred_on(5, 5) == (0, 0)
    with pytest.raises(ValueError, match="at least 3"):
        SlidingWindow((20, 10), 2)
    with pytest.raises(ValueError, match="margin"):
        SlidingWindow((20, 10), 8, margin=0.5)


def test_overlap_is_carried_exactly():
    win = SlidingWindow((64, 96), 32)
    win.origin = (10, 10)
    old = np.arange(32 * 32, dtype=float).reshape(32, 32)
    fill = np.full((32, 32), -7.0)
    warm, carried = win.slide(40, 30, old, fill)          # moves by (+14, +4)
    dx, dy = win.origin[0] - 10, win.origin[1] - 10
    assert (dx, dy) == (14, 4)
    assert np.array_equal(warm[:32 - dy, :32 - dx], old[dy:, dx:])
    assert (warm[~carried] == -7.0).all() and carried.sum() == (32 - dx) * (32 - dy)
    far = win.slide(95, 63, warm, fill)[1]                # no overlap left
    assert not far.any()


def test_warm_start_after_a_slide_converges_in_fewer_sweeps():
    blocked = load_map(OFFICE).blocked
    goal = (50, 31)                                       # in the hallway, in both windows
    win = SlidingWindow(blocked.shape, 48)
    win.origin = win.centred_on(30, 31)

    def problem():
        gx, gy = win.to_local(*goal)
        return Problem.build(win.view(blocked), [(gx, gy)])

    first = solve(problem(), "rbgs", estimate="flat", tol=1e-8)
    warm, carried = win.slide(40, 31, first.log_v, corridor(p := problem()))
    assert carried.any() and not carried.all()
    cold = solve(p, "rbgs", estimate="flat", tol=1e-8)
    hot = solve(p, "rbgs", estimate=warm, tol=1e-8)
    assert hot.converged and cold.converged and hot.sweeps < cold.sweeps
    fin = np.isfinite(cold.log_v)
    assert np.abs(hot.log_v[fin] - cold.log_v[fin]).max() < 1e-4
    assert not stuck_cells(p, hot.log_v).any()
