"""Multi-host jobs on hosts made of Linux network namespaces: each host its own
namespace, hostname and address on a bridge, made and removed here.  mpiexec
reaches them through scripts/netns_launcher.sh (an ssh stand-in); ranks on
different hosts talk TCP across the bridge.  Addresses exist only inside the
namespaces this test makes."""
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import OFFICE, ROOT, tool

MPIEXEC, PLAN = tool("mpiexec"), tool("harmonic-plan")
sys.path.insert(0, str(ROOT / "scripts"))
from nshosts import NsHosts, _cgroup_root, why_not  # noqa: E402

WHY = why_not(MPIEXEC, PLAN)
pytestmark = [pytest.mark.skipif(bool(WHY), reason=WHY or "ok"), pytest.mark.slow]


@pytest.fixture(scope="module")
def hosts():
    """Three hosts h1..h3 on a bridge (scripts/nshosts.py)."""
    with NsHosts(3) as made:
        yield made


def _job(hosts, n, *args, env=None, timeout=180):
    """harmonic-plan under mpiexec started on the first host, ranks round-robin."""
    return hosts.job(n, [PLAN, *args], mpiexec=MPIEXEC, timeout=timeout, env=env)


def test_job_across_three_hosts_gives_the_same_field(hosts, tmp_path):
    common = [OFFICE, "--start", 3, 3, "--goal", 90, 60, "--solver", "rbgs", "--tol", 0,
              "--max-sweeps", 120]
    ref = subprocess.run([PLAN] + [str(a) for a in common] + ["--save-field", str(tmp_path / "r.npy")],
                         capture_output=True, text=True, timeout=120)
    got = _job(hosts, 4, *common, "--save-field", tmp_path / "m.npy")
    assert got.returncode == ref.returncode, got.stderr
    out = json.loads(got.stdout)
    assert out["ranks"] == 4 and set(out["hosts"]) == set(hosts.names)
    assert np.array_equal(np.load(tmp_path / "m.npy"), np.load(tmp_path / "r.npy"))


def test_converged_plan_across_hosts(hosts):
    got = _job(hosts, 3, OFFICE, "--start", 3, 3, "--goal", 90, 60)
    assert got.returncode == 0, got.stderr
    out = json.loads(got.stdout)
    assert out["converged"] and out["path"][-1] == [90, 60] and len(set(out["hosts"])) == 3


def test_slave_lost_on_another_host_is_named(hosts):
    env = dict(os.environ, HARMONIC_MPI_FAULT="hang:1:20")      # rank 1 runs on the second host
    t = time.monotonic()
    got = _job(hosts, 3, OFFICE, "--start", 3, 3, "--goal", 90, 60, "--solver", "jacobi",
               "--tol", 0, "--max-sweeps", 100000, "--mpi-timeout", 3, env=env)
    assert got.returncode != 0
    assert "lost rank 1" in got.stderr, got.stderr
    assert time.monotonic() - t < 60


def test_hosts_are_made_over_what_a_dead_process_with_the_same_id_left():
    """The cpu hierarchy and the namespace names outlive a process: a CI run met a
    group that an earlier process with its id had left, and every balance test failed."""
    tag = f"ht{os.getpid() % 100000}"
    root = _cgroup_root()
    # what a process killed before its close leaves: a namespace and a group with a child
    subprocess.run(["ip", "netns", "add", f"{tag}h1"], check=True, timeout=30)
    (root / tag / f"{tag}h2").mkdir(parents=True)
    with NsHosts(2, tag=tag) as hosts:
        hosts.limit(f"{tag}h2", 0.5)
        got = hosts.job(1, ["hostname"], mpiexec=MPIEXEC, timeout=60)
        assert got.returncode == 0 and got.stdout.strip() == f"{tag}h1", got.stderr
    assert not (root / tag).exists() and not Path(f"/run/{tag}-cpu").exists()
    names = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, timeout=30)
    assert not [n for n in names.stdout.split() if n.startswith(tag)]


def _supervised_status(endpoint, want, proc, timeout=120.0) -> dict:
    """The job's status once ``want(status)`` holds (a restart takes a few seconds)."""
    from harmonic_mpi.service.client import PlannerClient, PlannerTimeout
    end, st = time.monotonic() + timeout, None
    with PlannerClient(endpoint, timeout=0.5, retries=1) as c:
        while time.monotonic() < end:
            try:
                st = c.request("status")
                if want(st):
                    return st
            except PlannerTimeout:
                pass
            time.sleep(0.2)
    said = []
    while not proc.lines.empty():
        said.append(proc.lines.get())
    raise AssertionError(f"no such status within {timeout:g} s; the last: "
                         f"{st and st['supervisor']}; said: {''.join(map(str, said))[-3000:]}")


def test_a_lost_host_is_dropped_and_taken_back_once_it_answers(hosts, tmp_path):
    """harmonic-supervise --hosts h1,h2,h3 --probe-exec (the launcher): h3 lost (its
    network down, its processes killed) makes the job start again on h1 and h2; once
    h3 answers again, the next restart (h2's rank killed) takes it back.  ``--watch 0``:
    the job itself finds the loss (rank 0's ping), not the supervisor's asking
    (test_netns_demo's lost worker, and test_supervisor, have that)."""
    from conftest import read_lines
    endpoint = f"ipc://{tmp_path}/planner.sock"      # one file system: every namespace reaches it
    proc = read_lines(hosts.supervised([tool("harmonic-planner"), "--map", OFFICE, "--bind", endpoint,
                                        "--mpi-timeout", 10], ["--window", 1, "--watch", 0]))
    h1, h2, h3 = hosts.names
    try:
        st = _supervised_status(endpoint, lambda s: True, proc)
        assert st["supervisor"]["hosts"] == [h1, h2, h3] and st["supervisor"]["dropped"] == []
        hosts.down(h3)
        st = _supervised_status(endpoint, lambda s: s["supervisor"]["restarts"] == 1, proc)
        sup = st["supervisor"]
        assert sup["hosts"] == [h1, h2] and sup["dropped"] == [h3], sup
        # the idle job heard nothing back from h3's rank (its sentinel died with it)
        assert sup["last_cause"].startswith("rank 0: lost rank 2 (no answer to a ping"), sup
        hosts.up(h3)
        assert hosts.kill(h2)                     # h2's rank and its proxy: a restart
        st = _supervised_status(endpoint, lambda s: s["supervisor"]["restarts"] == 2, proc)
        assert st["supervisor"]["hosts"] == [h1, h2, h3] and st["supervisor"]["dropped"] == [], st
        proc.terminate()
        assert proc.wait(timeout=60) == 0
    finally:
        hosts.up(h3)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    said = []
    while (line := proc.lines.get(timeout=10)) is not None:
        said.append(line.rstrip("\n"))
    own = [x for x in said if x.startswith("harmonic-supervise: hosts")]
    assert own == [f"harmonic-supervise: hosts {h1}, {h2} ({h3} dropped (not answering))",
                   f"harmonic-supervise: hosts {h1}, {h2}, {h3} ({h3} taken back)"], said
