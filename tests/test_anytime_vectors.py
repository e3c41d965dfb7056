"""The anytime planner's vectors: a level's 5x5-patch vector equals the vector of its
whole field, and the focus patch around the robot steers like the finest level until
that one converges."""
import numpy as np
import pytest

from harmonic_mpi.anytime import AnytimePlanner, angle
from harmonic_mpi.maps import load_map
from conftest import OFFICE
from test_anytime import GOAL, START, cells_to_check, field_vector


@pytest.fixture(scope="module")
def office():
    return load_map(OFFICE).blocked


# -- the 5x5-patch vector ---------------------------------------------------------

def whole_field_vector(lev, x, y):
    """The vector from the whole log V field with the paths helpers."""
    return field_vector(lev.problem, lev.factor, lev.log_v(), x, y)


@pytest.mark.parametrize("case", ["office", "open-border"])
def test_patch_vector_equals_the_whole_field_vector(office, case):
    if case == "office":
        b, goal, start = office, GOAL, START
    else:                                                  # free cells on the map border
        rng = np.random.default_rng(3)
        b = rng.random((30, 41)) < 0.25
        b[14:17, 18:23] = False
        goal, start = (20, 15), (0, 0)
        b[0, 0] = False
    rng = np.random.default_rng(0)
    cells = cells_to_check(b, rng)
    for solver, steps in (("direct", 3), ("rbgs", 5)):     # converged, and a few sweeps in
        ap = AnytimePlanner(b, goal, start, levels=2, solver=solver)
        ap.step(steps)
        seen = 0
        for lev in ap.levels:
            for x, y in cells:
                want, got = whole_field_vector(lev, x, y), lev.vector(x, y)
                if want is None:
                    assert got is None, (solver, lev.factor, x, y)
                    continue
                seen += 1
                assert got is not None and np.allclose(got, want, rtol=0, atol=1e-12), \
                    (solver, lev.factor, x, y, got, want)
        assert seen > 50
    gx, gy = goal
    assert ap.levels[0].vector(gx, gy) is None                    # at the goal: no direction
    by, bx = np.argwhere(b)[0]
    assert ap.levels[0].vector(int(bx), int(by)) is None          # on an obstacle


# -- the focus patch --------------------------------------------------------------

def test_focus_patch_steers_like_the_finest_level(office):
    """The coarsest level's own vector is often off at fine scale (one-cell walls
    and doors are a cell wide); the fine patch around the robot, held at the coarse
    field on its border, agrees with the converged finest field along the path."""
    from harmonic_mpi.paths import plan
    ap = AnytimePlanner(office, GOAL, START, levels=3, solver="direct")
    ap.step(3)
    fine = ap.levels[0]
    cells = [c for c in plan(fine.problem, fine.log_v(), START).path if not fine.problem.goal[c[1], c[0]]]
    plain, focus = [], []
    for x, y in cells[::2]:
        ap.robot = (x, y)
        ref = fine.vector(x, y)
        v = ap.levels[2].vector(x, y)
        fv = ap._focus_vector(2)
        assert fv is not None
        plain.append(v is not None and angle(v, ref) <= 10)
        focus.append(angle(fv, ref) <= 10)
    assert np.mean(focus) >= 0.95 and np.mean(focus) > np.mean(plain) + 0.2, (np.mean(focus), np.mean(plain))
    f = ap.focus
    assert f.source == 2 and max(f.level.problem.shape) <= 33


def test_planner_uses_the_focus_until_the_finest_converges(office):
    ap = AnytimePlanner(office, GOAL, START, levels=3, solver="direct")
    ap.step()                                       # the coarsest level only
    k, v = ap.vector()
    assert k == 2 and ap.steered_by_focus
    ap.step(2)
    ref = ap.levels[0].vector(*START)
    assert angle(v, ref) <= 10
    k, v = ap.vector()
    assert k == 0 and not ap.steered_by_focus and angle(v, ref) < 1e-5
    # without the patch the coarse level's own vector steers
    ap = AnytimePlanner(office, GOAL, START, levels=3, solver="direct", focus=0)
    ap.step()
    k, v = ap.vector()
    assert k == 2 and not ap.steered_by_focus and v == ap.levels[2].vector(*START)
    with pytest.raises(ValueError, match="focus"):
        AnytimePlanner(office, GOAL, START, focus=-1)


def test_focus_patch_holds_only_the_sides_that_cut_the_map():
    """At the map's edge the edge itself is the wall: no held ring cells there."""
    b = np.zeros((40, 40), dtype=bool)
    ap = AnytimePlanner(b, (35, 35), (1, 1), levels=2, solver="direct", focus=8)
    ap.step(1)
    f = ap._solve_focus(1)
    assert f.origin == (0, 0)
    goal = f.level.problem.goal                       # held cells are the patch's goals
    assert not goal[0, :-1].any() and not goal[:-1, 0].any()
    assert goal[-1, :].all() and goal[:, -1].all()
