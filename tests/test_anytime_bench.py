"""The anytime benchmark's pieces (harmonic_mpi.scenarios, scripts/bench_anytime.py) on
the office map, and the levels figure (harmonic_mpi.render.levels_png)."""
from pathlib import Path

import numpy as np
import pytest

from harmonic_mpi.anytime import AnytimePlanner
from harmonic_mpi.maps import load_map
from harmonic_mpi.problem import Problem
from harmonic_mpi.solvers import solve
from conftest import OFFICE
from test_anytime import GOAL, START, cells_to_check


@pytest.fixture(scope="module")
def office():
    return load_map(OFFICE).blocked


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
