"""Paths: descent from every connected cell on every shared map, path validity,
smooth paths collision-free, unreachable goals answered promptly."""
import math

import numpy as np
import pytest

from harmonic_mpi.maps import inflate, load_map
from harmonic_mpi.paths import _segment_free, plan, stuck_cells
from harmonic_mpi.problem import Problem
from harmonic_mpi.solvers import solve
from conftest import NO_REAL_MAPS, OFFICE, largest_component_cell, real_maps


def assert_valid_path(problem, path):
    """Free cells, each step a legal 8-neighbour move with no corner cutting."""
    b = problem.blocked
    for (x0, y0), (x1, y1) in zip(path, path[1:]):
        dx, dy = x1 - x0, y1 - y0
        assert max(abs(dx), abs(dy)) == 1, (x0, y0, x1, y1)
        assert not b[y1, x1]
        if dx and dy:
            assert not b[y0, x1] and not b[y1, x0], "corner cut"
    assert problem.goal[path[-1][1], path[-1][0]]


def assert_smooth_path_free(problem, pts):
    for a, c in zip(pts, pts[1:]):
        assert _segment_free(problem.blocked, a, c, step=0.05)
    gx, gy = pts[-1]
    assert problem.goal[int(round(gy)), int(round(gx))]


@pytest.mark.slow
@pytest.mark.parametrize("path", real_maps() or [pytest.param(None, marks=pytest.mark.skip(NO_REAL_MAPS))],
                         ids=lambda p: p.stem if p else "none")
def test_descent_reaches_goal_from_every_cell(path):
    b = load_map(path).blocked
    goal = largest_component_cell(b, 7)
    p = Problem.build(b, [goal])
    r = solve(p)
    assert r.converged and r.residual < 1e-6
    # no relaxing cell without a strictly better legal step: descent from every cell
    # connected to the goal climbs strictly and can only end at the goal
    assert not stuck_cells(p, r.log_v).any()
    rng = np.random.default_rng(0)
    ys, xs = np.nonzero(p.reach)
    for k in rng.choice(len(xs), size=min(8, len(xs)), replace=False):
        pl = plan(p, r.log_v, (xs[k], ys[k]))
        assert pl.arrived
        assert pl.path[0] == [xs[k], ys[k]]
        assert_valid_path(p, pl.path)
        assert_smooth_path_free(p, pl.smooth_path)
        assert pl.length >= math.hypot(xs[k] - goal[0], ys[k] - goal[1]) - 1e-9


def test_length_counts_straight_and_diagonal_steps():
    b = np.zeros((5, 5), dtype=bool)
    p = Problem.build(b, [(4, 4)])
    pl = plan(p, solve(p).log_v, (0, 0))
    assert pl.path == [[i, i] for i in range(5)]
    assert pl.length == pytest.approx(4 * math.sqrt(2))


def test_padding_keeps_smooth_path_clear():
    g = inflate(load_map(OFFICE), 1.5)
    p = Problem.build(g.blocked, [(88, 58)])
    r = solve(p)
    pl = plan(p, r.log_v, (4, 5))
    assert pl.arrived
    assert_valid_path(p, pl.path)
    assert_smooth_path_free(p, pl.smooth_path)


def test_unreachable_is_reported_without_a_path():
    """(How fast: ``scripts/bench_solvers.py``, section ``startup``.)"""
    b = np.zeros((200, 200), dtype=bool)
    b[:, 100] = True                                   # a wall splits the map
    p = Problem.build(b, [(150, 100)])
    assert not p.reachable(10, 10)
    pl = plan(p, np.full(b.shape, -np.inf), (10, 10))
    assert not pl.arrived and pl.path == [] and pl.smooth_path == [] and pl.length == 0.0


def test_harmonic_path_near_optimal_on_open_room():
    b = np.zeros((40, 40), dtype=bool)
    p = Problem.build(b, [(35, 20)])
    pl = plan(p, solve(p).log_v, (4, 20))
    assert pl.length == pytest.approx(31.0)            # straight along the row
    assert abs(pl.smooth_length - 31.0) < 0.5
