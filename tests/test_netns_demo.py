"""The docker-compose topology run for real: scripts/netns_demo.sh makes six hosts of
network namespaces (planner head, two workers, robot, radio link, controller), each
with its own hostname and address on a bridge, and starts each role with
``spott-node`` as docker-compose.yml does.  The MPI job spans the head and the two
workers; the controller reaches the planner over CURVE and the robot through the
link, all across the bridge.  Addresses exist only inside the namespaces made."""
import json
import os
import shutil
import subprocess
import sys

import pytest

from conftest import ROOT, tool

SCRIPT = ROOT / "scripts" / "netns_demo.sh"


def _why_not() -> str:
    if os.geteuid() != 0:
        return "needs root to make network namespaces"
    for name in ("ip", "unshare"):
        if not shutil.which(name):
            return f"needs {name} on PATH"
    for name in ("mpiexec", "spott-node"):
        if not tool(name):
            return f"needs {name} on PATH or beside {sys.executable}"
    probe = f"sdprobe{os.getpid()}"
    if subprocess.run(["ip", "netns", "add", probe], capture_output=True).returncode:
        return "ip netns add failed here"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return ""


WHY = _why_not()
pytestmark = [pytest.mark.skipif(bool(WHY), reason=WHY or "ok"), pytest.mark.slow]


def _namespaces() -> set:
    out = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    return {line.split()[0] for line in out.splitlines() if line.strip()}


def test_the_compose_topology_on_namespace_hosts_reaches_the_goal_with_a_worker_lost(tmp_path):
    """The whole loop on namespace hosts; 8 s into the drive the worker w2 is lost for
    good (its processes killed, its network down).  planner-head's supervisor starts
    the job again on the head and w1, and the robot reaches the goal."""
    log = tmp_path / "controller.json"
    r = subprocess.run([str(SCRIPT), str(log)], cwd=ROOT, capture_output=True, text=True,
                       timeout=400, env={**os.environ, "SPOTT_TIMEOUT": "240",   # the script's
                                         "NETNS_LOSE_WORKER": "8",
                                         "PATH": f"{os.path.dirname(tool('spott-node'))}{os.pathsep}"
                                                 f"{os.environ.get('PATH', '')}"})
    assert r.returncode == 0, r.stderr[-3000:] + r.stdout[-3000:]     # the controller's summary
    lines = [json.loads(x) for x in r.stdout.splitlines() if x.startswith("{")]
    summary = next(x for x in lines if "reached" in x)          # the controller's
    final = next(x for x in lines if "hosts" in x)              # the planner's, at its exit
    assert summary["reached"] is True and summary["collisions"] == 0
    assert summary["replans"] > 0                          # the crate, found by sonar
    assert summary["levels_used"].get("0", 0) > 0
    detail = json.loads(log.read_text())
    assert detail["reached"] is True
    # the MPI job ran across the hosts: rank 0 on the head, one slave on each worker;
    # then, w2 lost, again on the head and w1 only, started by the supervisor
    said = r.stderr.splitlines()
    first = said.index(next(x for x in said if x.endswith("with 2 relaxing ranks with CURVE")))
    lost = said.index(next(x for x in said if x.startswith("netns_demo: worker ")))
    dropped = [x for x in said if x.startswith("spott-node: planner-head: hosts ")]
    again = [i for i, x in enumerate(said) if x.endswith("with 1 relaxing ranks with CURVE")]
    assert first < lost < again[0] and len(again) == 1, r.stderr[-3000:]
    assert len(dropped) == 1 and dropped[0].endswith("w2 dropped (not answering))"), dropped
    head, *slaves = final["hosts"]
    assert head.endswith("head") and [h[-2:] for h in slaves] == ["w1"], final["hosts"]
    assert final["supervisor"]["restarts"] == 1 and final["supervisor"]["dropped"][0].endswith("w2")
    assert summary["planner_supervisor"]["restarts"] == 1, summary
    tag = head[:-4]
    assert {h[:-2] for h in slaves} == {tag}                    # this run's hosts
    # everything the script made was removed (its names: its tag, then the role; the
    # other worker's namespace hosts, scripts/nshosts.py's, may come and go meanwhile)
    made = {tag + role for role in ("br", "head", "w1", "w2", "robot", "link", "ctrl")}
    left = made & _namespaces()
    assert not left, sorted(left)


def test_the_script_refuses_clearly_without_spott_node(tmp_path):
    env = {"PATH": "/usr/bin:/bin"}                      # no spott-node there
    r = subprocess.run(["sh", str(SCRIPT)], cwd=ROOT, capture_output=True, text=True,
                       timeout=30, env=env)
    assert r.returncode == 1
    assert r.stderr.strip().startswith("netns_demo: ")
