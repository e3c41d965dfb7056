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
