"""The docker-compose demo run for real (docs/deploy.md): the image built, the five
services up with the file's 2 planner workers, one of them killed mid-drive and the
robot's arrival read from the controller's summary, with the job healed on the
worker that remains; scaled to 3, the field relaxed on all three; and everything of
the project removed afterwards, volumes too.

It needs a Docker engine and the Dockerfile's base image; `.ci/run` starts dockerd and
makes the base image offline (scripts/docker_base_image.sh) where no registry can be
reached.  Without an engine it skips, saying why."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import ROOT

sys.path.insert(0, str(ROOT / "scripts"))
from composelib import (BUILD_TIMEOUT, DOWN_TIMEOUT, UP_TIMEOUT, ComposeError, Project,  # noqa: E402
                        docker, why_not)

# .ci/run builds the image ahead, while its demo drives, and names the file it writes
# the build's status to once done ("none": no build was started)
PREBUILD = os.environ.get("SPOTT_IMAGE_PREBUILD")
KILL_AFTER_S = 3.0               # of steering, before a worker is killed
DRIVE_TIMEOUT = 240              # the controller's 180 s (SPOTT_TIMEOUT) and its start


WHY = why_not()
pytestmark = pytest.mark.slow


def _wait_for_prebuild(limit: float) -> str:
    """How the build ahead ended ("no build ahead" without one), waiting ``limit`` at
    most for its status file."""
    if not PREBUILD:
        return "no build ahead"
    status, deadline = Path(PREBUILD), time.monotonic() + limit
    while not status.exists():
        if time.monotonic() > deadline:
            return f"gave up after {limit:.0f} s"
        time.sleep(0.5)
    return f"status {status.read_text().strip()}"


@pytest.fixture(scope="module")
def project():
    if WHY:
        pytest.skip(WHY)
    p = Project(f"spotttest{os.getpid()}")
    # The image, as `up --build` would build it: here, so that a cold build (minutes)
    # has its own bound and its own message, and each `up` finds every layer cached.
    # A build ahead (.ci/run's) is waited for first: a second build beside it would
    # build the same layers again.  Ours then checks that every layer is in place.
    t0 = time.monotonic()
    waited = _wait_for_prebuild(BUILD_TIMEOUT)
    got = p.build()
    took = time.monotonic() - t0
    assert got.returncode == 0, f"the image did not build: {got.stderr[-3000:]}"
    print(f"\nthe image built in {took:.0f} s ({waited} for the build ahead)")
    yield p
    p.down()


def test_a_worker_killed_mid_drive_the_job_heals_and_the_robot_arrives(project):
    """docs/cli.md's healing run (`up -d`): once the field is relaxed on both workers
    and the robot is steered, one worker's container is killed.  planner-head's
    supervisor starts the job again on the worker that remains (found by DNS), the
    controller resends its state, and the robot reaches the goal with no collision."""
    got = project.run("up", "-d", "--build", timeout=UP_TIMEOUT)
    try:
        assert got.returncode == 0, f"up -d exited {got.returncode}: {got.stderr[-1500:]}"
        workers = project.containers("planner-worker")
        assert len(workers) == 2, workers
        try:
            first = project.wait_status(lambda st: "command" in st["startup"], UP_TIMEOUT,
                                        "the controller was not steered")
            assert len(first["hosts"]) == 3 and first["supervisor"]["restarts"] == 0, first
            time.sleep(KILL_AFTER_S)
            victim = workers[0]
            address = docker("inspect", "-f", "{{range .NetworkSettings.Networks}}{{.IPAddress}}{{end}}",
                             victim).stdout.strip()
            killed = time.time()
            assert docker("kill", victim).returncode == 0          # SIGKILL, the container gone
            code = project.wait_exit("controller", DRIVE_TIMEOUT)
        except ComposeError as e:
            pytest.fail(f"{e}\nlogs:\n{project.logs(30)[-6000:]}")
        s = project.summary()
        assert code == 0 and s["reached"] is True and s["collisions"] == 0, s
        remaining = project.hostnames("planner-worker", running=True)
        assert len(remaining) == 1 and s["planner_hosts"] == ["planner-head", *remaining], \
            (s["planner_hosts"], remaining)
        sup = s["planner_supervisor"]
        # the cause names what was lost: a rank, or (the container gone whole, its
        # sentinel with it) the address that no longer answers
        assert sup["restarts"] == 1 and sup["dropped"] == [address], sup
        assert "lost rank" in sup["last_cause"] or f"{address} not answering" in sup["last_cause"], sup
        assert s["planner_reconnects"] >= 1, s
        print(f"\nreached in {s['seconds']} s over {s['distance_m']} m; the kill "
              f"{killed - first['startup']['command']:.1f} s after the first command; "
              f"cause: {sup['last_cause']}")
    finally:
        assert project.down().returncode == 0


# Run inside planner-head (its keys, its loopback): the job's status, then a goal and
# the robot's place, and get_command until the finest level has converged.
ASK_PLANNER = """
import json, time
from controller.node import planner_client
with planner_client(timeout=5.0, retries=3) as p:
    p.request("set_goal", x=18.0, y=3.0)
    p.request("set_robot", x=1.0, y=6.0, theta=0.0)
    end = time.monotonic() + 120
    while time.monotonic() < end:
        cmd = p.request("get_command")
        if cmd["converged"]:
            break
        time.sleep(0.5)
    print(json.dumps({"command": cmd, "status": p.request("status")}))
