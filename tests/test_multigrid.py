"""The multigrid solver: exact where a closed form exists, descent from every cell on
every map it is given, the same field as the direct solve, and fallbacks that keep
a solve alive when a solver gives up."""
import math

import numpy as np
import pytest

from harmonic_mpi.kernels import backend
from harmonic_mpi.field import ExtField
from harmonic_mpi.maps import load_map
from harmonic_mpi.maps.synthetic import rooms, serpentine, serpentine_ends
from harmonic_mpi.multigrid import Multigrid, Options
from harmonic_mpi.multigrid import hierarchy
from harmonic_mpi.paths import stuck_cells
from harmonic_mpi.problem import Problem
from harmonic_mpi.solvers import solve
from conftest import MOVINGAI_DIR, NO_REAL_MAPS, largest_component_cell, pinch_map, real_maps

ACOSH = math.acosh(2.5)      # the nine-point kernel's decay a cell in a one-cell corridor


def _serpentine_problem(h, w, pitch):
    b = serpentine(h, w, pitch)
    _, end = serpentine_ends(h, w, pitch)
    return Problem.build(b, [end])


def _path_order(problem, start):
    """The corridor's cells from ``start`` along its one path (a chain: no branches)."""
    free = ~problem.blocked
    order, seen = [start], {start}
    while True:
        x, y = order[-1]
        nxt = [(x + dx, y + dy) for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1))
               if 0 <= x + dx < free.shape[1] and 0 <= y + dy < free.shape[0]
               and free[y + dy, x + dx] and (x + dx, y + dy) not in seen]
        if not nxt:
            return order
        order.append(nxt[0])
        seen.add(nxt[0])


@pytest.mark.parametrize("h, w, pitch", [(61, 97, 2), (97, 61, 3), (129, 128, 4), (257, 256, 5),
                                         (513, 512, 3)])
def test_serpentine_matches_the_closed_form(h, w, pitch):
    """A one-cell corridor of L cells from a goal to a dead end holds
    V_i = sinh((L + 1 - i) a) / sinh((L + 1) a) exactly; the solver keeps every cell's
    relative accuracy down to V = e^-60000 and below."""
    p = _serpentine_problem(h, w, pitch)
    r = solve(p, "multigrid", tol=1e-9, direct_below=0)
    assert r.solver == "multigrid" and r.converged and not r.notes
    goal = tuple(int(v) for v in serpentine_ends(h, w, pitch)[1])
    cells = _path_order(p, goal)[1:]
    n = len(cells)
    i = np.arange(1, n + 1)
    # log sinh(x) = x + log1p(-e^-2x) - log 2, exact for the large x met here
    lsinh = lambda x: x + np.log1p(-np.exp(-2 * x)) - math.log(2)   # noqa: E731
    exact = lsinh((n + 1 - i) * ACOSH) - lsinh((n + 1) * ACOSH)
    got = np.array([r.log_v[y, x] for x, y in cells])
    # a residual of 1e-9 a cell accumulates along the chain: bound it relative to log V
    assert np.abs(got - exact).max() <= 1e-7 * n + 1e-9
    assert not stuck_cells(p, r.log_v).any()
    if h >= 257:
        assert got.min() < -10_000


def test_big_serpentine_descends_far_below_float_range():
    p = _serpentine_problem(513, 512, 2)
    r = solve(p, "multigrid", direct_below=0)
    assert r.converged and r.residual < 1e-6
    assert r.log_v[np.isfinite(r.log_v)].min() < -100_000
    assert not stuck_cells(p, r.log_v).any()
    assert np.array_equal(np.isfinite(r.log_v), p.reach)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("kernel", [9, 5])
def test_random_pinch_maps(seed, kernel):
    b = pinch_map(64, seed=seed)
    p = Problem.build(b, [largest_component_cell(b, seed)], kernel=kernel)
    r = solve(p, "multigrid", tol=1e-9, direct_below=0)
    assert r.solver == "multigrid" and r.converged
    assert not stuck_cells(p, r.log_v).any()
    assert np.array_equal(np.isfinite(r.log_v), p.reach)
    ref = solve(p, "direct", tol=1e-12).log_v
    fin = p.reach
    assert np.abs(r.log_v[fin] - ref[fin]).max() < 1e-5


