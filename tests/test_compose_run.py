"""The docker-compose demo run for real (docs/deploy.md): the image built, the five
services up and the robot's arrival read from the controller's summary, with the
file's 2 planner workers; scaled to 3, the field relaxed on all three; and everything
of the project removed afterwards, volumes too.

It needs a Docker engine and the Dockerfile's base image; `.ci/run` starts dockerd and
makes the base image offline (scripts/docker_base_image.sh) where no registry can be
reached.  Without an engine it skips, saying why."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from pathlib import Path

import pytest

from conftest import ROOT

BASE = "python:3.11-slim-bookworm"
BUILD_TIMEOUT = 600              # cold: the dependencies and the kernels' compile, minutes
UP_TIMEOUT = 300                 # the build cached: the containers' start and the drive
DOWN_TIMEOUT = 120
# .ci/run builds the image ahead, while its demo drives, and names the file it writes
# the build's status to once done ("none": no build was started)
PREBUILD = os.environ.get("SPOTT_IMAGE_PREBUILD")


def _ok(argv, timeout=30) -> bool:
    try:
        return subprocess.run(argv, capture_output=True, timeout=timeout).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


def compose_command():
    """``docker compose`` (v2) where it works, else ``docker-compose`` (v1); None."""
    if shutil.which("docker") and _ok(["docker", "compose", "version"]):
        return ["docker", "compose"]
    if shutil.which("docker-compose") and _ok(["docker-compose", "version"]):
        return ["docker-compose"]
    return None


def why_not():
    if not shutil.which("docker"):
        return "no docker command (apt-get install docker.io docker-compose)"
    if not _ok(["docker", "info"]):
        return "no Docker engine answers (dockerd is not running)"
    if compose_command() is None:
        return "neither `docker compose` nor docker-compose works"
    if not _ok(["docker", "image", "inspect", BASE]):
        return f"no {BASE} image (pull it, or make it: scripts/docker_base_image.sh)"
    return None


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


class Project:
    """One compose project, named for this test run, always taken down."""

    def __init__(self):
        self.name = f"spotttest{os.getpid()}"
        self.base = [*compose_command(), "-p", self.name, "-f", str(ROOT / "docker-compose.yml")]

    def run(self, *args, timeout):
        return subprocess.run([*self.base, *args], cwd=ROOT, capture_output=True, text=True,
                              timeout=timeout)

    def build(self):
        """The image, as `up --build` would build it: here, so that a cold build (minutes)
        has its own bound and its own message, and each `up` finds every layer cached.
        A build ahead (.ci/run's) is waited for first: a second build beside it would
        build the same layers again.  Ours then checks that every layer is in place."""
        t0 = time.monotonic()
        waited = _wait_for_prebuild(BUILD_TIMEOUT)
        got = self.run("build", "-q", timeout=BUILD_TIMEOUT)
        return got, time.monotonic() - t0, waited

    def up(self, *extra):
        t0 = time.monotonic()
        got = self.run("up", "--build", "--abort-on-container-exit", "--exit-code-from",
                       "controller", *extra, timeout=UP_TIMEOUT)
        return got, time.monotonic() - t0

    def summary(self) -> dict:
        """The controller's last JSON line in its log (spott-node controller)."""
        logs = self.run("logs", "--no-color", "controller", timeout=60).stdout
        for line in reversed(logs.splitlines()):
            text = line.split("|", 1)[1].strip() if "|" in line else line.strip()
            if text.startswith("{"):
                try:
                    return json.loads(text)
                except ValueError:
                    continue
        pytest.fail(f"no summary in the controller's log: {logs[-1500:]}")

    def hostnames(self, service) -> list:
        ids = subprocess.run(["docker", "ps", "-aq", "--filter", f"label=com.docker.compose.project={self.name}",
                              "--filter", f"label=com.docker.compose.service={service}"],
                             capture_output=True, text=True, timeout=30).stdout.split()
        return sorted(subprocess.run(["docker", "inspect", "-f", "{{.Config.Hostname}}", *ids],
                                     capture_output=True, text=True, timeout=30).stdout.split())

    def left(self) -> dict:
        label = f"label=com.docker.compose.project={self.name}"
        return {kind: subprocess.run(["docker", *cmd, "--filter", label], capture_output=True,
                                     text=True, timeout=30).stdout.split()
                for kind, cmd in (("containers", ["ps", "-aq"]), ("networks", ["network", "ls", "-q"]),
                                  ("volumes", ["volume", "ls", "-q"]))}

    def down(self):
        return self.run("down", "-v", "--remove-orphans", "--timeout", "10", timeout=DOWN_TIMEOUT)


@pytest.fixture(scope="module")
def project():
    if WHY:
        pytest.skip(WHY)
    p = Project()
    got, took, waited = p.build()
    assert got.returncode == 0, f"the image did not build: {got.stderr[-3000:]}"
    print(f"\nthe image built in {took:.0f} s ({waited} for the build ahead)")
    yield p
    p.down()


def _check_run(project, got, workers):
    if got.returncode != 0:
        # which part failed to start, and what it said (the project is still there)
        logs = project.run("logs", "--no-color", "--tail", "15", timeout=60).stdout
        pytest.fail(f"up exited {got.returncode}: {got.stderr[-1500:]}\nlogs:\n{logs[-6000:]}")
    s = project.summary()
    assert s["reached"] is True and s["collisions"] == 0, s
    # the field was relaxed in the containers: rank 0 on planner-head, one slave on each worker
    hosts = s["planner_hosts"]
    assert hosts and hosts[0] == "planner-head", s
    assert sorted(hosts[1:]) == project.hostnames("planner-worker") and len(hosts) == 1 + workers, \
        (hosts, project.hostnames("planner-worker"))
    return s


def test_the_compose_demo_reaches_the_goal_with_2_workers(project):
    """The command of docs/deploy.md as it stands: the file's 2 workers, the whole loop."""
    got, took = project.up()
    s2 = _check_run(project, got, 2)
    print(f"\n2 workers: reached in {s2['seconds']} s over {s2['distance_m']} m (up: {took:.0f} s)")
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
        got, _ = project.up()                 # something to take down
        assert got.returncode == 0, got.stderr[-2000:]
    t0 = time.monotonic()
    got = project.down()
    assert got.returncode == 0, got.stderr[-2000:]
    assert time.monotonic() - t0 < DOWN_TIMEOUT
    assert project.left() == {"containers": [], "networks": [], "volumes": []}
