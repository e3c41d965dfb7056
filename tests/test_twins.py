"""numba's twins (``harmonic_mpi.jit.without_numba``): each gives its compiled
function's answer, and a plan that one LU serves runs without loading numba."""
import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import MOVINGAI_DIR, OFFICE
from harmonic_mpi import api
from harmonic_mpi.direct import _assemble
from harmonic_mpi.estimate import _weighted_geodesic, chamfer, corridor
from harmonic_mpi.jit import without_numba
from harmonic_mpi.maps import load_map
from harmonic_mpi.maps.synthetic import rooms
from harmonic_mpi.problem import Problem, _flood_moves, _move_bits, _padded
from harmonic_mpi.solver_limits import DIRECT_BELOW, direct_serves


def _grids():
    rng = np.random.default_rng(7)
    yield "office", load_map(OFFICE).blocked
    yield "random", rng.random((41, 57)) < 0.3
    yield "rooms", rooms(96, room=32, door=4, seed=2)
    yield "open", np.zeros((6, 9), dtype=bool)
    yield "walls", np.ones((3, 4), dtype=bool)


def _goal(blocked):
    ys, xs = np.nonzero(~blocked)
    return (int(xs[-1]), int(ys[-1])) if len(xs) else None


@pytest.mark.parametrize("name, blocked", list(_grids()))
def test_each_twin_gives_its_compiled_function_s_answer(name, blocked):
    free_p = _padded(~blocked)
    moves = _move_bits(free_p)
    assert np.array_equal(_move_bits.twin(free_p), moves)
    d = chamfer(blocked)
    twin = chamfer.twin(blocked)
    # the twin sums a row's run of ones at once: its last bit may differ
    assert np.array_equal(np.isfinite(twin), np.isfinite(d)) and np.allclose(twin, d, rtol=1e-13, atol=0)
    goal = _goal(blocked)
    if goal is None:
        return
    seeds = np.zeros(blocked.shape, dtype=bool)
    seeds[goal[1], goal[0]] = True
    assert np.array_equal(_flood_moves.twin(moves, seeds), _flood_moves(moves, seeds))
    rate = np.pi / (2.0 * np.maximum(d, 1.0))
    geo, geo_twin = _weighted_geodesic(rate, moves, seeds), _weighted_geodesic.twin(rate, moves, seeds)
    assert np.array_equal(np.isinf(geo), np.isinf(geo_twin))
    assert np.allclose(geo_twin[np.isfinite(geo)], geo[np.isfinite(geo)], rtol=1e-12, atol=0)
    p = Problem.build(blocked, [goal])
    links = p.links_p
    ai, aj = np.nonzero(links)
    index = np.full(links.shape, -1, dtype=np.int64)
    index[ai, aj] = np.arange(len(ai))
    phi_p = np.full(links.shape, -np.inf)
    phi_p[1:-1, 1:-1] = corridor(p)
    args = (links, phi_p, index, *p.weights, len(ai))
    (*layout_twin, data_twin, rhs_twin) = _assemble.twin(*args)
    (*layout, data, rhs) = _assemble(*args)
    for got, want in zip(layout_twin, layout):              # indptr, indices: the same
        assert got.dtype == want.dtype and np.array_equal(got, want)
    # the values to their last bits but exp's: on an AVX-512 machine numpy's exp is its
    # own SIMD one, up to 1 ulp from libm's, which numba calls (run BF: 2 ulp of -w exp)
    for got, want in ((data_twin, data), (rhs_twin, rhs)):
        assert got.dtype == want.dtype and np.allclose(got, want, rtol=4 * np.finfo(float).eps, atol=0)


def test_a_plan_without_numba_is_the_compiled_plan():
    grid = load_map(OFFICE)
    with without_numba():
        quick = api.plan(grid, (3, 3), (90, 60), solver="direct")
    slow = api.plan(grid, (3, 3), (90, 60), solver="direct")
    assert quick.path == slow.path and len(quick.smooth_path) == len(slow.smooth_path)
    assert np.allclose(np.array(quick.smooth_path), np.array(slow.smooth_path), rtol=0, atol=1e-9)
    open_ = np.isfinite(slow.log_v)
    assert np.array_equal(np.isfinite(quick.log_v), open_)
    assert np.allclose(quick.log_v[open_], slow.log_v[open_], rtol=1e-10, atol=1e-12)


def test_only_a_grid_one_lu_serves_runs_without_numba():
    small = np.zeros((200, 300), dtype=bool)              # 60,000 free cells
    assert direct_serves(small, "multigrid") and direct_serves(small, "direct")
    assert not direct_serves(small, "sor")
    big = np.zeros((201, 300), dtype=bool)
    assert np.count_nonzero(~big) > DIRECT_BELOW and not direct_serves(big, "multigrid")


@pytest.mark.parametrize("how", ["cli", "api"])
def test_a_small_plan_loads_neither_numba_nor_pillow(how, tmp_path):
    path = MOVINGAI_DIR / "Berlin_1_256.map"
    if not path.exists():
        pytest.skip(f"real Moving AI maps not found at {MOVINGAI_DIR} (shared/ beside the repo is absent)")
    if how == "cli":
        code = ("import sys; from harmonic_mpi.cli.plan import main; sys.argv = ['harmonic-plan', "
                f"{str(path)!r}, '--start', '0', '0', '--goal', '255', '255']\n"
                "try:\n    main()\nexcept SystemExit as e:\n    assert e.code in (0, None), e.code\n"
                "print(sorted(m for m in ('numba', 'PIL', 'matplotlib') if m in sys.modules), file=sys.stderr)")
    else:
        code = ("import sys, json, harmonic_mpi as h; p = h.plan(h.load_map(" f"{str(path)!r}" "), (0, 0), "
                "(255, 255)); print(json.dumps({'arrived': p.arrived, 'length': p.length}))\n"
                "print(sorted(m for m in ('numba', 'PIL', 'matplotlib') if m in sys.modules), file=sys.stderr)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.strip().splitlines()[-1] == "[]", proc.stderr
    out = json.loads(proc.stdout)
    assert out["arrived"] and out["length"] > 300
