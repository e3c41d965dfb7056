"""Load balancing across unequal hosts (harmonic_mpi/mpi/balance.py, docs/mpi.md):
the split in proportion to speeds, the cuts that move between neighbours, and real
jobs on namespace hosts whose ranks a cgroup holds to a share of a core, slow from
the start, slowed mid-run and let go again."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import ROOT, tool
from harmonic_mpi.maps.synthetic import rooms
from harmonic_mpi.mpi.balance import (MG_DRIFT, RateMeter, damp_reversals, leans_alike, move_ways,
                                      neighbour_cuts, predicted_seconds, split_shares, strip_estimate,
                                      weighted_split, worth_moving)
from harmonic_mpi.mpi.balance_trace import TRACE_ENV
from harmonic_mpi.mpi.decomposition import Decomposition

sys.path.insert(0, str(ROOT / "scripts"))
from nshosts import NsHosts, why_not  # noqa: E402

MPIEXEC, PLAN = tool("mpiexec"), tool("harmonic-plan")


def _work(weights, ranges):
    return [float(np.sum(weights[a:b])) for a, b in ranges]


def test_the_split_follows_the_speeds():
    w = np.ones(300)
    assert weighted_split(w, [1, 1, 1]) == [(0, 100), (100, 200), (200, 300)]
    assert weighted_split(w, [2, 1]) == [(0, 200), (200, 300)]
    r = weighted_split(w, [1.0, 0.5, 0.25])
    assert np.allclose(_work(w, r), [300 * 4 / 7, 300 * 2 / 7, 300 / 7], atol=1)
    # rows with no relaxing cells cost (almost) nothing: cells follow the speeds, not rows
    w = np.r_[np.zeros(50), np.ones(100), np.zeros(50)]
    (a, b), _ = weighted_split(w, [3, 1])
    assert abs(w[a:b].sum() - 75) <= 1
    # multigrid: cuts on even rows; every part keeps its rows
    assert all(a % 2 == 0 for a, _ in weighted_split(np.ones(101), [5, 1, 1], pair=True))
    assert all(b - a >= 4 for a, b in weighted_split(np.ones(40), [100, 1, 1], min_lines=4))
    # speeds that say nothing (zero, not finite) give the even split
    assert weighted_split(np.ones(10), [0, np.nan]) == [(0, 5), (5, 10)]
    with pytest.raises(ValueError, match="cannot split"):
        weighted_split(np.ones(6), [1, 1, 1], min_lines=4)


def test_strips_take_shares():
    active = np.ones((120, 30), bool)
    dec = Decomposition.strips(active, 2, shares=[2.0, 1.0])
    assert dec.row_ranges == [(0, 80), (80, 120)]
    assert Decomposition.strips(active, 2, shares=[1.0, 1.0]).row_ranges == [(0, 60), (60, 120)]
    assert all(a % 2 == 0 for a, _ in Decomposition.strips(active, 3, even=True,
                                                           shares=[1, 2, 3]).row_ranges)


def test_blocks_take_shares_by_row_and_column():
    pytest.importorskip("mpi4py")
    active = np.ones((120, 120), bool)
    even = Decomposition.blocks(active, 4, (2, 2))
    assert even.row_ranges == [(0, 60), (60, 120)] and even.col_ranges == [(0, 60), (60, 120)]
    # the slow part (row 1, column 1) at a quarter: its row and its column shrink
    dec = Decomposition.blocks(active, 4, (2, 2), shares=[1.0, 1.0, 1.0, 0.25])
    # rows: 2 : 1.25 of the cells, so 120 * 2 / 3.25 = 73.8 rows; columns alike
    assert dec.row_ranges == [(0, 74), (74, 120)] and dec.col_ranges == [(0, 74), (74, 120)]
    assert all(a % 2 == 0 for a, _ in Decomposition.blocks(active, 4, (2, 2), even=True,
                                                           shares=[1, 1, 1, 0.25]).row_ranges)


def test_moved_cuts_stay_between_neighbours():
    w = np.ones(400)
    old = [(0, 100), (100, 200), (200, 300), (300, 400)]
    new = neighbour_cuts(w, old, [100.0, 1.0, 1.0, 1.0], min_rows=4)
    # the wanted cut of part 0 is far into part 2; it stops inside part 1
    for k in range(1, len(old)):
        assert old[k - 1][0] + 4 <= new[k][0] <= old[k][1] - 4
    assert all(b - a >= 4 for a, b in new) and new[0][0] == 0 and new[-1][1] == 400
    assert [b for _, b in new[:-1]] == [a for a, _ in new[1:]]
    # two moves get where one could not: toward the speeds
    again = neighbour_cuts(w, new, [100.0, 1.0, 1.0, 1.0], min_rows=4)
    assert again[0][1] > new[0][1]


def test_a_cut_going_back_the_way_it_came_goes_half_way():
    """A quota-held host reads fast while its work fits its quota: the move back
    toward it is halved; a first move, or one that keeps its way, is whole."""
    old = [(0, 20), (20, 60), (60, 100)]
    new = [(0, 60), (60, 64), (64, 100)]                 # cut 1 up 40, cut 2 up 4
    assert damp_reversals(old, new, [0, 0]) == new
    assert damp_reversals(old, new, [1, 1]) == new
    assert damp_reversals(old, new, [-1, 1]) == [(0, 40), (40, 64), (64, 100)]
    assert damp_reversals(old, new, [-1, -1]) == [(0, 40), (40, 62), (62, 100)]
    # on whole steps only, and never less than one
    assert damp_reversals(old, new, [-1, 0], step=16)[0] == (0, 36)
    assert damp_reversals([(0, 32), (32, 64)], [(0, 48), (48, 64)], [-1], step=16)[0] == (0, 48)
    assert move_ways(old, new) == [1, 1] and move_ways(old, old) == [0, 0]


def test_multigrid_cuts_move_on_whole_blocks_of_nodes():
    """A multigrid part's cuts stay on multiples of the step (its relaxed levels'
    blocks), inside their neighbours."""
    w = np.ones(256)
    old = [(0, 128), (128, 256)]
    new = neighbour_cuts(w, old, [3.0, 1.0], min_rows=32, step=16)
    assert new[0][1] % 16 == 0 and new == [(0, 192), (192, 256)]
    assert neighbour_cuts(w, old, [1.0, 3.0], min_rows=32, step=16) == [(0, 64), (64, 256)]
    # the far end of the slow strip bounds the cut: 256 - 32, a multiple of 16
    assert neighbour_cuts(w, old, [100.0, 1.0], min_rows=32, step=16)[0][1] == 224


def test_multigrid_splits_by_the_calibration_only_where_a_move_would():
    # 15% apart (calibration noise on an even machine): even for multigrid, not for rbgs
    assert split_shares([1.15, 1.0], "multigrid") is None
    assert split_shares([1.15, 1.0], "rbgs") == [1.15, 1.0]
    # a host held to half: its slowest part 33% faster split than even, over MG_DRIFT
    assert split_shares([1.0, 0.5], "multigrid") == [1.0, 0.5]
    assert split_shares([1.0, 1.0, 0.85], "multigrid") is None      # 2.85 / (3 x 0.85) = 1.12
    assert split_shares([1.0, 1.0, 0.6], "multigrid") == [1.0, 1.0, 0.6]   # 1.44


def test_a_move_must_pay():
    w = np.ones(100)
    old = [(0, 50), (50, 100)]
    assert worth_moving(w, old, [(0, 67), (67, 100)], [2.0, 1.0])
    assert not worth_moving(w, old, [(0, 52), (52, 100)], [1.05, 1.0])     # under DRIFT
    # multigrid's bar (a move rebuilds its levels): 19% faster is not enough
    assert worth_moving(w, old, [(0, 58), (58, 100)], [1.4, 1.0])
    assert not worth_moving(w, old, [(0, 58), (58, 100)], [1.4, 1.0], drift=MG_DRIFT)
    assert not worth_moving(w, old, old, [2.0, 1.0])
    assert np.allclose(predicted_seconds(w, old, [2.0, 1.0]), [25.0, 50.0])


def test_a_multigrid_move_needs_two_windows_that_lean_alike():
    """One window's dip must not move multigrid's cuts: a move is asked only when the
    window before would have moved every cut the same way (not as far, maybe)."""
    old = [(0, 64), (64, 128)]
    down, up = [(0, 96), (96, 128)], [(0, 32), (32, 128)]
    assert leans_alike(old, down, [(0, 80), (80, 128)])
    assert not leans_alike(old, down, up)
    assert not leans_alike(old, down, old)                # the next window would not move
    three = [(0, 40), (40, 80), (80, 128)]
    assert leans_alike(three, [(0, 48), (48, 72), (72, 128)], [(0, 56), (56, 76), (76, 128)])
    assert not leans_alike(three, [(0, 48), (48, 72), (72, 128)], [(0, 48), (48, 88), (88, 128)])


def test_a_rate_is_the_process_s_over_all_its_levels():
    """A host's hold slows the process: two levels' windows both see the cells and
    relaxing seconds of both, whichever level's sweep a pause fell in."""
    fine, coarse = RateMeter(), RateMeter()
    fine.add(3000, 1.0)
    coarse.add(1000, 3.0)           # mostly waits on its neighbour: most pauses fell here
    assert fine.take() == coarse.take() == 1000.0
    fine.add(500, 1.0)              # a new window starts at the take
    assert fine.take() == 500.0