@pytest.mark.skipif(not MOVINGAI_DIR.is_dir(), reason=NO_REAL_MAPS)
@pytest.mark.parametrize("path", real_maps(), ids=lambda p: p.stem)
def test_every_shared_map_descends_everywhere(path):
    b = load_map(path).blocked
    p = Problem.build(b, [largest_component_cell(b)])
    r = solve(p, "multigrid", direct_below=0)
    assert r.solver == "multigrid" and r.converged and r.residual < 1e-6
    assert not stuck_cells(p, r.log_v).any()
    assert np.array_equal(np.isfinite(r.log_v), p.reach)


def test_rooms_agree_with_the_direct_solve():
    b = rooms(256, seed=3)
    p = Problem.build(b, [largest_component_cell(b)])
    a = solve(p, "multigrid", tol=1e-10, direct_below=0)
    d = solve(p, "direct", tol=1e-12)
    fin = p.reach
    assert a.converged and a.sweeps < 40
    assert np.abs(a.log_v[fin] - d.log_v[fin]).max() < 1e-6


def test_numpy_and_numba_fine_kernels_give_one_field():
    b = pinch_map(40, seed=1)
    p = Problem.build(b, [largest_component_cell(b)])
    a = solve(p, "multigrid", backend="numba", direct_below=0)
    c = solve(p, "multigrid", backend="numpy", direct_below=0)
    assert a.sweeps == c.sweeps
    fin = p.reach
    assert np.abs(a.log_v[fin] - c.log_v[fin]).max() < 1e-12


def test_an_exact_field_is_a_fixed_point():
    """At the solution every coarse equation holds with factor 1: a cycle leaves the
    field where it is."""
    b = rooms(128, seed=1)
    p = Problem.build(b, [largest_component_cell(b)])
    exact = solve(p, "direct", tol=1e-13).log_v
    fld = ExtField.from_log(exact)
    mg = Multigrid(p, backend("numba"), Options())
    mg.set_order(fld)
    mg.cycle(fld)
    fin = p.reach
    assert np.abs(fld.to_log()[fin] - exact[fin]).max() < 1e-11


def test_a_wall_through_a_block_splits_its_node():
    """Two corridors one wall apart share 2x2 blocks but not nodes: their potentials
    may be e^300 apart, and one factor for both would be wrong for one of them."""
    b = np.ones((4, 8), dtype=bool)
    b[0, :] = False                       # corridor on row 0
    b[2, :] = False                       # corridor on row 2 ...
    b[0:3, 7] = False                     # ... joined at the east end
    b[1, 7] = False
    p = Problem.build(b, [(0, 0)])
    levels = hierarchy.build(p.links_p, coarsest=1)
    agg = levels[0].agg.reshape(p.links_p.shape)[1:-1, 1:-1]
    # rows 0 and 1 form block row 0, rows 2 and 3 block row 1: row 0 alone
    assert set(agg[0, 1:6]).isdisjoint(agg[2, 1:6])
    # a coarse level's nodes are parts joined inside their block
    for lv in levels:
        assert (np.diff(lv.mptr) > 0).all()


def test_the_hierarchy_built_on_threads_is_the_one_built_on_one(monkeypatch):
    """The level-1 rows, slots and transposes are built in runs of nodes on threads
    (each with its own marker); every array must be the one-thread build's, bit for
    bit, whatever the runs' cuts."""
    b = rooms(160, seed=3)
    p = Problem.build(b, [largest_component_cell(b)])
    one = hierarchy.build(p.links_p, 2, 4)
    monkeypatch.setattr(hierarchy, "RUN_MIN", 97)
    monkeypatch.setattr(hierarchy, "_cores", lambda: 3)
    assert len(hierarchy._ranges(one[0].n)) == 3
    many = hierarchy.build(p.links_p, 2, 4)
    assert len(many) == len(one) > 2
    for a, c in zip(one, many):
        for f in ("n", "indptr", "indices", "members", "mptr", "slots", "agg", "leaks", "tpos"):
            u, v = getattr(a, f), getattr(c, f)
            assert (u is None) == (v is None), f
            if u is not None:
                assert np.array_equal(u, v) and np.asarray(u).dtype == np.asarray(v).dtype, f


