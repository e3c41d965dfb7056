"""The Python API (harmonic_mpi/api.py, docs/api.md): its examples run, its answers
are harmonic-plan's, its bad input is the command line's one-line error, and its
types hold under mypy."""
import doctest
import json
import subprocess
import sys

import numpy as np
import pytest

import harmonic_mpi as hm
from conftest import OFFICE, ROOT, tool

API_DOC = ROOT / "docs" / "api.md"


def test_every_example_in_the_api_doc_runs():
    got = doctest.testfile(str(API_DOC), module_relative=False, optionflags=doctest.ELLIPSIS)
    assert got.attempted >= 20 and got.failed == 0, got


def test_the_api_plans_what_harmonic_plan_plans():
    proc = subprocess.run([tool("harmonic-plan"), str(OFFICE), "--start", "3", "3", "--goal", "90", "60"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    cli = json.loads(proc.stdout)
    p = hm.plan(hm.load_map(OFFICE), (3, 3), (90, 60))
    assert p.arrived and p.converged and p.solver == cli["solved_by"]
    assert [list(c) for c in p.path] == cli["path"] and p.length == pytest.approx(cli["length"])
    assert p.log_v.shape == (64, 96) and p.log_v[60, 90] == 0.0


def test_a_field_serves_many_starts_with_one_solve():
    grid = hm.load_map(OFFICE)
    f = hm.Field(grid, (90, 60))
    starts = [(3, 3), (50, 10), (10, 60)]
    before = f.result
    paths = [f.path_from(s) for s in starts]
    assert f.result is before                       # no solve between them
    for s, p in zip(starts, paths):
        assert p.arrived and p.path[0] == s and p.path[-1] == (90, 60)
        assert p.path == hm.plan(grid, s, (90, 60)).path
        assert all(not grid.blocked[y, x] for x, y in p.path)


def test_a_numeric_grid_and_a_padded_one():
    g = np.zeros((12, 20), dtype=np.uint8)
    g[:9, 10] = 1
    p = hm.plan(g, (2, 2), (17, 2))
    assert p.arrived and any(x == 10 and y >= 9 for x, y in p.path)
    padded = hm.plan(g.astype(bool), (2, 2), (17, 2), radius=1.0)
    assert padded.arrived and all(y >= 10 for x, y in padded.path if x == 10)


def test_an_unreachable_start_costs_no_solve():
    g = np.zeros((10, 10), dtype=bool)
    g[:, 5] = True
    f = hm.Field(g, (8, 5))
    p = f.path_from((1, 1))
    assert not p.reachable and p.path == [] and f._result is None
    assert not f.reachable((1, 1)) and f.reachable((9, 9))


# harmonic-plan's own message for each, from its stderr (one line)
BAD = [
    (dict(start=(3, 3), goal=(200, 60)), ["--start", "3", "3", "--goal", "200", "60"]),
    (dict(start=(3.5, 3), goal=(90, 60)), ["--start", "3.5", "3", "--goal", "90", "60"]),
    (dict(start=(0, 0), goal=(90, 60)), ["--start", "0", "0", "--goal", "90", "60"]),
    (dict(start=(3, 3), goal=(90, 60), radius=-1.0), ["--start", "3", "3", "--goal", "90", "60",
                                                     "--radius", "-1"]),
]


@pytest.mark.parametrize("kw, argv", BAD)
def test_bad_input_is_the_command_line_s_one_line_error(kw, argv):
    proc = subprocess.run([tool("harmonic-plan"), str(OFFICE), *argv], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    message = proc.stderr.strip().removeprefix("harmonic-plan: error: ")
    with pytest.raises(hm.UserError) as got:
        hm.plan(hm.load_map(OFFICE), **kw)
    assert str(got.value) == message


@pytest.mark.parametrize("grid, why", [
    (np.zeros((3,)), "2-D"), (np.zeros((0, 4)), "2-D"), (np.full((3, 3), 2), "only 0"),
    (np.array([["a", "b"]]), "only 0"),
])
def test_a_grid_that_is_no_grid_is_refused(grid, why):
    with pytest.raises(hm.UserError, match=why):
        hm.plan(grid, (0, 0), (1, 0))


@pytest.mark.parametrize("kw, why", [
    (dict(solver="simplex"), "--solver"), (dict(kernel=7), "--kernel"), (dict(tol=-1.0), "--tol"),
    (dict(max_sweeps=-2), "--max-sweeps"), (dict(estimate="psychic"), "estimate"),
])
def test_bad_options_are_refused(kw, why):
    with pytest.raises(hm.UserError, match=why):
        hm.plan(np.zeros((4, 4), dtype=bool), (0, 0), (3, 3), **kw)


def test_a_start_that_is_not_a_pair_is_refused():
    with pytest.raises(hm.UserError, match="expected two numbers"):
        hm.plan(np.zeros((4, 4), dtype=bool), "a", (3, 3))


USER_CODE = """
import harmonic_mpi as hm
p = hm.plan(hm.load_map("m.map"), (1, 2), (3, 4))
total: float = p.length + p.smooth_length
f = hm.Field(hm.load_map("m.map"), (3, 4), solver="direct")
ok: bool = f.path_from((1, 2)).arrived
"""


def test_the_api_is_typed(tmp_path):
    """mypy passes on the API, and on code that uses it as documented; a misuse
    (a number where a cell is wanted) is caught."""
    mypy = [sys.executable, "-m", "mypy", "--follow-imports=silent", "--ignore-missing-imports",
            "--no-incremental", "--cache-dir", str(tmp_path / "cache")]
    good, bad = tmp_path / "good.py", tmp_path / "bad.py"
    good.write_text(USER_CODE)
    bad.write_text(USER_CODE + "hm.plan(hm.load_map('m.map'), 3, (3, 4))\n")
    ok = subprocess.run([*mypy, "harmonic_mpi/api.py", "harmonic_mpi/__init__.py", str(good)],
                        cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert ok.returncode == 0, ok.stdout + ok.stderr
    misuse = subprocess.run([*mypy, str(bad)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert misuse.returncode == 1 and 'Argument 2 to "plan"' in misuse.stdout, misuse.stdout


def test_importing_the_package_loads_no_solver():
    """``import harmonic_mpi`` (what every command line does first) stays cheap: the
    API's modules load on first use."""
    code = "import sys, harmonic_mpi; print(sorted(m for m in sys.modules if m.startswith(('numba', 'harmonic_mpi.api', 'scipy'))))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "[]", out.stdout + out.stderr
    assert "plan" in dir(hm) and hm.plan is hm.api.plan
