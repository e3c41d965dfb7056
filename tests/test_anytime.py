"""Anytime planning: levels iterate together, a vector is there from the first
sweep, control climbs coarse to fine and drops back on a map change, coarse fields
seed the fine ones.  The 5x5-patch and focus vectors are in test_anytime_vectors.py,
the benchmark's pieces in test_anytime_bench.py."""
import warnings

import numpy as np
import pytest

from harmonic_mpi.anytime import AnytimePlanner, angle, coarse_level, pyramid, refine
from harmonic_mpi.maps import load_map
from harmonic_mpi.problem import Problem
from harmonic_mpi.solvers import solve
from conftest import OFFICE

START, GOAL = (5, 31), (88, 58)


@pytest.fixture(scope="module")
def office():
    return load_map(OFFICE).blocked


def test_coarse_levels_keep_walls_and_doors():
    """A one-cell wall splits every 2x2 (and 4x4) block it crosses in a share rule's
    eyes only: the coarse levels must keep it as a wall, and keep its door open."""
    b = np.zeros((16, 16), dtype=bool)
    b[:, 7] = True                          # a wall down column 7...
    levels = pyramid(b, [(12, 8)], (2, 8), 3)
    for f, p in levels[1:]:
        assert not p.blocked.any()          # no coarse cell is blocked...
        assert not p.reach[:, 0].any(), f   # ...but the west side is cut off from the goal
    b[9:12, 7] = False                      # ...with a three-cell door
    levels = pyramid(b, [(12, 8)], (2, 8), 3)
    for f, p in levels:
        assert p.reach[8 // f, 2 // f], f   # through the door on every level
        assert p.reach.all() or f == 1
    # the coarse cells on the wall couple only through the door: the field's descent
    # from the west side runs through the door rows on every level
    for f, p in levels[1:]:
        log_v = solve(p, "direct").log_v
        from harmonic_mpi.paths import descend
        cells = descend(p, log_v, (0, 0))
        wall = 7 // f                       # the coarse column holding the wall (its west part)
        crossing = [(x, y) for (x, y), (x2, _) in zip(cells, cells[1:]) if x <= wall < x2]
        assert crossing and all(9 // f <= y <= 11 // f for _, y in crossing), (f, crossing)


def test_coarse_level_drops_the_smaller_part_of_a_split_block():
    """A diagonal wall leaves 2x2 blocks with two diagonal free cells that no legal
    step joins: the coarse cell keeps one of them (the one holding a kept cell), so
    the diagonal wall does not leak."""
    b = np.ones((4, 4), dtype=bool)
    b[0, 1] = b[1, 0] = False               # block (0,0): two free cells, not joined
    b[0, 2] = b[0, 3] = b[1, 2] = b[1, 3] = False
    p = Problem.build(b, [(3, 0)])
    c = coarse_level(p, [(1, 0)], keep=[(3, 0)])
    assert not c.blocked[0, 0] and not c.blocked[0, 1]
    # (0,1) touches block (0,1) at (0,2): that part couples east; (1,0) would not
    assert c.reach[0, 0]
    c2 = coarse_level(p, [(1, 0)], keep=[(3, 0), (0, 1)])   # keep the other part: cut off
    assert not c2.blocked[0, 0] and not c2.reach[0, 0]
    b[0, 1] = True                          # only (1,0) left: it touches nothing east
    p = Problem.build(b, [(3, 0)])
    c = coarse_level(p, [(1, 0)], keep=[(3, 0)])
    assert not c.blocked[0, 0] and not c.reach[0, 0]


def test_refine():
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
    want = field_vector(p, 1, ref, *START)                 # from the reference field
    assert want is not None and angle(fine.vector(*START), want) < 1.0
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
    ap = AnytimePlanner(office, GOAL, START, levels=3, seed=False, estimate="flat", solver="rbgs")
    for _ in range(20000):                                 # bounded: the coarsest level converges
        if ap.levels[2].converged:
            break
        ap.step()
    assert ap.levels[2].converged
    ap._seed_finer(2)
    assert ap.levels[1].seeded and not ap.levels[0].seeded       # a cascade, one level at a time
    want = refine(ap.levels[2].log_v(), 2, ap.levels[1].problem.shape)
    got = ap.levels[1].log_v()
    both = ap.levels[1].problem.reach & ~ap.levels[1].problem.goal & np.isfinite(want)
    assert both.sum() > 100 and np.abs(got[both] - want[both]).max() < 1e-9
    # seeding on: the levels still converge to the single-level field
    ap = AnytimePlanner(office, GOAL, START, levels=3, seed=True, solver="rbgs")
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


# -- the direct level solver ------------------------------------------------------

def test_direct_mode_solves_the_coarsest_level_first_then_one_level_per_step(office):
    ap = AnytimePlanner(office, GOAL, START, levels=3, solver="direct")
    ap.step()
    assert [lev.converged for lev in ap.levels] == [False, False, True]
    assert ap.levels[0].field is None and ap.levels[1].field is None   # not solved yet
    coarsest = ap.levels[2]
    exact = solve(coarsest.problem, "direct").log_v                   # exact on its own grid
    reach = coarsest.problem.reach
    assert coarsest.residual < 1e-6
    assert np.abs(coarsest.log_v()[reach] - exact[reach]).max() < 1e-6
    k, v = ap.vector()
    assert k == 2 and v is not None                        # the solved coarse level steers
    ap.step()
    assert [lev.converged for lev in ap.levels] == [False, True, True]
    ap.step()
    assert ap.converged and all(lev.converged for lev in ap.levels)
    p = Problem.build(office, [GOAL])
    ref = solve(p, "direct").log_v
    assert np.abs(ap.levels[0].log_v()[p.reach] - ref[p.reach]).max() < 1e-6
    assert ap.vector()[0] == 0                             # residual rule: control reaches level 0


def test_direct_mode_map_update_before_every_level_is_solved(office):
    ap = AnytimePlanner(office, GOAL, START, levels=3, solver="direct")
    ap.step()                                              # levels 0 and 1 have no field yet
    ap.update_map(goal=(60, 45))
    ap.update_map(blocked=office)
    ap.step(3)
    p = Problem.build(office, [(60, 45)])
    assert ap.converged
    assert np.abs(ap.levels[0].log_v()[p.reach] - solve(p, "direct").log_v[p.reach]).max() < 1e-6


def test_direct_mode_survives_a_coarse_level_of_another_topology():
    """A maze of one-cell corridors: merging 2x2 cells closes and joins corridors, so the
    refined coarse solution is off by hundreds in log V and the scaled system
    overflows; the level must still be solved exactly (from the estimate)."""
    n = 48
    b = np.ones((n, n), dtype=bool)
    b[1:-1:2, 1:-1] = False                                # rows of corridors...
    for i, y in enumerate(range(2, n - 2, 2)):             # ...joined at alternating ends
        b[y, 1 if i % 2 else n - 2] = False
    goal, start = (1, 1), (n - 2, n - 3)
    p = Problem.build(b, [goal])
    assert p.reach[start[1], start[0]]
    ref = solve(p, "direct").log_v
    assert ref[p.reach].min() < -500                       # a long way down
    ap = AnytimePlanner(b, goal, start, levels=3, solver="direct")
    with warnings.catch_warnings():                       # no overflow warnings escape either
        warnings.simplefilter("error", RuntimeWarning)
        ap.step(3)
    assert ap.converged and ap.levels[0].residual < 1e-6
    assert np.abs(ap.levels[0].log_v()[p.reach] - ref[p.reach]).max() < 1e-6


# -- warm restarts ----------------------------------------------------------------

def converge_after_update(office, warm, blocked=None, goal=None, solver="rbgs"):
    ap = AnytimePlanner(office, GOAL, START, levels=3, warm=warm, solver=solver)
    run_until_converged(ap)
    ap.update_map(blocked=blocked, goal=goal)
    run_until_converged(ap)
    return ap


def test_warm_restart_needs_fewer_sweeps_after_a_small_obstacle(office):
    b = office.copy()
    b[40:43, 50:53] = True                                 # a small new obstacle
    assert b.sum() > office.sum()
    warm = converge_after_update(office, True, blocked=b)
    cold = converge_after_update(office, False, blocked=b)
    assert warm.levels[0].sweeps < cold.levels[0].sweeps
    p = Problem.build(b, [GOAL])
    ref = solve(p, "direct").log_v
    for ap in (warm, cold):
        assert np.abs(ap.levels[0].log_v()[p.reach] - ref[p.reach]).max() < 1e-3
    assert np.isneginf(warm.levels[0].log_v()[b & ~office]).all()    # the new obstacle: V = 0


def test_a_new_goal_restarts_cold_even_when_warm(office):
    """The old goal's field is a worse start than the estimate: a goal move starts over."""
    warm = converge_after_update(office, True, goal=(60, 45))
    cold = converge_after_update(office, False, goal=(60, 45))
    assert [lev.sweeps for lev in warm.levels] == [lev.sweeps for lev in cold.levels]
    assert np.array_equal(warm.levels[0].log_v(), cold.levels[0].log_v())


# -- several goal cells -------------------------------------------------------------

def test_several_goal_cells(office):
    goals = [GOAL, (60, 45), (61, 45)]
    ap = AnytimePlanner(office, goals, START, levels=3, solver="direct")
    assert ap.goals == goals and ap.goal == GOAL
    g0 = ap.levels[0].problem.goal
    assert g0.sum() == 3 and all(g0[y, x] for x, y in goals)
    for lev in ap.levels[1:]:
        f = lev.factor
        want = {(x // f, y // f) for x, y in goals}
        ys, xs = np.nonzero(lev.problem.goal)
        assert set(zip(xs.tolist(), ys.tolist())) == want
    ap.step(3)
    p = Problem.build(office, goals)
    assert np.abs(ap.levels[0].log_v()[p.reach] - solve(p, "direct").log_v[p.reach]).max() < 1e-6
    ap.update_map(goal=[(20, 20), (21, 20)])
    assert ap.levels[0].problem.goal.sum() == 2 and ap.levels[1].problem.goal.sum() == 1


# -- the vector on the whole field, and the cells to check a vector at ---------------

def field_vector(p, f, log_v, x, y):
    """The vector at fine cell (x, y) of a level of factor ``f`` with problem ``p``
    and field ``log_v``, computed on the whole field."""
    from harmonic_mpi.kernels.layout import DI, DJ
    from harmonic_mpi.descent import best_step, bilinear_gradient

    cx, cy = x // f, y // f
    if not p.reach[cy, cx] or p.goal[cy, cx]:
        return None
    # the interpolation square must be coupled on all four sides (cut couplings are
    # walls on coarse levels): the cells' own move bits say so
    mv = p.moves_p[1:-1, 1:-1]
    h, w = p.shape
    square = cx + 1 < w and cy + 1 < h and mv[cy, cx] & 1 and mv[cy, cx] & 8 \
        and mv[cy + 1, cx] & 1 and mv[cy, cx + 1] & 8
    g = bilinear_gradient(log_v, cx, cy) if square else None
    if g is None or not (g[0] or g[1]):
        k = best_step(log_v, p.moves_p[cy + 1, cx + 1], cy, cx)
        if k < 0:
            return None
        g = (float(DJ[k]), float(DI[k]))
    n = np.hypot(*g)
    return g[0] / n, g[1] / n


def cells_to_check(blocked, rng, count=40):
    """Free cells on or next to the border, next to obstacles, and anywhere."""
    h, w = blocked.shape
    free = ~blocked
    border = np.zeros_like(free)
    border[:2, :] = border[-2:, :] = border[:, :2] = border[:, -2:] = True
    pad = np.pad(blocked, 1, constant_values=True)
    near = np.zeros_like(free)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            near |= pad[1 + dy:h + 1 + dy, 1 + dx:w + 1 + dx]
    out = []
    for mask in (free & border, free & near & ~border, free):
        ys, xs = np.nonzero(mask)
        pick = rng.choice(len(xs), size=min(count, len(xs)), replace=False)
        out += [(int(xs[i]), int(ys[i])) for i in pick]
    return out


# -- bad arguments, and the switching rule ------------------------------------------

def test_bad_solver_and_estimate(office):
    with pytest.raises(ValueError, match=r"solver 'lu'.*rbgs, direct"):
        AnytimePlanner(office, GOAL, START, solver="lu")
    with pytest.raises(ValueError, match=r"unknown estimate 'guess'.*corridor"):
        AnytimePlanner(office, GOAL, START, estimate="guess")


def test_switch_level_by_residual_and_by_agreement():
    from harmonic_mpi.anytime import switch_level
    east, north_east, north = (1.0, 0.0), (0.7071067811865476, 0.7071067811865476), (0.0, 1.0)
    # residual: the finest converged level with a direction, never coarser than now
    assert switch_level("residual", [False, True, True], [east, None, east], 2) == 2
    assert switch_level("residual", [False, True, True], [east, east, east], 2) == 1
    assert switch_level("residual", [True, True, True], [east, east, east], 1) == 0
    assert switch_level("residual", [False, False, True], [east, east, east], 1) == 1
    # agreement: climb while the next finer level is within the angle
    assert switch_level("agreement", [False] * 3, [east, east, east], 2) == 0
    assert switch_level("agreement", [False] * 3, [north, east, east], 2) == 1
    assert switch_level("agreement", [False] * 3, [east, north_east, east], 2, agree=50.0) == 0
    assert switch_level("agreement", [False] * 3, [east, north_east, east], 2, agree=10.0) == 2