def test_a_solver_that_gives_up_falls_back_with_a_note():
    b = rooms(128, seed=2)
    p = Problem.build(b, [largest_component_cell(b)])
    r = solve(p, "multigrid", max_sweeps=1, direct_below=0)
    assert r.converged and r.solver == "direct"
    assert len(r.notes) == 1 and r.notes[0].startswith("multigrid: residual")
    assert "after 1 cycles" in r.notes[0]


def test_a_small_grid_is_its_own_coarsest_level():
    b = rooms(128, seed=2)
    p = Problem.build(b, [largest_component_cell(b)])
    r = solve(p, "multigrid")
    assert r.converged and r.solver == "direct"
    assert r.notes and "solved directly" in r.notes[0]
    cycled = solve(p, "multigrid", direct_below=0)
    assert cycled.solver == "multigrid" and not cycled.notes
    assert np.abs(r.log_v[p.reach] - cycled.log_v[p.reach]).max() < 1e-5


def test_the_clock_takes_every_level_and_phase_and_changes_no_bit():
    """A solve with a ``CycleClock`` gives the same field, bit for bit, as one
    without; its rows name every level's phases, the W-cycle visits each coarse
    level twice as often as the one above it, and the rows add up to less than the
    solve's seconds (the convergence tests between cycles are not in them)."""
    from harmonic_mpi.multigrid import CycleClock
    b = rooms(128, room=24, door=3, seed=3)
    cell = largest_component_cell(b)
    p = Problem.build(b, [cell])
    plain = solve(p, "multigrid", tol=1e-6, direct_below=0)
    clock = CycleClock()
    timed = solve(p, "multigrid", tol=1e-6, direct_below=0, clock=clock)
    assert np.array_equal(plain.log_v, timed.log_v) and timed.sweeps == plain.sweeps
    rows = {(r["level"], r["phase"]): r for r in clock.rows()}
    cycles = timed.sweeps
    for phase in ("smooth", "restrict", "prolong"):
        assert rows[0, phase]["calls"] == cycles
    for phase in ("estimate", "hierarchy", "order"):
        assert rows["setup", phase]["calls"] == 1
    depth = max(lv for lv, _ in rows if lv != "setup")
    assert depth >= 3
    for k in range(1, depth):
        assert rows[k, "build"]["calls"] == rows[k, "correct"]["calls"] == cycles * 2 ** (k - 1)
        assert rows[k, "relax"]["calls"] == 2 * rows[k, "build"]["calls"]
    assert rows[depth, "solve"]["calls"] == cycles * 2 ** (depth - 1)
    assert 0 < clock.total(setup=False) < clock.total() < timed.seconds


OUT_OF_MEMORY = """
import json, resource, numpy as np
from harmonic_mpi.maps.synthetic import rooms
from harmonic_mpi.problem import Problem
from harmonic_mpi.solvers import solve
tiny = Problem.build(np.zeros((40, 40), dtype=bool), [(0, 0)])
solve(tiny, "direct"); solve(tiny, "multigrid", direct_below=0)      # imports and kernels loaded
b = rooms(1024, seed=0)
free = np.argwhere(~b)
p = Problem.build(b, [tuple(int(v) for v in free[-1][::-1])])
vm = int(open("/proc/self/status").read().split("VmSize:")[1].split()[0]) * 1024
resource.setrlimit(resource.RLIMIT_AS, (vm + (EXTRA << 20), resource.RLIM_INFINITY))
res = solve(p, "direct")
print(json.dumps({"solver": res.solver, "converged": res.converged, "notes": res.notes}))
"""


