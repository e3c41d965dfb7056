"""Strips as users run them: ``mpiexec -n P harmonic-plan`` gives the one-process
field bit for bit at every P from 1 to 4, on the office floor and two real maps.
(A file of its own so that its 6 cases, about 170 s, do not hold one worker for all
of test_mpi.py.)"""
import json
import subprocess

import numpy as np
import pytest

from conftest import OFFICE, movingai, tool

MPIEXEC = tool("mpiexec")
PLAN = tool("harmonic-plan")
pytestmark = pytest.mark.skipif(not (MPIEXEC and PLAN),
                                reason="mpiexec or the installed harmonic-plan is missing")


def single(*args):
    return subprocess.run([PLAN] + [str(a) for a in args], capture_output=True, text=True, timeout=120)


def mpirun(p, *args):
    cmd = [MPIEXEC, "-n", str(p), PLAN] + [str(a) for a in args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


def _maps():
    return [("office", OFFICE, (3, 3), (90, 60)),
            ("maze-32-32-2", None, None, None),
            ("random-64-64-20", None, None, None)]


def _endpoints(name, path, start, goal):
    if path is not None:
        return path, start, goal
    from harmonic_mpi.maps import load_map
    from conftest import largest_component_cell
    path = movingai(name)
    b = load_map(path).blocked
    return path, largest_component_cell(b, 1), largest_component_cell(b, 2)


@pytest.mark.slow
@pytest.mark.parametrize("solver", ["jacobi", "rbgs"])
@pytest.mark.parametrize("mapspec", _maps(), ids=lambda m: m[0])
def test_same_field_at_any_p_strips(tmp_path, solver, mapspec):
    path, start, goal = _endpoints(*mapspec)
    common = [path, "--start", *start, "--goal", *goal, "--solver", solver, "--tol", 0,
              "--max-sweeps", 150]
    ref = single(*common, "--save-field", tmp_path / "ref.npy")
    assert ref.returncode in (0, 3), ref.stderr
    want = np.load(tmp_path / "ref.npy")
    for p in (1, 2, 3, 4):
        f = tmp_path / f"p{p}.npy"
        got = mpirun(p, *common, "--save-field", f)
        assert got.returncode == ref.returncode, got.stderr
        assert np.array_equal(np.load(f), want), f"P={p}: field differs"
        if p > 1:
            out = json.loads(got.stdout)
            assert out["ranks"] == p and out["sweeps"] == 150
            assert len(out["decomposition"]["rows"]) == p - 1