def test_one_outlying_window_moves_no_strip_cut():
    """A held host given less work than its quota runs unthrottled for a window: the
    median of three windows ignores it; two such windows in a row are followed."""
    held = [[60.0, 22.0], [61.0, 23.0], [62.0, 70.0]]
    assert strip_estimate(held).tolist() == [61.0, 23.0]
    assert strip_estimate([*held, [60.0, 68.0]]).tolist() == [61.0, 68.0]
    assert strip_estimate([[60.0, 20.0]]).tolist() == [60.0, 20.0]


def test_balance_is_an_option_with_a_one_line_error():
    bad = subprocess.run([PLAN or "harmonic-plan", str(ROOT / "harmonic_mpi" / "data" / "office.map"),
                          "--start", "3", "3", "--goal", "90", "60", "--balance", "some"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 1 and "--balance" in bad.stderr and "Traceback" not in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1


# -- real jobs on namespace hosts held to a share of a core -------------------------

WHY = why_not(MPIEXEC, PLAN)
SWEEPS = 1500
N = 512
# These tests measure the hosts' speeds, so they have the machine to themselves
# (exclusive): beside the other xdist worker's MPI jobs (up to four spinning ranks) the
# unheld hosts got well under a core, the held one stood out too little, and CI failed
# two of them; beside four busy loops one failed here, even with the hosts' cgroups
# weighing 8 tasks' worth (scripts/nshosts.py).  The held host is held hard enough
# (30%) that it stands out from what noise is left.  The benchmark holds to the
# issue's 50%.
HOLD = 0.3


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    d = tmp_path_factory.mktemp("balance")
    blocked = rooms(N, seed=1)
    np.save(d / "rooms.npy", blocked)
    free = np.argwhere(~blocked)
    start, goal = free[0][::-1], free[-1][::-1]
    args = [d / "rooms.npy", "--start", *start, "--goal", *goal, "--solver", "rbgs", "--tol", 0]
    return d, args, (~blocked).sum(axis=1)


@pytest.fixture(scope="module")
def hosts():
    if WHY:
        pytest.skip(WHY)
    with NsHosts(3) as h:
        yield h


@pytest.fixture(scope="module")
def even(hosts, scene, tmp_path_factory):
    """``even(*options, sweeps=...)``: (the JSON, the saved field) of an even split
    (``--balance none``) with those options, run once for each set of them and with
    no host held.  Its bits do not depend on the hosts' speeds (what the tests check
    is that balancing keeps them), and a held host would only pace it."""
    made = {}

    def field(*extra, sweeps=SWEEPS):
        key = (tuple(str(a) for a in extra), sweeps)
        if key not in made:
            path = tmp_path_factory.mktemp("even") / "even.npy"
            made[key] = _plan(hosts, scene, *extra, "--balance", "none", sweeps=sweeps, save=path), path
        return made[key]
    return field


def _plan(hosts, scene, *extra, sweeps=SWEEPS, save=None):
    d, args, _ = scene
    argv = [PLAN, *args, "--max-sweeps", sweeps, *extra] + (["--save-field", save] if save else [])
    got = hosts.job(3, argv, timeout=240)
    # rooms with few doors open may leave the far corner unreached in 1500 sweeps: the
    # field is what is compared, so exit status 3 (descent stalled) is accepted
    assert got.returncode in (0, 3), got.stderr
    return json.loads(got.stdout)


def _share(cells_per_row, cuts, part):
    cum = np.concatenate([[0], np.cumsum(cells_per_row)])
    return (cum[cuts[part + 1]] - cum[cuts[part]]) / cum[-1]


# The even splits the tests below compare with, (options, sweeps) as each test asks
# for them: made first, beside other tests (their bits do not depend on the hosts'
# speeds), so that the exclusive tests, during which nothing else runs, only time
BLOCKS = ["--decomposition", "blocks", "--blocks", 1, 2]
REFERENCES = [([], SWEEPS), (BLOCKS, 600), ([], 6000), (["--solver", "multigrid"], 250),
              *[(["--solver", s, "--levels", 2], 2000) for s in ("jacobi", "sor")]]


@pytest.mark.slow
def test_even_splits_cut_the_rows_in_halves_and_report_no_balance(hosts, scene, even):
    for extra, sweeps in REFERENCES:
        out, _ = even(*extra, sweeps=sweeps)
        assert "balance" not in out and out["ranks"] == 3, (extra, out)
        if extra is BLOCKS:
            assert out["decomposition"]["dims"] == [1, 2], out["decomposition"]
        else:
            assert out["decomposition"]["rows"] == [[0, N // 2], [N // 2, N]], (extra, out["decomposition"])


@pytest.mark.exclusive
@pytest.mark.slow
@pytest.mark.parametrize("mode", ["static", "dynamic"])
def test_a_host_slow_from_the_start_gets_less_and_the_field_is_the_same(hosts, scene, even, mode, tmp_path):
    slow = hosts.names[2]                            # rank 2: the second slave
    ref, ref_field = even()
    hosts.limit(slow, HOLD)
    try:
        got = _plan(hosts, scene, "--balance", mode, save=tmp_path / "bal.npy")
    finally:
        hosts.limit(slow, None)
    assert "balance" not in ref
    b = got["balance"]
    assert b["mode"] == mode and b["ranks"] == [1, 2] and got["hosts"][2] == slow
    cal = b["calibrated_rates"]
    assert cal[1] < 0.75 * cal[0], cal                # the calibration saw the held host
    assert b["shares"][1] < 0.42, b                   # even would be 0.5, the speeds say 0.23
    if mode == "static":
        assert b["repartitions"] == 0 and b["log"] == []
    # moving the work changes no value: the same bits as the even split
    assert np.array_equal(np.load(tmp_path / "bal.npy"), np.load(ref_field))


@pytest.mark.exclusive
@pytest.mark.slow
def test_multigrid_starts_even_under_dynamic_and_follows_the_calibration_under_static(hosts, scene):
    """The calibration's 0.3 s can time equal slaves far apart, so multigrid under
    ``dynamic`` starts from even cuts and leaves a slow host to its moves; under
    ``static`` the calibration is all the balance there is, and its split is kept."""
    slow = hosts.names[2]
    hosts.limit(slow, HOLD)
    try:
        got = {mode: _plan(hosts, scene, "--solver", "multigrid", "--balance", mode, sweeps=4)
               for mode in ("dynamic", "static")}
    finally:
        hosts.limit(slow, None)
    for mode, out in got.items():
        cal = out["balance"]["calibrated_rates"]
        assert cal[1] < 0.75 * cal[0], (mode, cal)        # the calibration saw the held host
    dyn = got["dynamic"]                     # four cycles: too few for a move
    assert dyn["balance"]["repartitions"] == 0, dyn["balance"]
    assert dyn["decomposition"]["rows"] == [[0, N // 2], [N // 2, N]], dyn["decomposition"]
    assert got["static"]["balance"]["shares"][1] < 0.42, got["static"]["balance"]
    assert got["static"]["decomposition"]["rows"][0][1] > N // 2


@pytest.mark.exclusive
@pytest.mark.slow
def test_blocks_follow_the_calibration(hosts, scene, even, tmp_path):
    """1x2 blocks (a grid of columns): the held host's column is narrower, the field
    the same bits; blocks never move their cuts mid-run."""
    slow = hosts.names[2]
    extra = BLOCKS
    _, ref_field = even(*extra, sweeps=600)
    hosts.limit(slow, HOLD)
    try:
        got = _plan(hosts, scene, *extra, "--balance", "dynamic", sweeps=600, save=tmp_path / "b.npy")
    finally:
        hosts.limit(slow, None)
    b = got["balance"]
    cal = b["calibrated_rates"]
    # the columns follow the calibration (whose accuracy the strips' test checks)
    assert got["decomposition"]["dims"] == [1, 2] and cal[1] < cal[0], b
    assert abs(b["shares"][1] - cal[1] / sum(cal)) < 0.03, b
    assert b["repartitions"] == 0 and b["log"] == []
    assert np.array_equal(np.load(tmp_path / "b.npy"), np.load(ref_field))


def _start_traced(hosts, argv, trace):
    """A 3-rank job whose rate windows go to ``trace`` as they are logged
    (``$HARMONIC_BALANCE_TRACE``)."""
    return hosts.start(3, argv, env={**os.environ, TRACE_ENV: str(trace)})


def _windows(trace, n, proc, timeout=240.0) -> int:
    """Wait until the job has logged ``n`` rate windows: its loop is under way, the
    start and the calibration behind it, however long they took here (run BM: the
    start took a second longer than a set-up run had measured, and the hold began
    before the loop)."""
    end, seen = time.monotonic() + timeout, 0
    while time.monotonic() < end and proc.poll() is None:
        seen = len(trace.read_text().splitlines()) if trace.exists() else 0
        if seen >= n:
            return seen
        time.sleep(0.02)
    raise AssertionError(f"the job logged {seen} rate windows of {n} (exit {proc.poll()})")


@pytest.mark.exclusive
@pytest.mark.slow
def test_a_host_slowed_mid_run_then_let_go(hosts, scene, even, tmp_path):
    _, args, cells = scene
    slow = hosts.names[2]
    argv = [PLAN, *args, "--balance", "dynamic"]
    trace = tmp_path / "windows.jsonl"
    proc = _start_traced(hosts, [*argv, "--max-sweeps", 6000, "--save-field", tmp_path / "bal.npy"], trace)
    try:
        _windows(trace, 3, proc)                      # a few rate windows into the loop
        slowed = time.time()
        hosts.limit(slow, HOLD)
        time.sleep(3.0)
        lifted = time.time()
        hosts.limit(slow, None)
        out, err = proc.communicate(timeout=180)
    finally:
        hosts.limit(slow, None)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode in (0, 3), err
    b = json.loads(out)["balance"]
    log = b["log"]
    assert log and lifted < log[-1]["unix"], "the run ended before the limit was lifted"
    before = [e for e in log if e["unix"] < slowed]
    held = [e for e in log if slowed < e["unix"] < lifted]
    after = [e for e in log if e["unix"] > lifted]
    assert before and held and after, (slowed, lifted, [e["unix"] for e in log])
    # the split the hold starts from: both hosts unheld, but not always even (in one
    # clean-clone run 0.36, the machine to itself: the start's calibration had seen the
    # host slower), so the hold's effect is measured from it, not from 0.5
    start = _share(cells, before[-1]["cuts"], 1)
    assert 0.25 < start < 0.75, [e["cuts"] for e in log]
    # slowed: moves take work off the held host (toward 0.23 from an even split; each
    # move goes at most a strip and must pay 10%); let go: a move gives some back
    low = min(_share(cells, e["cuts"], 1) for e in held)
    assert any(e["moved"] for e in held) and low < start - 0.05, (start, [e["cuts"] for e in log])
    assert any(e["moved"] for e in after) and _share(cells, after[-1]["cuts"], 1) > low + 0.04
    assert np.array_equal(np.load(tmp_path / "bal.npy"), np.load(even(sweeps=6000)[1]))


def _trace(cells, b, held=None) -> list:
    """A balance log, short enough for an assertion's message: (t, the held host's
    share, its rate over the other's, moved), the hold's start marked."""
    rows = [(round(e["t"], 2), round(_share(cells, e["cuts"], 1), 3),
             round(e["rates"][1] / max(e["rates"][0], 1.0), 2), e["moved"]) for e in b["log"]]
    return [f"held at unix {held}", *rows] if held else rows


def _held_after(hosts, argv, trace, share, timeout) -> tuple:
    """A 3-rank job whose second slave's host is held to ``share`` once the loop has
    logged its first rate window (after the calibration, so the cuts must move); its
    JSON, and the unix time of the hold."""
    proc = _start_traced(hosts, argv, trace)
    try:
        _windows(trace, 1, proc)
        hosts.limit(hosts.names[2], share)
        held = time.time()
        out, err = proc.communicate(timeout=timeout)
    finally:
        hosts.limit(hosts.names[2], None)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode in (0, 3), err
    return json.loads(out), held


@pytest.mark.exclusive
@pytest.mark.slow
@pytest.mark.parametrize("solver", ["jacobi", "sor"])
def test_moves_keep_every_solver_bit_for_bit(hosts, scene, even, solver, tmp_path):
    """Jacobi's two fields and SOR's adapted omega come through the moves unchanged;
    two levels balance each on its own.  The host is held after the calibration, so
    the cuts must move."""
    _, args, _ = scene
    extra = ["--solver", solver, "--levels", 2]
    got, held = _held_after(hosts, [PLAN, *args, *extra, "--max-sweeps", 2000, "--balance", "dynamic",
                              "--save-field", tmp_path / "b.npy"], tmp_path / "w.jsonl", 0.4, 180)
    ref, ref_field = even(*extra, sweeps=2000)
    b = got["balance"]
    # the cuts follow the hold: judged over its windows from the first move on, not
    # at the run's last one.  Near its quota the held host's rate is two-valued
    # (``balance.damp_reversals``), and one or two windows in a row read it up to 1.7x
    # the other's: a move then goes back for a window or two (0.19 to 0.61 of the
    # rows here), and in run AT the run ended on such a move, at 0.54
    during = [e for e in b["log"] if e["unix"] > held]
    first = next((i for i, e in enumerate(during) if e["moved"] > 0), None)
    assert b["repartitions"] >= 1 and first is not None, _trace(scene[2], b, held)
    shares = [_share(scene[2], e["cuts"], 1) for e in during[first:]]
    assert np.median(shares) < 0.4, _trace(scene[2], b, held)
    assert np.array_equal(np.load(tmp_path / "b.npy"), np.load(ref_field))
    assert got["sweeps"] == ref["sweeps"]
    # each level reports its own balance; the finest one is the top-level one
    assert [lv["balance"]["mode"] for lv in got["levels"]] == ["dynamic", "dynamic"]
    assert got["levels"][0]["balance"] == got["balance"] and "balance" not in ref


@pytest.mark.exclusive
@pytest.mark.slow
def test_multigrid_moves_its_cuts_between_cycles_and_keeps_the_field(hosts, scene, even, tmp_path):
    """A host held after the calibration: multigrid's parts move their cuts between
    cycles (rank 0 rebuilds their levels, ``multigrid.replan``), work leaves the
    held host, and the field is the even split's to round-off, with the same path."""
    _, args, _ = scene
    extra = ["--solver", "multigrid"]
    cycles = 250                          # tol 0: every run does the same cycles
    got, _ = _held_after(hosts, [PLAN, *args, *extra, "--max-sweeps", cycles, "--balance", "dynamic",
                              "--save-field", tmp_path / "b.npy"], tmp_path / "w.jsonl", HOLD, 240)
    ref, ref_field = even(*extra, sweeps=cycles)
    b = got["balance"]
    assert b["repartitions"] >= 1 and b["shares"][1] < 0.42, b
    assert b["moves_asked"] >= 1, b              # rank 0 built the parts' levels for it
    assert all(c % 2 ** (got["decomposition"]["relaxed_levels"] + 1) == 0
               for e in b["log"] for c in e["cuts"]), b["log"]
    field, want = np.load(tmp_path / "b.npy"), np.load(ref_field)
    open_ = np.isfinite(want)
    assert np.array_equal(np.isfinite(field), open_)
    assert np.max(np.abs(field[open_] - want[open_])) < 1e-7
    assert got["sweeps"] == ref["sweeps"] == cycles
    assert got["path"] == ref["path"]


def test_the_hosts_cgroups_and_namespaces_are_removed():
    if WHY:
        pytest.skip(WHY)
    with NsHosts(2, tag=f"hq{int(time.time()) % 100000}") as h:
        made, mount, names = h.cgroup, h.mount, list(h.names)
        h.limit(names[1], 0.25)
        assert (made / names[1]).is_dir()
    assert not made.exists() and not mount.exists()
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert not any(n in listed for n in names)
