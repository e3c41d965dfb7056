"""harmonic-planner under mpiexec: rank 0 serves, the other ranks relax the levels
(harmonic_mpi/service/mpi_engine.py, docs/service.md).  Real MPI jobs on loopback."""
from __future__ import annotations

import json
import subprocess
import sys
import time

import msgpack
import numpy as np
import pytest

from harmonic_mpi.service import protocol as P
from conftest import KERNELS_LOADED, OFFICE, tool
from test_service import WINDOWED, dealer, receive

pytestmark = pytest.mark.skipif(tool("mpiexec") is None, reason="no mpiexec on PATH or beside Python")

SERVER = [sys.executable, "-m", "harmonic_mpi.cli.serve"]
ROBOT, GOAL = (0.35, 6.05), (3.05, 4.05)          # metres on office.map at 0.1 m


def finish(p, timeout=30):
    """(stdout, stderr) of the planner ``p`` once the job ends by itself."""
    p.proc.wait(timeout=timeout)
    p.stop()
    return p.output()


def shutdown(p, c):
    """Ask for shutdown; (stdout, stderr) and the exit status must be 0."""
    c.request("shutdown")
    c.close()
    out, err = finish(p)
    assert p.proc.returncode == 0, err
    return out, err


def one_process_field(planner):
    """The converged finest field of the same scene from the one-process service."""
    p = planner(*WINDOWED)              # the same map, resolution and window
    try:
        c = p.client(timeout=5.0, retries=3)
        c.request("set_robot", x=ROBOT[0], y=ROBOT[1], theta=0.0)
        c.request("set_goal", x=GOAL[0], y=GOAL[1])
        until_converged(c)
        return P.unpack_field(c.request("get_field"))[0]
    finally:
        p.stop()


def until_converged(c, limit=60.0):
    """get_command until converged; the replies on the way."""
    replies, deadline = [], time.monotonic() + limit
    while True:
        r = c.request("get_command")
        replies.append(r)
        if r["converged"]:
            return replies
        assert time.monotonic() < deadline, "no convergence"
        time.sleep(0.005)


@pytest.mark.slow
def test_multigrid_on_the_slaves_small_coarse_levels_on_rank_0(planner):
    """The default solver: the slaves cycle the finest level, rank 0 solves the small
    coarse ones directly; the field is the one-process service's to the tolerance."""
    p = planner(*WINDOWED, ranks=3)
    try:
        c = p.client()
        c.request("set_robot", x=ROBOT[0], y=ROBOT[1], theta=0.0)
        c.request("set_goal", x=GOAL[0], y=GOAL[1])
        replies = until_converged(c)
        assert replies[-1]["level"] == 0
        st = c.request("status")
        assert [lv["relaxed_by"] for lv in st["levels"]] == ["slaves", "server", "server"]
        assert all(lv["converged"] for lv in st["levels"]), st["levels"]
        log_v = P.unpack_field(c.request("get_field"))[0]
        ref = one_process_field(planner)
        fin = np.isfinite(ref)
        assert (np.isfinite(log_v) == fin).all()
        assert np.abs(log_v[fin] - ref[fin]).max() < 1e-4
        shutdown(p, c)
    finally:
        p.stop()


@pytest.mark.slow
def test_the_mpi_service_answers_while_the_slaves_relax_and_matches_one_process(planner):
    p = planner(*WINDOWED, "--solver", "rbgs", ranks=3)
    try:
        c = p.client()
        assert c.request("set_robot", x=ROBOT[0], y=ROBOT[1], theta=0.0)["converged"] is False
        c.request("set_goal", x=GOAL[0], y=GOAL[1])
        replies = until_converged(c)
        # commands came while the field iterated, each a unit vector, from a coarse level
        early = [r for r in replies if not r["converged"]]
        assert early and all(r["direction"] is not None for r in early)
        assert all(abs(np.hypot(*r["direction"]) - 1) < 1e-9 for r in replies)
        assert replies[-1]["level"] == 0 and replies[-1]["map_version"] == 1
        st = c.request("status")
        assert st["converged"] and st["sweeps"] > 0 and len(st["levels"]) == 3
        assert all(lv["converged"] for lv in st["levels"])
        # the finest field is the one-process service's, to the tolerance
        log_v = P.unpack_field(c.request("get_field"))[0]
        ref = one_process_field(planner)
        fin = np.isfinite(ref)
        assert (np.isfinite(log_v) == fin).all()
        assert np.abs(log_v[fin] - ref[fin]).max() < 1e-4

        # an obstacle restarts the field on the slaves: a new round, converged again
        r = c.request("add_obstacles", rects=[[1.5, 4.2, 2.0, 6.2]])
        assert r["changed"] and r["converged"] is False and r["map_version"] == 2
        until_converged(c)
        st2 = c.request("status")
        assert st2["restarts"] == st["restarts"] + 1 and st2["sweeps"] > st["sweeps"]
        # the first round is over: its slaves' measured rates split the strips of the next
        bal = st2["balance"]
        assert bal["mode"] == "dynamic" and bal["ranks"] == [1, 2]
        assert abs(sum(bal["shares"]) - 1) < 1e-9 and min(bal["rates"]) > 0
        assert len(bal["calibrated_rates"]) == 2 and bal["repartitions"] >= 0
        after = P.unpack_field(c.request("get_field"))[0]
        assert not np.allclose(after[fin & np.isfinite(after)], ref[fin & np.isfinite(after)])

        # invalid messages are answered and counted; the job keeps running
        s = dealer(p.endpoint)
        s.send(b"\xc1 not msgpack")
        s.send(msgpack.packb({"v": 1, "type": "set_goal", "id": 1, "x": 1e9, "y": 0.0}))
        bad = receive(s, 2)
        assert [m["reason"] for m in bad] == ["not_msgpack", "outside_map"]
        assert c.request("status")["errors"] == {"not_msgpack": 1, "outside_map": 1}
        s.close()
        assert c.request("get_command")["direction"] is not None
        out, err = shutdown(p, c)
    finally:
        p.stop()
    final = json.loads(out.strip().splitlines()[-1])
    assert final["requests"]["shutdown"] == 1
    assert "with 2 relaxing ranks" in err


