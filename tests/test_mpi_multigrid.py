"""Multigrid under mpiexec (``multigrid/distributed.py``, ``part.py``): on strips at P = 2, 3, 4 and
on blocks (1x2, 1x3, and 2x2 at P = 5) the field of the one-process multigrid cycles
within the tolerance (not bit for bit: the flow pass runs per part), descent from every
connected cell, the default solver on strips and blocks, several anytime levels at once,
and a one-line error where a grid cannot be cut into whole 2x2 blocks.

The commands run as ``python -m harmonic_mpi.cli.plan`` with this tree first on the
path, so that they test this tree whatever harmonic-plan is installed."""
import json
import os
import re
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import OFFICE, ROOT, largest_component_cell, tool
from harmonic_mpi.maps import load_map
from harmonic_mpi.maps.synthetic import rooms, serpentine, serpentine_ends
from harmonic_mpi.paths import stuck_cells
from harmonic_mpi.problem import Problem
from harmonic_mpi.solvers import solve_multigrid

MPIEXEC = tool("mpiexec")
pytestmark = pytest.mark.skipif(not MPIEXEC, reason="mpiexec is missing")
PLAN = [sys.executable, "-m", "harmonic_mpi.cli.plan"]
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}


def plan(*args, p=None, timeout=240):
    cmd = ([MPIEXEC, "-n", str(p)] if p else []) + PLAN + [str(a) for a in args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=ENV)


def _map(name, tmp_path):
    """(map file, blocked, start, goal)."""
    if name == "office":
        return OFFICE, load_map(OFFICE).blocked, (3, 3), (90, 60)
    if name == "rooms":
        b = rooms(160, room=40, door=5, seed=3)
        start, goal = largest_component_cell(b, 1), largest_component_cell(b, 2)
    else:
        b = serpentine(61, 80, 3)
        start, goal = serpentine_ends(61, 80, 3)
    path = tmp_path / f"{name}.npy"
    np.save(path, b.astype(np.uint8))
    return path, b, start, goal


def _same_field(tmp_path, name, layouts):
    """Each (P, options) against the one-process cycles: converged, the same reach,
    within 10 tol, descent from every cell; boundaries on even rows and columns."""
    path, blocked, start, goal = _map(name, tmp_path)
    tol = 1e-7
    common = [path, "--start", *start, "--goal", *goal, "--tol", tol, "--format", "json"]
    problem = Problem.build(blocked, [goal])
    # the one-process cycles (harmonic-plan would solve these small grids directly)
    ref = solve_multigrid(problem, tol=tol, direct_below=0)
    assert ref.converged and ref.solver == "multigrid"
    want = ref.log_v
    fin = np.isfinite(want)
    for p, extra in layouts:
        what = f"P={p} {' '.join(map(str, extra))}"
        f = tmp_path / f"p{p}.npy"
        got = plan(*common, *extra, "--save-field", f, p=p)      # multigrid: the default here
        assert got.returncode == 0, got.stderr
        out = json.loads(got.stdout)
        assert out["solver"] == "multigrid" and out["converged"], out
        dec = out["decomposition"]
        dims = [int(v) for v in extra[-2:]] if extra else [p - 1, 1]
        assert dec["dims"] == dims, (what, dec)
        assert all(a % 2 == 0 for a, _ in dec["rows"] + dec["cols"]), (what, dec)
        assert 0.0 <= out["timing"]["coarse_fraction"] <= 1.0
        field = np.load(f)
        assert np.array_equal(np.isfinite(field), fin), f"{what}: reach differs"
        if p == 2:        # one slave holds the grid: the one-process cycles, bit for bit
            assert np.array_equal(field, want), f"{what}: field differs"
        # measured: 1e-10 relative at P = 3 (a residual of tol allows more: a margin)
        err = (np.abs(field[fin] - want[fin]) / np.maximum(1.0, np.abs(want[fin]))).max()
        assert err < 10 * tol, f"{what}: off by {err:.2e} (relative)"
        assert not stuck_cells(problem, field).any(), f"{what}: some cell does not descend"


BLOCKS = ["--decomposition", "blocks", "--blocks"]


