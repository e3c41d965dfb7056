"""One docker-compose project of the demo, driven from this machine: the compose
test (tests/test_compose_run.py) and the recovery benchmark's ``--compose`` mode
(scripts/bench_recovery.py) share it.

Every call to docker is bounded in time.  The planner's status is asked from inside
planner-head (its keys, its loopback), since the compose file publishes no port."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BASE = "python:3.11-slim-bookworm"
BUILD_TIMEOUT = 600              # cold: the dependencies and the kernels' compile, minutes
UP_TIMEOUT = 300                 # the build cached: the containers' start and the drive
DOWN_TIMEOUT = 120
EXEC_TIMEOUT = 60


class ComposeError(Exception):
    """Something of the project did not happen in time; the message says what."""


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
    """Why no compose project can run here, or None."""
    if not shutil.which("docker"):
        return "no docker command (apt-get install docker.io docker-compose)"
    if not _ok(["docker", "info"]):
        return "no Docker engine answers (dockerd is not running)"
    if compose_command() is None:
        return "neither `docker compose` nor docker-compose works"
    if not _ok(["docker", "image", "inspect", BASE]):
        return f"no {BASE} image (pull it, or make it: scripts/docker_base_image.sh)"
    return None


def docker(*args, timeout=30) -> subprocess.CompletedProcess:
    return subprocess.run(["docker", *args], capture_output=True, text=True, timeout=timeout)


# Run inside planner-head: the job's status, or {"error": why} when it does not answer.
ASK_STATUS = """
import json
from controller.node import planner_client
from harmonic_mpi.service.client import ClientError
try:
    with planner_client(timeout=1.0, retries=1) as p:
        print(json.dumps(p.request("status")))
except (ClientError, OSError) as e:
    print(json.dumps({"error": str(e)}))
"""


class Project:
    """One compose project of the demo, named for its user; the caller takes it down."""

    def __init__(self, name: str):
        self.name = name
        self.base = [*compose_command(), "-p", self.name, "-f", str(ROOT / "docker-compose.yml")]

    def run(self, *args, timeout):
        return subprocess.run([*self.base, *args], cwd=ROOT, capture_output=True, text=True,
                              timeout=timeout)

    def build(self):
        return self.run("build", "-q", timeout=BUILD_TIMEOUT)

    def up(self, *extra):
        """The demo in the foreground, as docs/cli.md runs it: (result, seconds)."""
        t0 = time.monotonic()
        got = self.run("up", "--build", "--abort-on-container-exit", "--exit-code-from",
                       "controller", *extra, timeout=UP_TIMEOUT)
        return got, time.monotonic() - t0

    def containers(self, service: str, running: bool = True) -> list:
        """The ids of ``service``'s containers (the running ones only, by default)."""
        return docker("ps", *([] if running else ["-a"]), "-q", "--no-trunc",
                      "--filter", f"label=com.docker.compose.project={self.name}",
                      "--filter", f"label=com.docker.compose.service={service}").stdout.split()

    def hostnames(self, service: str, running: bool = False) -> list:
        ids = self.containers(service, running=running)
        if not ids:
            return []
        return sorted(docker("inspect", "-f", "{{.Config.Hostname}}", *ids).stdout.split())

    def state(self, cid: str) -> dict:
        got = docker("inspect", "-f", "{{json .State}}", cid)
        return json.loads(got.stdout) if got.returncode == 0 else {}

    def status(self) -> dict:
        """The planner's status, asked inside planner-head; {"error": ...} when none."""
        got = self.run("exec", "-T", "planner-head", "python3", "-c", ASK_STATUS,
                       timeout=EXEC_TIMEOUT)
        lines = got.stdout.strip().splitlines()
        try:
            return json.loads(lines[-1]) if lines else {"error": got.stderr.strip()[-300:]}
        except ValueError:
            return {"error": lines[-1][:300]}

    def wait_status(self, cond, timeout: float, what: str) -> dict:
        """The first status that ``cond`` accepts, asked every half second or so."""
        end = time.monotonic() + timeout
        while True:
            st = self.status()
            if "error" not in st and cond(st):
                return st
            if time.monotonic() > end:
                raise ComposeError(f"{what} within {timeout:g} s (last status: {str(st)[:300]})")
            time.sleep(0.5)

    def wait_exit(self, service: str, timeout: float) -> int:
        """``service``'s (one) container's exit code, once it has exited."""
        ids = self.containers(service, running=False)
        if not ids:
            raise ComposeError(f"no {service} container")
        end = time.monotonic() + timeout
        while (st := self.state(ids[0])).get("Running", True):
            if time.monotonic() > end:
                raise ComposeError(f"{service} did not exit within {timeout:g} s")
            time.sleep(1.0)
        return int(st.get("ExitCode", -1))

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
        raise ComposeError(f"no summary in the controller's log: {logs[-1500:]}")

    def logs(self, tail: int = 15) -> str:
        return self.run("logs", "--no-color", "--tail", str(tail), timeout=60).stdout

    def left(self) -> dict:
        label = f"label=com.docker.compose.project={self.name}"
        return {kind: docker(*cmd, "--filter", label).stdout.split()
                for kind, cmd in (("containers", ["ps", "-aq"]), ("networks", ["network", "ls", "-q"]),
                                  ("volumes", ["volume", "ls", "-q"]))}

    def down(self):
        return self.run("down", "-v", "--remove-orphans", "--timeout", "10", timeout=DOWN_TIMEOUT)


def default_name(prefix: str) -> str:
    return f"{prefix}{os.getpid()}"
