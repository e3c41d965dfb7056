"""Solvers: all reach the same field; the residual meets the tolerance; the field's
connectivity is the path's (no leak through diagonal pinch points)."""
import numpy as np
import pytest

from harmonic_mpi.maps import load_map
from harmonic_mpi.paths import stuck_cells
from harmonic_mpi.problem import Problem
from harmonic_mpi.estimate import ESTIMATES
from harmonic_mpi.solvers import SOLVERS, solve
from conftest import OFFICE, largest_component_cell, movingai, pinch_map


def _problem(name, kernel=9):
    path = OFFICE if name == "office" else movingai(name)
    b = load_map(path).blocked
    return Problem.build(b, [largest_component_cell(b)], kernel=kernel)


@pytest.mark.parametrize("name", ["office", "maze-32-32-2", "room-32-32-4", "random-32-32-20"])
def test_all_solvers_agree(name):
    p = _problem(name)
    fields = {}
    for s in SOLVERS:
        r = solve(p, s, tol=1e-9)
        assert r.converged, s
        assert r.residual < 1e-9
        fields[s] = r.log_v
    ref = fields["direct"]
    fin = np.isfinite(ref)
    assert np.array_equal(fin, p.reach)
    for s, f in fields.items():
        assert np.array_equal(np.isfinite(f), fin), s
        # log-residual 1e-9 with condition up to ~1e4 on these grids
        assert np.abs(f[fin] - ref[fin]).max() < 1e-4, s


def test_five_point_kernel_agrees_and_differs_from_nine():
    p5, p9 = _problem("office", 5), _problem("office", 9)
    a = solve(p5, "direct").log_v
    b = solve(p5, "rbgs", tol=1e-9).log_v
    fin = np.isfinite(a)
    assert np.abs(a[fin] - b[fin]).max() < 1e-4
    assert np.abs(a[fin] - solve(p9).log_v[fin]).max() > 1.0


def test_max_sweeps_reports_not_converged():
    p = _problem("office")
    r = solve(p, "jacobi", max_sweeps=5)
    assert r.sweeps == 5 and not r.converged and r.residual > 1e-6


def test_unknown_solver_and_estimate():
    p = _problem("office")
    with pytest.raises(ValueError, match="unknown solver"):
        solve(p, "multigridd")
    with pytest.raises(ValueError, match="unknown estimate"):
        solve(p, "sor", estimate="psychic")


def test_pinch_point_does_not_couple():
    """Two rooms meeting only diagonally, (3,2)-(4,3) with (4,2) and (3,3) blocked:
    the far room is unreachable and holds no potential (plain corner weights would
    leak into it)."""
    b = np.ones((6, 8), dtype=bool)
    b[1:3, 1:4] = False          # room A: rows 1-2, columns 1-3
    b[3:5, 4:7] = False          # room B: rows 3-4, columns 4-6
    p = Problem.build(b, [(1, 1)])
    assert not p.reach[3:5, 4:7].any()
    assert p.links_p[3, 4] & (1 << 7) == 0           # no SE coupling across the pinch
    r = solve(p)
    assert np.isneginf(r.log_v[3:5, 4:7]).all()
    assert not stuck_cells(p, r.log_v).any()


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("kernel", [9, 5])
def test_random_pinch_maps_descend_everywhere(seed, kernel):
    b = pinch_map(48, seed=seed)
    goal = largest_component_cell(b, seed)
    p = Problem.build(b, [goal], kernel=kernel)
    for s in ("direct", "sor"):
        r = solve(p, s)
        assert r.converged
        assert not stuck_cells(p, r.log_v).any(), s
        assert np.array_equal(np.isfinite(r.log_v), p.reach)


def test_goal_region_and_border_segment():
    b = load_map(OFFICE).blocked
    region = [(x, y) for x in range(85, 90) for y in range(55, 60)]
    p = Problem.build(b, region)
    r = solve(p)
    assert (r.log_v[p.goal] == 0).all() and r.converged
    assert not stuck_cells(p, r.log_v).any()
    border = [(x, 30) for x in range(1, 4)]            # a segment of the hallway's west end
    p2 = Problem.build(b, border)
    r2 = solve(p2)
    assert r2.converged and not stuck_cells(p2, r2.log_v).any()


