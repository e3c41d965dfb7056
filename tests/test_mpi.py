"""The distributed job as users run it: ``mpiexec -n P harmonic-plan``.  The same
field at any P (bit for bit) with blocks (strips: test_mpi_strips.py), faults that end
the job naming the lost rank, bad input that every rank leaves cleanly."""
import json
import socket
import subprocess
import time

import numpy as np
import pytest

from conftest import OFFICE, tool

MPIEXEC = tool("mpiexec")
PLAN = tool("harmonic-plan")
pytestmark = pytest.mark.skipif(not (MPIEXEC and PLAN),
                                reason="mpiexec or the installed harmonic-plan is missing")


def mpirun(p, *args, env=None, timeout=120):
    cmd = [MPIEXEC, "-n", str(p), PLAN] + [str(a) for a in args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)


def single(*args):
    return subprocess.run([PLAN] + [str(a) for a in args], capture_output=True, text=True, timeout=120)


@pytest.mark.slow
@pytest.mark.parametrize("p, blocks", [(3, (1, 2)), (4, (1, 3)), (5, (2, 2))])
def test_same_field_with_blocks_and_corner_halos(tmp_path, p, blocks):
    """2 x 2 blocks exchange the diagonal (corner) ghosts the nine-point kernel reads;
    P=5 is one more rank than the others use, on a small map."""
    common = [OFFICE, "--start", 3, 3, "--goal", 90, 60, "--tol", 0, "--max-sweeps", 120]
    for solver in ("rbgs", "jacobi"):
        ref = single(*common, "--solver", solver, "--save-field", tmp_path / "ref.npy")
        got = mpirun(p, *common, "--solver", solver, "--decomposition", "blocks",
                     "--blocks", *blocks, "--save-field", tmp_path / "b.npy")
        assert got.returncode == ref.returncode, got.stderr
        assert json.loads(got.stdout)["decomposition"]["dims"] == list(blocks)
        assert np.array_equal(np.load(tmp_path / "b.npy"), np.load(tmp_path / "ref.npy")), solver


@pytest.mark.slow
def test_thin_strips_fall_back_to_one_ghost_row(tmp_path):
    """Strips under four rows cannot use the two-ghost-row, one-exchange sweep; the
    fallback (an exchange per half-sweep) must give the same bits too."""
    from harmonic_mpi.mpi.decomposition import Decomposition
    from harmonic_mpi.mpi.config import ghost_depth
    b = np.zeros((6, 40), dtype=bool)
    b[1:5, 20] = True
    np.save(tmp_path / "thin.npy", b)
    assert ghost_depth("rbgs", Decomposition.strips(~b, 3)) == 1
    assert ghost_depth("rbgs", Decomposition.strips(np.ones((12, 4), bool), 3)) == 2
    common = [tmp_path / "thin.npy", "--start", 1, 1, "--goal", 38, 4, "--solver", "rbgs",
              "--tol", 0, "--max-sweeps", 60]
    ref = single(*common, "--save-field", tmp_path / "r.npy")
    # --balance none: the split by cells alone (a calibration may shift a cut by a row)
    got = mpirun(4, *common, "--balance", "none", "--save-field", tmp_path / "m.npy")
    assert got.returncode == ref.returncode, got.stderr
    assert json.loads(got.stdout)["decomposition"]["rows"] == [[0, 2], [2, 4], [4, 6]]
    assert np.array_equal(np.load(tmp_path / "m.npy"), np.load(tmp_path / "r.npy"))


@pytest.mark.slow
def test_converged_run_gives_the_same_path_and_a_start_vector():
    common = [OFFICE, "--start", 3, 3, "--goal", 90, 60, "--solver", "rbgs", "--tol", 1e-8]
    ref = json.loads(single(*common).stdout)
    got = mpirun(3, *common, "--check-every", 1)
    assert got.returncode == 0, got.stderr
    out = json.loads(got.stdout)
    assert out["path"] == ref["path"] and out["sweeps"] == ref["sweeps"] and out["converged"]
    (x0, y0), (x1, y1) = out["path"][:2]
    step = np.array([x1 - x0, y1 - y0], dtype=float)
    assert np.allclose(out["start_vector"]["direction"], step / np.linalg.norm(step))
    assert out["start_vector"]["rank"] == 1                    # row 3 lies in the first strip


@pytest.mark.slow
def test_default_distributed_solver_converges():
    got = mpirun(3, OFFICE, "--start", 3, 3, "--goal", 90, 60)
    assert got.returncode == 0, got.stderr
    out = json.loads(got.stdout)
    assert out["solver"] == "multigrid" and out["converged"] and out["path"][-1] == [90, 60]


@pytest.mark.slow
def test_one_rank_is_the_single_process_run():
    got = mpirun(1, OFFICE, "--start", 3, 3, "--goal", 90, 60)
    ref = single(OFFICE, "--start", 3, 3, "--goal", 90, 60)
    assert got.returncode == 0
    a, b = json.loads(got.stdout), json.loads(ref.stdout)
    assert a["path"] == b["path"] and a["solver"] == b["solver"] == "multigrid"