@pytest.mark.slow                      # three MPI jobs on a 256^2 map, ~20 s
def test_coarse_levels_relaxed_on_the_slaves_give_the_one_process_field(tmp_path):
    """A map whose first coarse levels hold more than DISTRIBUTE_ABOVE nodes a part:
    two of them are relaxed on two slaves (ghost nodes swapped, the cuts on multiples
    of 8, level 3 gathered), one on three (level 2: 4432 nodes, under 3 x 2048), and
    the field is the one-process field within tol, in as many cycles, with descent
    from every cell."""
    from harmonic_mpi.maps.synthetic import narrow_rooms
    blocked = narrow_rooms(256, seed=1)
    path = tmp_path / "narrow.npy"
    np.save(path, blocked.astype(np.uint8))
    tol = 1e-7
    problem = Problem.build(blocked, [(255, 255)])
    ref = solve_multigrid(problem, tol=tol, direct_below=0)
    fin = np.isfinite(ref.log_v)
    for p, extra, relaxed in ((3, [], 2), (4, [], 1), (3, BLOCKS + [1, 2], 2)):
        f = tmp_path / f"p{p}{len(extra)}.npy"
        got = plan(path, "--start", 0, 0, "--goal", 255, 255, "--tol", tol, "--format", "json",
                   "--save-field", f, *extra, p=p)
        assert got.returncode == 0, got.stderr
        out = json.loads(got.stdout)
        dec = out["decomposition"]
        assert dec["relaxed_levels"] == relaxed, dec
        assert all(a % 2 ** (relaxed + 1) == 0 for a, _ in dec["rows"] + dec["cols"]), dec
        assert out["converged"] and abs(out["sweeps"] - ref.sweeps) <= 1, (out["sweeps"], ref.sweeps)
        field = np.load(f)
        assert np.array_equal(np.isfinite(field), fin)
        err = (np.abs(field[fin] - ref.log_v[fin]) / np.maximum(1.0, np.abs(ref.log_v[fin]))).max()
        assert err < 10 * tol, f"P={p} {extra}: off by {err:.2e}"
        assert not stuck_cells(problem, field).any()


@pytest.mark.slow                      # five MPI jobs, ~45 s on two busy cores
@pytest.mark.parametrize("name", ["office", "rooms", "serpentine"])
def test_same_field_as_one_process(tmp_path, name):
    _same_field(tmp_path, name, [(2, []), (3, []), (4, []),
                                 (3, BLOCKS + [1, 2]), (4, BLOCKS + [1, 3])])


@pytest.mark.slow                      # five ranks on two cores: ~10 s a map
@pytest.mark.parametrize("name", ["office", "serpentine"])
def test_same_field_on_a_2x2_block_grid(tmp_path, name):
    """The one case with neighbours across a corner (and a block's nodes in two
    runs of the global numbering per block row): four slaves, 2x2."""
    _same_field(tmp_path, name, [(5, BLOCKS + [2, 2])])


def test_strips_on_even_rows():
    from harmonic_mpi.mpi.decomposition import Decomposition
    active = np.ones((61, 10), dtype=bool)
    active[:20] = False                       # the work is in the lower rows
    dec = Decomposition.strips(active, 3, even=True)
    rows = dec.row_ranges
    assert rows[0][0] == 0 and rows[-1][1] == 61 and all(a % 2 == 0 for a, _ in rows)
    assert all(b == a2 for (_, b), (a2, _) in zip(rows, rows[1:]))
    work = [active[a:b].sum() for a, b in rows]
    assert max(work) - min(work) <= 2 * 10   # balanced to a row pair
    with pytest.raises(ValueError, match="row pairs"):
        Decomposition.strips(active, 32, even=True)


@pytest.mark.slow
def test_blocks_need_whole_column_pairs(tmp_path):
    """Two columns hold one column pair: two block columns cannot split it."""
    path = tmp_path / "narrow.npy"
    np.save(path, np.zeros((40, 2), dtype=np.uint8))
    got = plan(path, "--start", 0, 0, "--goal", 1, 39, "--decomposition", "blocks",
               "--blocks", 1, 2, p=3)
    assert got.returncode == 1
    lines = got.stderr.strip().splitlines()
    assert len(lines) == 1 and "whole column pairs" in lines[0], got.stderr
    assert "Traceback" not in got.stderr


@pytest.mark.slow
def test_several_levels_each_converge_to_the_one_process_field(tmp_path):
    """--levels 3 under mpiexec: every level runs its own hierarchy on the slaves'
    strips (multigrid: the default); the finest is the one-process field."""
    tol = 1e-7
    f = tmp_path / "fine.npy"
    got = plan(OFFICE, "--start", 3, 3, "--goal", 90, 60, "--levels", 3, "--tol", tol,
               "--format", "json", "--save-field", f, p=3)
    assert got.returncode == 0, got.stderr
    out = json.loads(got.stdout)
    assert out["solver"] == "multigrid" and out["arrived"], out
    assert [lv["factor"] for lv in out["levels"]] == [1, 2, 4]
    assert all(lv["converged"] for lv in out["levels"]), out["levels"]
    # coarsest first: a slave cycles a level only once the coarser ones are done, so
    # level 2 is done well before level 0 (cycled side by side, all three finish
    # within a few cycles of each other: level 2 took 0.99 of level 0's time)
    done = [lv["seconds"] for lv in out["levels"]]
    assert done[0] > done[1] > done[2] and done[2] < 0.6 * done[0], done
    want = solve_multigrid(Problem.build(load_map(OFFICE).blocked, [(90, 60)]), tol=tol,
                           direct_below=0).log_v
    field = np.load(f)
    fin = np.isfinite(want)
    assert np.array_equal(np.isfinite(field), fin)
    err = (np.abs(field[fin] - want[fin]) / np.maximum(1.0, np.abs(want[fin]))).max()
    assert err < 10 * tol, f"off by {err:.2e} (relative)"


