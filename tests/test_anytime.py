"""Anytime planning: levels iterate together, a vector is there from the first
sweep, control climbs coarse to fine and drops back on a map change, coarse fields
seed the fine ones."""
import numpy as np
import pytest

from harmonic_mpi.anytime import AnytimePlanner, angle, coarsen, refine
from harmonic_mpi.maps import load_map
from harmonic_mpi.problem import Problem
from harmonic_mpi.solvers import solve
from conftest import OFFICE

START, GOAL = (5, 31), (88, 58)


@pytest.fixture(scope="module")
def office():
    return load_map(OFFICE).blocked


def test_coarsen_and_refine():
    b = np.zeros((5, 6), dtype=bool)
    b[0:2, 0:2] = True                  # a full block
    b[2, 2] = True                      # one cell of four: stays free
    c = coarsen(b, 2)
    assert c.shape == (3, 3)
    assert c[0, 0] and not c[1, 1]
    assert not c[2].any()               # half outside the map: exactly half, so free
    assert not coarsen(b, 2, keep_free=[(0, 0)])[0, 0]
    r = refine(np.array([[1.0, 2.0]]), 2, (2, 4))
    assert np.allclose(r, [[1, 1.25, 1.75, 2]] * 2)        # bilinear between centres
    r = refine(np.array([[1.0, -np.inf]]), 2, (2, 4))      # next to a blocked cell: its own
    assert np.array_equal(r[:, :2], [[1, 1], [1, 1]]) and np.isneginf(r[:, 2:]).all()


def run_until_converged(planner, limit=20000):
    for _ in range(limit):
        if all(lev.converged for lev in planner.levels):
            return
        planner.step()
    raise AssertionError("levels did not converge")


@pytest.mark.parametrize("rule", ["residual", "agreement"])
def test_vector_from_the_first_sweep_and_control_climbs(office, rule):
    ap = AnytimePlanner(office, GOAL, START, levels=3, rule=rule)
    assert ap.control == 2
    ap.step()
    k, v = ap.vector()
    assert v is not None                                   # anytime: a command at once
    seen = [k]
    for _ in range(200):
        ap.step(10)
        seen.append(ap.vector()[0])
        if all(lev.converged for lev in ap.levels):
            break
    run_until_converged(ap)
    k, v = ap.vector()
    seen.append(k)
    assert all(a >= b for a, b in zip(seen, seen[1:]))   # never back towards coarse
    if rule == "residual":
        assert k == 0
    # the finest field's direction is that of the single-level converged field
    p = Problem.build(office, [GOAL])
    ref = solve(p).log_v
    fine = ap.levels[0]
    assert np.abs(fine.log_v()[p.reach] - ref[p.reach]).max() < 1e-3
    assert angle(fine.vector(*START), ap.levels[0].vector(*START)) == 0.0
    assert v is not None


def test_map_update_drops_to_the_coarsest_level(office):
    ap = AnytimePlanner(office, GOAL, START, levels=3)
    run_until_converged(ap)
    assert ap.vector()[0] == 0
    b = office.copy()
    b[28:36, 30] = True                                    # a new wall across the hallway...
    b[31, 30] = False                                      # ...with a gap
    ap.update_map(blocked=b)
    assert ap.control == 2 and not any(lev.converged for lev in ap.levels)
    ap.update_map(goal=(60, 45))
    assert ap.goal == (60, 45) and ap.levels[0].problem.goal[45, 60]


def test_coarse_seed_restarts_the_next_finer_level(office):
    ap = AnytimePlanner(office, GOAL, START, levels=3, seed=False, estimate="flat")
    while not ap.levels[2].converged:
        ap.step()
    ap._seed_finer(2)
    assert ap.levels[1].seeded and not ap.levels[0].seeded       # a cascade, one level at a time
    want = refine(ap.levels[2].log_v(), 2, ap.levels[1].problem.shape)
    got = ap.levels[1].log_v()
    both = ap.levels[1].problem.reach & ~ap.levels[1].problem.goal & np.isfinite(want)
    assert both.sum() > 100 and np.abs(got[both] - want[both]).max() < 1e-9
    # seeding on: the levels still converge to the single-level field
    ap = AnytimePlanner(office, GOAL, START, levels=3, seed=True)
    run_until_converged(ap)
    assert ap.levels[1].seeded and ap.levels[0].seeded
    p = Problem.build(office, [GOAL])
    ref = solve(p).log_v
    assert np.abs(ap.levels[0].log_v()[p.reach] - ref[p.reach]).max() < 1e-3


def test_bad_rule_and_levels(office):
    with pytest.raises(ValueError, match="switching rule"):
        AnytimePlanner(office, GOAL, START, rule="vote")
    with pytest.raises(ValueError, match="levels"):
        AnytimePlanner(office, GOAL, START, levels=0)