@pytest.mark.parametrize("args, fragment", [
    (["missing.map", "--start", 1, 1, "--goal", 2, 2], "missing.map"),
    ([OFFICE, "--start", 0, 0, "--goal", 3, 3], "blocked"),
    ([OFFICE, "--start", 3, 3, "--goal", 90, 60, "--solver", "direct"], "one process"),
    ([OFFICE, "--start", 3, 3, "--goal", 90, 60, "--decomposition", "blocks", "--blocks", 2, 2],
     "does not hold"),
])
@pytest.mark.slow
def test_bad_input_every_rank_exits_one_message(args, fragment):
    t = time.monotonic()
    got = mpirun(3, *args)
    assert got.returncode == 1, got.stdout + got.stderr
    lines = [ln for ln in got.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and fragment in lines[0] and "Traceback" not in got.stderr, got.stderr
    assert time.monotonic() - t < 60


@pytest.mark.slow
def test_unreachable_under_mpiexec(tmp_path):
    b = np.zeros((20, 20), dtype=bool)
    b[:, 10] = True
    np.save(tmp_path / "wall.npy", b)
    got = mpirun(3, tmp_path / "wall.npy", "--start", 2, 2, "--goal", 15, 15)
    assert got.returncode == 2, got.stderr
    assert json.loads(got.stdout)["reachable"] is False


def _fault_env(spec):
    import os
    env = dict(os.environ)
    env["HARMONIC_MPI_FAULT"] = spec
    return env


@pytest.mark.slow
def test_slave_that_cannot_start_stops_the_job():
    got = mpirun(3, OFFICE, "--start", 3, 3, "--goal", 90, 60, env=_fault_env("setup:2"))
    assert got.returncode == 1
    lines = [ln for ln in got.stderr.splitlines() if ln.startswith("harmonic-plan")]
    assert lines == [f"harmonic-plan: error: rank 2 on {socket.gethostname()}: cannot use the map "
                     "on this host (injected fault on rank 2)"], got.stderr


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["die", "hang"])
def test_lost_slave_ends_the_job_naming_it(kind):
    t = time.monotonic()
    got = mpirun(4, OFFICE, "--start", 3, 3, "--goal", 90, 60, "--solver", "jacobi", "--tol", 0,
                 "--max-sweeps", 100000, "--mpi-timeout", 3, env=_fault_env(f"{kind}:2:20"))
    assert got.returncode != 0
    assert "lost rank 2" in got.stderr, got.stderr
    assert time.monotonic() - t < 40


def _levels_json(p, *extra):
    common = [OFFICE, "--start", 3, 3, "--goal", 90, 60, "--solver", "rbgs", "--levels", 3,
              "--tol", 0, "--max-sweeps", 90, "--check-every", 1, *extra]
    got = mpirun(p, *common)
    assert got.returncode in (0, 3), got.stderr
    return json.loads(got.stdout)


@pytest.mark.slow
def test_levels_relax_together_and_the_same_at_any_p_and_sharing(tmp_path):
    """Every level gives the same bits whether one slave holds it, all slaves share
    it, or it has a slave of its own; the finest level is the single-level field."""
    runs = {"p2": _levels_json(2, "--save-field", tmp_path / "l.npy"),
            "p3-shared": _levels_json(3),
            "p4-shared": _levels_json(4),
            "p3-split": _levels_json(3, "--level-ranks", "split"),
            "p4-split": _levels_json(4, "--level-ranks", "split")}
    ref = runs["p2"]["levels"]
    assert [lv["shape"] for lv in ref] == [[96, 64], [48, 32], [24, 16]]
    for name, out in runs.items():
        assert out["level_ranks"] == ("split" if "split" in name else "shared")
        for k, lv in enumerate(out["levels"]):
            assert lv["sweeps"] == 90, (name, k)
            assert lv["residual"] == ref[k]["residual"], (name, k)
            assert lv["start_vector"]["log_v"] == ref[k]["start_vector"]["log_v"], (name, k)
    # who holds what: shared = every slave every level; split (3 slaves) = one each
    assert [lv["ranks"] for lv in runs["p4-shared"]["levels"]] == [[1, 2, 3]] * 3
    assert [lv["ranks"] for lv in runs["p4-split"]["levels"]] == [[1], [2], [3]]
    assert [lv["ranks"] for lv in runs["p3-split"]["levels"]] == [[1], [2], [2]]
    ref_run = single(OFFICE, "--start", 3, 3, "--goal", 90, 60, "--solver", "rbgs", "--estimate",
                     "corridor", "--tol", 0, "--max-sweeps", 90, "--save-field", tmp_path / "s.npy")
    assert ref_run.returncode in (0, 3), ref_run.stderr
    assert np.array_equal(np.load(tmp_path / "l.npy"), np.load(tmp_path / "s.npy"))


@pytest.mark.slow
def test_levels_converge_coarse_first_and_steer():
    got = mpirun(3, OFFICE, "--start", 3, 3, "--goal", 90, 60, "--solver", "rbgs", "--levels", 3)
    assert got.returncode == 0, got.stderr
    out = json.loads(got.stdout)
    lv = out["levels"]
    assert all(x["converged"] for x in lv) and out["arrived"]
    assert lv[2]["sweeps"] < lv[1]["sweeps"] < lv[0]["sweeps"]     # level times: bench_scaling
    assert out["steering"]["level"] == 0 and out["steering"]["direction"]


@pytest.mark.slow
def test_levels_too_coarse_for_the_ranks_is_one_line():
    got = mpirun(4, OFFICE, "--start", 3, 3, "--goal", 90, 60, "--solver", "rbgs",
                 "--levels", 6, "--decomposition", "blocks")
    assert got.returncode == 1
    assert "level" in got.stderr and "Traceback" not in got.stderr
    assert len(got.stderr.strip().splitlines()) == 1, got.stderr
