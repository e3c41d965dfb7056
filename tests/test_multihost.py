"""Multi-host jobs on hosts made of Linux network namespaces: each host its own
namespace, hostname and address on a bridge, made and removed here.  mpiexec
reaches them through scripts/netns_launcher.sh (an ssh stand-in); ranks on
different hosts talk TCP across the bridge.  Addresses exist only inside the
namespaces this test makes."""
import json
import os
import shutil
import subprocess
import time

import numpy as np
import pytest

from conftest import OFFICE, ROOT, tool

LAUNCHER = ROOT / "scripts" / "netns_launcher.sh"
MPIEXEC, PLAN = tool("mpiexec"), tool("harmonic-plan")


def _sh(*cmd, check=True):
    return subprocess.run(list(map(str, cmd)), capture_output=True, text=True, check=check, timeout=30)


def _can_make_namespaces() -> str:
    if os.geteuid() != 0:
        return "needs root to make network namespaces"
    if not shutil.which("ip") or not shutil.which("unshare"):
        return "needs the ip and unshare commands"
    if not (MPIEXEC and PLAN):
        return "needs mpiexec and the installed harmonic-plan"
    probe = f"hpprobe{os.getpid()}"
    if _sh("ip", "netns", "add", probe, check=False).returncode:
        return "ip netns add failed here"
    _sh("ip", "netns", "del", probe, check=False)
    return ""


WHY = _can_make_namespaces()
pytestmark = [pytest.mark.skipif(bool(WHY), reason=WHY or "ok"), pytest.mark.slow]


@pytest.fixture(scope="module")
def hosts():
    """Three hosts h1..h3 (namespaces named with this process's id) on a bridge that
    lives in a namespace of its own."""
    tag = f"hp{os.getpid() % 100000}"
    bridge, names = f"{tag}br", [f"{tag}h{i}" for i in (1, 2, 3)]
    made = []
    try:
        for ns in [bridge] + names:
            _sh("ip", "netns", "add", ns)
            made.append(ns)
        _sh("ip", "-n", bridge, "link", "add", "br0", "type", "bridge")
        _sh("ip", "-n", bridge, "link", "set", "br0", "up")
        for i, ns in enumerate(names, start=1):
            veth = f"v{tag}{i}"
            _sh("ip", "link", "add", veth, "type", "veth", "peer", "name", "eth0", "netns", ns)
            _sh("ip", "link", "set", veth, "netns", bridge)
            _sh("ip", "-n", bridge, "link", "set", veth, "master", "br0", "up")
            _sh("ip", "-n", ns, "addr", "add", f"10.211.{os.getpid() % 250}.{i}/24", "dev", "eth0")
            _sh("ip", "-n", ns, "link", "set", "eth0", "up")
            _sh("ip", "-n", ns, "link", "set", "lo", "up")
        yield names
    finally:
        for ns in made:
            _sh("ip", "netns", "del", ns, check=False)


def _job(hosts, n, *args, env=None, timeout=180):
    """mpiexec started on the first host, ranks placed round-robin over all."""
    inner = " ".join([MPIEXEC, "-launcher", "ssh", "-launcher-exec", str(LAUNCHER),
                      "-hosts", ",".join(hosts), "-iface", "eth0", "-n", str(n), PLAN]
                     + [str(a) for a in args])
    return subprocess.run(["ip", "netns", "exec", hosts[0], "unshare", "--uts", "sh", "-c",
                           f"hostname {hosts[0]}; {inner}"],
                          capture_output=True, text=True, timeout=timeout, env=env)


def test_job_across_three_hosts_gives_the_same_field(hosts, tmp_path):
    common = [OFFICE, "--start", 3, 3, "--goal", 90, 60, "--solver", "rbgs", "--tol", 0,
              "--max-sweeps", 120]
    ref = subprocess.run([PLAN] + [str(a) for a in common] + ["--save-field", str(tmp_path / "r.npy")],
                         capture_output=True, text=True, timeout=120)
    got = _job(hosts, 4, *common, "--save-field", tmp_path / "m.npy")
    assert got.returncode == ref.returncode, got.stderr
    out = json.loads(got.stdout)
    assert out["ranks"] == 4 and set(out["hosts"]) == set(hosts)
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