@pytest.mark.slow
def test_a_goal_change_mid_round_and_split_levels(planner):
    """A new goal while the slaves relax the old one ends that round at its next
    check; the new round's field steers.  With --level-ranks split the levels run
    on their own slaves."""
    p = planner(*WINDOWED, "--level-ranks", "split", ranks=3)
    try:
        c = p.client()
        c.request("set_robot", x=ROBOT[0], y=ROBOT[1], theta=0.0)
        c.request("set_goal", x=GOAL[0], y=GOAL[1])
        c.request("get_command")
        c.request("set_goal", x=0.35, y=0.35)          # straight down the map's left side
        r = until_converged(c)[-1]
        assert r["goal"]["x"] == 0.35 and r["map_version"] == 2
        assert r["direction"][1] < -0.5                 # world y is up: down, to the new goal
        c.request("unset_goal")
        r = c.request("get_command")
        assert r["direction"] is None and r["goal"] is None
        shutdown(p, c)
    finally:
        p.stop()


@pytest.mark.slow
def test_bad_arguments_under_mpiexec_end_every_rank_with_one_line():
    for extra, words in ((["--map", "/nonexistent.map"], "not found"),
                         (["--solver", "direct"], "under mpiexec"),
                         (["--levels", "0"], "--levels")):
        r = subprocess.run([tool("mpiexec"), "-n", "3"] + SERVER + extra
                           + (["--map", str(OFFICE)] if "--map" not in extra else []),
                           capture_output=True, text=True, timeout=60)
        assert r.returncode != 0
        lines = [s for s in r.stderr.splitlines() if s.startswith("harmonic-planner:")]
        assert len(lines) == 1 and words in lines[0], r.stderr


@pytest.mark.slow
def test_a_lost_slave_ends_the_service_naming_it(planner):
    p = planner(*WINDOWED, ranks=3, env={"HARMONIC_MPI_FAULT": "die:2:4"})   # multigrid: ~15 cycles a level
    try:
        c = p.client()
        c.request("set_robot", x=ROBOT[0], y=ROBOT[1], theta=0.0)
        c.request("set_goal", x=GOAL[0], y=GOAL[1])
        out, err = finish(p, timeout=60)
    finally:
        p.stop()
    assert p.proc.returncode != 0
    assert "lost rank 2" in err, err
    # the service's name on every last word (the sentinel's, the slaves'), one a line
    said = [ln for ln in err.splitlines() if "lost rank" in ln]
    assert all(ln.startswith("harmonic-planner: error: ") and ln.count("error:") == 1
               for ln in said), err


SETUP_PROBE = KERNELS_LOADED + """
from harmonic_mpi.maps.synthetic import rooms
from harmonic_mpi.mpi.config import ghost_depth
from harmonic_mpi.mpi.decomposition import Decomposition
from harmonic_mpi.mpi.master import warm_setup
from harmonic_mpi.multigrid.distributed import master_parts
from harmonic_mpi.problem import Problem
loaded = kernels_loaded
blocked = rooms(256, seed=3)
free = np.argwhere(~blocked)
problem = Problem.build(blocked, [tuple(free[-1])])
WARM
before = loaded()
for parts in (2, 3):
    dec = Decomposition.strips(problem.links_p[1:-1, 1:-1] != 0, parts, even=True)
    master_parts(problem, dec, ghost_depth("multigrid", dec))
after = loaded()
print({k: v for k, v in after.items() if before.get(k) != v})
"""


@pytest.mark.parametrize("warm", [True, False])
def test_rank_0s_round_set_up_loads_no_kernel_after_warm_setup(warm):
    """``MpiEngine.warm_up`` calls ``warm_setup`` before the socket is bound, so that
    rank 0's side of a multigrid round's set-up (``master_parts``: the hierarchy, the
    narrow links) compiles or loads no numba kernel while requests wait.  Without it
    the compose head's first round compiled for 12 s and get_command timed out.  The
    unwarmed case shows the probe sees what it is looking for."""
    code = SETUP_PROBE.replace("WARM", "warm_setup('multigrid')" if warm else "pass")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    grew = r.stdout.strip()
    assert (grew == "{}") == warm, grew