"""


def test_scaled_to_3_workers_the_head_relaxes_on_every_one(project):
    """--scale planner-worker=3: the head finds the three by the DNS name, and the
    field is relaxed on all of them to convergence.  Only the planner's part is
    started: the drive itself is the same loop as above's."""
    got = project.run("up", "-d", "--scale", "planner-worker=3", "planner-head", timeout=UP_TIMEOUT)
    assert got.returncode == 0, got.stderr[-2000:]
    cid = project.run("ps", "-q", "planner-head", timeout=60).stdout.strip()
    # the bound of a whole `up`: beside the other worker's MPI job this test took
    # 179 s (60 s alone), the engine's containers weighing as one task
    end, state = time.monotonic() + UP_TIMEOUT, ""
    while time.monotonic() < end and state != "healthy":
        time.sleep(2)
        state = subprocess.run(["docker", "inspect", "-f", "{{.State.Health.Status}}", cid],
                               capture_output=True, text=True, timeout=30).stdout.strip()
    assert state == "healthy", project.run("logs", "--no-color", "--tail", "30", timeout=60).stdout
    got = project.run("exec", "-T", "planner-head", "python3", "-c", ASK_PLANNER, timeout=UP_TIMEOUT)
    assert got.returncode == 0, got.stderr[-2000:]
    answer = json.loads(got.stdout.strip().splitlines()[-1])
    command, status = answer["command"], answer["status"]
    hosts = status["hosts"]
    assert hosts[0] == "planner-head", hosts
    assert sorted(hosts[1:]) == project.hostnames("planner-worker"), hosts
    assert len(hosts) == 1 + 3, hosts
    assert command["converged"] is True, command
    assert command["direction"] is not None and command["level"] == 0, command
    assert status["levels"][0]["relaxed_by"] == "slaves", status["levels"]
    # left up: the next test takes it down


def test_down_leaves_nothing_of_the_project(project):
    if not project.left()["containers"]:
        got, _ = project.up()                 # something to take down: the foreground run
        assert got.returncode == 0, got.stderr[-2000:]
        assert project.summary()["reached"] is True
    t0 = time.monotonic()
    got = project.down()
    assert got.returncode == 0, got.stderr[-2000:]
    assert time.monotonic() - t0 < DOWN_TIMEOUT
    assert project.left() == {"containers": [], "networks": [], "volumes": []}