@pytest.mark.slow
def test_blocks_default_to_multigrid_and_keep_sor():
    common = [OFFICE, "--start", 3, 3, "--goal", 90, 60, "--decomposition", "blocks",
              "--blocks", 1, 2, "--format", "json"]
    got = plan(*common, p=3)
    assert got.returncode == 0, got.stderr
    out = json.loads(got.stdout)
    assert out["solver"] == "multigrid" and out["converged"], out
    assert out["decomposition"]["dims"] == [1, 2] and out["timing"]["coarse_fraction"] > 0
    got = plan(*common, "--solver", "sor", p=3)
    assert got.returncode == 0, got.stderr
    out = json.loads(got.stdout)
    assert out["solver"] == "sor" and out["converged"] and out["timing"]["coarse_fraction"] == 0


@pytest.mark.slow
@pytest.mark.parametrize("kind,extra", [("die", []), ("hang", []),
                                        ("die", ["--decomposition", "blocks", "--blocks", 1, 3])])
def test_lost_slave_ends_the_job_naming_it(kind, extra):
    """Rank 2 (a strip or block between the coarse rank 1 and rank 3) is lost in
    cycle 3: the coarse rank's gather, or a neighbour's halo, names it within the
    deadline."""
    t = time.monotonic()
    env = {**ENV, "HARMONIC_MPI_FAULT": f"{kind}:2:3"}
    cmd = [MPIEXEC, "-n", "4"] + PLAN + [str(a) for a in (OFFICE, "--start", 3, 3, "--goal", 90, 60,
                                                          "--tol", 0, "--mpi-timeout", 3, *extra)]
    got = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env)
    assert got.returncode != 0
    assert "lost rank 2" in got.stderr, got.stderr
    assert time.monotonic() - t < 60


_DROP = r"""
import sys
import numpy as np
from mpi4py import MPI
from harmonic_mpi.maps.synthetic import rooms
from harmonic_mpi.mpi.decomposition import Decomposition
from harmonic_mpi.mpi.guard import wait
from harmonic_mpi.mpi.tags import TAG_MG_HEAD
from harmonic_mpi.multigrid.distributed import HEAD, decompose, master_parts, master_sends, take_part
from harmonic_mpi.multigrid.hierarchy import build
from harmonic_mpi.multigrid.replan import moved_shape
from harmonic_mpi.problem import Problem

comm = MPI.COMM_WORLD
b = rooms(256, seed=2)
free = np.argwhere(~b)
p = Problem.build(b, [tuple(int(v) for v in free[-1][::-1])])
levels = build(p.links_p)
active = p.links_p[1:-1, 1:-1] != 0
first, d = decompose(lambda a: Decomposition.strips(active, 2, align=a), levels)
step = 2 ** (d + 1)
cut = first.row_ranges[0][1] + 2 * step                 # the move: part 0 takes two blocks more
moved = Decomposition(first.shape, first.dims, [(0, cut), (cut, 256)], first.col_ranges)
depth = 2
if comm.rank == 0:
    prepared = master_parts(p, moved, depth, levels, d)
    reqs = master_sends(comm, prepared, [0, 1])
    after = np.full(HEAD, 42, dtype=np.int64)      # what comes next must match next
    reqs += [comm.Isend(after, dest=r, tag=TAG_MG_HEAD) for r in (1, 2)]
    wait(reqs, 60, "sends")
else:
    s = comm.rank - 1
    old = first.block(p.links_p, s, depth).shape
    shape = moved_shape(old, first.row_ranges[s], moved.row_ranges[s])
    assert shape == moved.block(p.links_p, s, depth).shape, (shape, old)
    take_part(comm, shape, s, wait, 60)
    got = np.zeros(HEAD, dtype=np.int64)
    wait([comm.Irecv(got, source=0, tag=TAG_MG_HEAD)], 60, "the next message")
    assert (got == 42).all(), got
    print(f"part {s}: drained {d} relaxed levels, next message matched", flush=True)
"""


@pytest.mark.slow
def test_a_dropped_move_takes_every_message_rank_0_sent_for_it():
    """A multigrid move the next window does not confirm is dropped (``Move.drop``):
    each part receives what rank 0 sent for the new cuts, plans and coarse levels
    included, and lets it go, so that the next message on the same tags is the next
    one sent, not a leftover of the move."""
    r = subprocess.run([MPIEXEC, "-n", "3", sys.executable, "-c", _DROP], capture_output=True,
                       text=True, timeout=120, env=ENV)
    assert r.returncode == 0, r.stderr[-2000:]
    # mpiexec forwards the ranks' output in chunks: two lines can come joined
    got = re.findall(r"part (\d): drained (\d+) relaxed levels, next message matched", r.stdout)
    assert sorted(p for p, _ in got) == ["0", "1"], r.stdout
    assert all(int(d) > 0 for _, d in got), r.stdout    # the relaxed levels' plans were in the move