def test_bad_goals():
    b = load_map(OFFICE).blocked
    with pytest.raises(ValueError, match="at least one goal"):
        Problem.build(b, [])
    with pytest.raises(ValueError, match="blocked"):
        Problem.build(b, [(0, 0)])
    with pytest.raises(ValueError, match="outside the 96x64 grid"):
        Problem.build(b, [(96, 3)])
    with pytest.raises(ValueError, match="unknown kernel"):
        Problem.build(b, [(3, 3)], kernel=7)


@pytest.mark.parametrize("estimate", sorted(ESTIMATES))
def test_every_estimate_is_a_valid_start_and_converges_to_the_same_field(estimate):
    p = _problem("office")
    est = ESTIMATES[estimate](p)
    assert np.array_equal(np.isfinite(est), p.reach)
    assert (est[p.goal] == 0).all() and (est[np.isfinite(est)] <= 0).all()
    ref = solve(p).log_v
    r = solve(p, "rbgs", estimate=estimate, tol=1e-9)
    assert r.converged
    fin = np.isfinite(ref)
    assert np.abs(r.log_v[fin] - ref[fin]).max() < 1e-4


def test_direct_solves_a_maze_without_a_gauss_seidel_polish():
    """maze-128-128-1: one-cell corridors, log V down to about -1400.  The scaled LU
    alone meets tol (``sweeps`` counts the polish: none ran) and agrees with
    Gauss-Seidel's field."""
    p = _problem("maze-128-128-1")
    d = solve(p, "direct")
    assert d.converged and d.residual < 1e-6
    assert d.sweeps == 0 and d.factorisations >= 1
    g = solve(p, "rbgs")
    assert g.converged and g.sweeps > 0
    fin = np.isfinite(d.log_v)
    assert np.array_equal(fin, p.reach) and np.array_equal(np.isfinite(g.log_v), fin)
    assert d.log_v[fin].min() < -1000                      # the dynamic range that makes it hard
    assert np.abs(g.log_v[fin] - d.log_v[fin]).max() < 1e-4


def test_stop_rule_confirms_a_small_gap_with_the_true_residual():
    from harmonic_mpi.convergence import StopRule
    asked = []

    def true_residual():
        asked.append(1)
        return 5e-7 if len(asked) > 1 else 2e-6        # the first small gap is not yet the solution

    rule = StopRule(1e-6, true_residual)
    assert not rule.check(1e-3, 1) and not asked             # a large gap: no true residual asked
    assert rule.residual == rule.monitored == pytest.approx(np.log1p(1e-3))
    assert not rule.check(1e-7, 2) and len(asked) == 1 and rule.residual == 2e-6
    assert rule.check(1e-8, 3) and len(asked) == 2 and rule.residual == 5e-7
    assert [s for s, _ in rule.history] == [1, 2, 3]
    assert not StopRule(1e-6, true_residual).check(float("inf"))   # a diverged sweep


def test_best_step_takes_the_steepest_legal_step():
    from harmonic_mpi.descent import best_step
    from harmonic_mpi.kernels.layout import DI, DJ
    log_v = np.array([[-3.0, -2.0, -3.0], [-3.0, -2.5, -3.0], [-3.0, -2.9, -0.5]])
    diag = next(k for k in range(8) if (DI[k], DJ[k]) == (1, 1))
    up = next(k for k in range(8) if (DI[k], DJ[k]) == (-1, 0))
    assert best_step(log_v, 0xFF, 1, 1) == diag           # (-0.5 + 2.5) / sqrt 2 beats 0.5 / 1
    assert best_step(log_v, 0xFF & ~(1 << diag), 1, 1) == up   # that step not legal: the next best
    assert best_step(log_v, 0, 1, 1) == -1                 # no legal step