@pytest.mark.slow                      # a 1024^2 LU that cannot fit, then the cycles: ~15 s
@pytest.mark.parametrize("extra_mib", [350, 700])
def test_a_direct_solve_out_of_memory_falls_back_to_the_cycles_with_a_note(extra_mib):
    """Issue 21: ``--solver direct`` at 4096^2 died with SuperLU's MemoryError.  Here a
    real one: the process may grow by only ``extra_mib`` MiB (RLIMIT_AS), far less
    than the LU of a million cells needs and enough for the cycles.  Wherever the
    limit bites (numpy's MemoryError, or SuperLU's own "SUPERLU_MALLOC fails", a
    RuntimeError, which the first run at 700 MiB met), it is one note, and the
    multigrid fallback solves the map."""
    import json
    import subprocess
    import sys
    code = OUT_OF_MEMORY.replace("EXTRA", str(extra_mib))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["solver"] == "multigrid" and out["converged"], out
    assert out["notes"] == ["direct: the sparse LU of 1006547 relaxing cells needs more memory "
                            "than this process may use"], out["notes"]


def test_work_side_by_side_goes_to_the_caller_where_a_thread_cannot_start():
    """``threads.side_by_side``: each item once, in order, on threads; where none can
    start it all runs on the calling thread; the first error is raised."""
    import threading
    from harmonic_mpi.multigrid.threads import side_by_side
    seen = []

    def square(k):
        seen.append((k, threading.current_thread().name))   # idents are reused
        return k * k
    assert side_by_side(square, range(7), 3) == [k * k for k in range(7)]
    assert sorted(k for k, _ in seen) == list(range(7)) and len({t for _, t in seen}) == 3
    assert side_by_side(square, [5], 3) == [25] and side_by_side(square, [], 3) == []
    with pytest.raises(ZeroDivisionError):
        side_by_side(lambda k: 1 / (k - 4), range(7), 3)


THREADLESS = """
import json, resource, threading, numpy as np
from harmonic_mpi.maps.synthetic import rooms
from harmonic_mpi.multigrid import hierarchy
from harmonic_mpi.multigrid.threads import side_by_side
from harmonic_mpi.problem import Problem
from harmonic_mpi.solvers import solve
b = rooms(1024, seed=0)
free = np.argwhere(~b)
p = Problem.build(b, [tuple(int(v) for v in free[-1][::-1])])
runs = len(hierarchy._ranges(int((~b).sum()) // 4))
threaded = solve(p, "multigrid", direct_below=0)
threading.stack_size(1 << 30)          # a thread now asks for 1 GiB of address space
vm = int(open("/proc/self/status").read().split("VmSize:")[1].split()[0]) * 1024
resource.setrlimit(resource.RLIMIT_AS, (vm + (512 << 20), resource.RLIM_INFINITY))
try:
    threading.Thread(target=lambda: None).start()
    can = True
except RuntimeError:
    can = False
who = side_by_side(lambda k: threading.get_ident(), range(4), 4)
held = solve(p, "multigrid", direct_below=0)
print(json.dumps({"runs": runs, "thread_started": can, "main": who == [threading.get_ident()] * 4,
                  "solver": held.solver, "notes": held.notes,
                  "same": bool(np.array_equal(threaded.log_v, held.log_v, equal_nan=True))}))
"""


@pytest.mark.slow                      # two multigrid solves of a 1024^2 map: ~10 s
def test_multigrid_where_no_thread_can_start_solves_the_same_field():
    """Run AZ: under an address-space limit the set-up's threads could not start, and
    multigrid failed over to SOR ("can't start new thread").  Now the set-up's work
    stays on the calling thread, and the field is the same bits."""
    import json
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-c", THREADLESS], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    if out["runs"] < 2:
        pytest.skip("one usable core: the multigrid set-up runs on no thread of its own")
    assert not out["thread_started"] and out["main"], out      # the limit bites
    assert out["solver"] == "multigrid" and out["notes"] == [] and out["same"], out
