"""The anytime planner on a sliding window: a robot that follows the local field's
descent step by step reaches a goal far outside its first window."""
import numpy as np
import pytest

from harmonic_mpi.kernels.layout import DI, DJ
from harmonic_mpi.maps import load_map
from harmonic_mpi.descent import best_step
from harmonic_mpi.windowed import WindowedPlanner
from conftest import OFFICE


@pytest.fixture(scope="module")
def office():
    return load_map(OFFICE).blocked


def converge(wp, limit=20000) -> int:
    """Step until the finest local level converges (at most ``limit`` steps); the steps."""
    for n in range(limit):
        if wp.converged:
            return n
        wp.step()
    raise AssertionError(f"not converged after {limit} steps")


def drive(wp, limit=400):
    """Converge, step down the finest local field, repeat; the cells visited."""
    visited = [wp.robot]
    for _ in range(limit):
        if wp.at_goal():
            return visited
        converge(wp)
        level, v = wp.vector()
        assert v is not None, wp.robot
        lev = wp.planner.levels[0]
        lx, ly = wp.window.to_local(*wp.robot)
        k = best_step(lev.log_v(), lev.problem.moves_p[ly + 1, lx + 1], ly, lx)
        assert k >= 0, ("descent stalled", wp.robot)
        # the vector that steers points the way the descent steps
        step = np.array([DJ[k], DI[k]], dtype=float)
        assert np.dot(v, step / np.linalg.norm(step)) > 0, (wp.robot, v, step)
        wp.set_robot(wp.robot[0] + DJ[k], wp.robot[1] + DI[k])
        assert not wp.blocked[wp.robot[1], wp.robot[0]]
        visited.append(wp.robot)
    raise AssertionError(f"not at the goal after {limit} steps: {wp.robot}")


@pytest.mark.parametrize("solver", ["direct", "rbgs"])
def test_robot_reaches_a_far_goal_through_sliding_windows(office, solver):
    start, goal = (5, 31), (88, 58)
    wp = WindowedPlanner(office, goal, start, window=32, levels=2, solver=solver)
    assert not wp.goal_inside and wp.goals                    # projected onto the border
    (x0, y0), (w, h) = wp.window.origin, wp.window.extent
    assert all(x in (x0, x0 + w - 1) or y in (y0, y0 + h - 1) for x, y in wp.goals)
    visited = drive(wp)
    assert visited[-1] == goal and wp.slides >= 2
    assert len(visited) < 200                                 # no wandering: ~110 cells


def test_slide_carries_the_field_as_a_warm_start(office):
    """With the goal inside both windows, the finest level starts from the old field
    where the windows overlap, and Gauss-Seidel needs fewer sweeps than cold."""
    goal = (44, 31)                                           # inside both windows
    warm = WindowedPlanner(office, goal, (20, 31), window=48, levels=1, solver="rbgs")
    assert warm.goal_inside
    converge(warm)
    assert warm.set_robot(40, 31)                             # leaves the central region
    sweeps_warm = converge(warm)
    cold = WindowedPlanner(office, goal, (40, 31), window=48, levels=1, solver="rbgs")
    assert cold.window.origin == warm.window.origin
    sweeps_cold = converge(cold)
    assert sweeps_warm < sweeps_cold
    a, b = warm.planner.levels[0].log_v(), cold.planner.levels[0].log_v()
    both = np.isfinite(a) & np.isfinite(b)
    assert np.abs(a[both] - b[both]).max() < 1e-3


def test_map_update_and_no_route(office):
    wp = WindowedPlanner(office, (88, 58), (5, 31), window=32, levels=2, solver="direct")
    wp.step(2)
    b = office.copy()
    b[29:33, 14:17] = True                                    # a box in the hallway...
    wp.update_map(blocked=b)
    assert wp.planner.control == 1 and not wp.converged
    sealed = office.copy()
    sealed[:, 24:27] = True                                   # ...and a wall across the map
    with pytest.raises(ValueError, match="no route"):
        wp.update_map(blocked=sealed)
