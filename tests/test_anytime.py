"""Anytime planning: levels iterate together, a vector is there from the first
sweep, control climbs coarse to fine and drops back on a map change, coarse fields
seed the fine ones."""
import warnings
from pathlib import Path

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


# -- the 5x5-patch vector ---------------------------------------------------------

def whole_field_vector(lev, x, y):
    """The vector from the whole log V field with the paths helpers."""
    return field_vector(lev.problem, lev.factor, lev.log_v(), x, y)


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


def test_bad_solver_and_estimate(office):
    with pytest.raises(ValueError, match=r"solver 'lu'.*rbgs, direct"):
        AnytimePlanner(office, GOAL, START, solver="lu")
    with pytest.raises(ValueError, match=r"unknown estimate 'guess'.*corridor"):
        AnytimePlanner(office, GOAL, START, estimate="guess")


# -- the benchmark's pieces, on the office map ----------------------------------------

@pytest.fixture(scope="module")
def bench():
    from harmonic_mpi import scenarios
    return scenarios


def test_bench_event_replay_on_office(office, bench):
    import json
    robot, goal, comp = bench.pick_pair(office, 40, seed=3)
    assert comp[robot[1], robot[0]] and comp[goal[1], goal[0]]
    states, notes = bench.make_scenario(office, robot, goal, 2, 1, goal_distance=30, robot_distance=10)
    assert [s["kind"] for s in states] == ["initial", "obstacle", "obstacle", "goal"], notes
    ob = states[1]
    cx, cy = ob["detail"]["centre"]
    assert ob["blocked"][cy, cx] and not states[0]["blocked"][cy - 3:cy + 4, cx - 3:cx + 4].all()
    assert ob["problem"].reach[ob["robot"][1], ob["robot"][0]]      # the robot still gets there
    for solver in ("direct", "rbgs"):
        recs = bench.replay(states, solver, None, window="office", max_steps=50_000)
        assert len(recs) == len(states)
        for r in recs:
            for key in ("kind", "solver", "window", "first_correct_s", "stays_correct_s",
                        "finest_converged_s", "first_correct_level", "levels", "reset_s"):
                assert key in r, key
            assert r["converged"] and not r["capped"]
            assert r["finest_converged_s"] > 0
            assert 0 <= r["reset_s"] <= r["first_correct_s"] <= r["stays_correct_s"] \
                <= r["finest_converged_s"]
            assert r["first_correct_level"] in range(3) and r["levels_in_range"]
            assert r["finest_vs_direct_solve_degrees"] < 1.0
            assert [lev["factor"] for lev in r["levels"]] == [1, 2, 4]
            assert all(lev["converged"] for lev in r["levels"])
        s = bench.summarise_events(recs)
        assert s["changes"] == 3 and s["first_correct_max_s"] >= s["first_correct_median_s"]
        json.dumps({"r": recs, "s": s})                    # JSON-ready


def test_bench_path_vectors_are_the_level_vectors(office, bench):
    from harmonic_mpi.paths import plan
    ap = AnytimePlanner(office, GOAL, START, levels=1, solver="rbgs")
    ap.step(30)                                            # unconverged: fallbacks happen too
    lev = ap.levels[0]
    p = Problem.build(office, [GOAL])
    cells = plan(p, solve(p).log_v, START).path + cells_to_check(office, np.random.default_rng(1))
    xs, ys = np.array(cells).T
    got = bench.path_vectors(lev.field, lev.problem, xs, ys)
    for (x, y), g in zip(cells, got):
        want = lev.vector(x, y)
        if want is None:
            assert np.isnan(g).all()
        else:
            assert np.allclose(g, want, rtol=0, atol=1e-12)


def test_bench_estimate_agreement_on_office(office, bench):
    from harmonic_mpi.estimate import corridor
    from harmonic_mpi.field import ExtField
    from harmonic_mpi.paths import plan
    p = Problem.build(office, [GOAL])
    ref = solve(p).log_v
    path = np.array(plan(p, ref, START).path[:-1])
    refv = bench.path_vectors(ExtField.from_log(ref), p, path[:, 0], path[:, 1])
    row = bench.gauss_seidel_agreement(office, GOAL, START, corridor(p), refv, path[:, 0], path[:, 1],
                                       20_000, None)
    assert row["converged"] and row["sweeps_to_converge"] > 0
    assert row["sweeps_to_agree"] is not None and row["sweeps_to_agree"] <= row["sweeps_to_converge"]
    assert row["sweeps_to_agree"] <= row["sweeps_agreed_for_good"] <= row["sweeps_to_converge"] + 4
    d = bench.direct_from(p, corridor(p))
    assert d["ok"] and d["residual"] < 1e-6


def test_bench_bad_arguments_one_line_exit_1(tmp_path):
    import subprocess
    import sys
    script = Path(__file__).resolve().parents[1] / "scripts" / "bench_anytime.py"
    for args, want in ((["--quick"], "--json"), (["--json", str(tmp_path)], "cannot write --json")):
        proc = subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True,
                              timeout=120)
        assert proc.returncode == 1
        err = proc.stderr.strip()
        assert err.startswith("bench_anytime: ") and want in err and len(err.splitlines()) == 1, err


def test_levels_png(office, tmp_path):
    from harmonic_mpi.render import levels_png
    ap = AnytimePlanner(office, GOAL, START, levels=3)
    for _ in range(20000):                                 # bounded: the coarsest level converges
        if ap.levels[2].converged:
            break
        ap.step()
    assert ap.levels[2].converged
    ap.vector()
    out = tmp_path / "levels.png"
    levels_png(out, ap, START, title="office")
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    ap = AnytimePlanner(office, GOAL, START, levels=2, solver="direct")
    ap.step()                                              # the finest not solved yet
    levels_png(tmp_path / "direct.png", ap, START)
    assert (tmp_path / "direct.png").stat().st_size > 5_000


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
