"""What the launchers (spott-demo, spott-node) and the test and benchmark harnesses
share: the planner's options, free loopback ports, and child processes that are
started in their own session and always reaped."""
from __future__ import annotations

import atexit
import collections
import contextlib
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

GRACE = 5.0                 # seconds between SIGTERM and SIGKILL
# a planner's first start compiles every kernel before it serves: 40 s under
# mpiexec -n 3 on 2 cores, against 3 s from numba's cache
PLANNER_READY_TIMEOUT = 240.0
COMPILE_NOTE_S = 10.0       # seconds before a starting planner's delay is explained
# the planner plans for the robot's disc (0.23 m and a margin) on three levels
PLANNER_OPTIONS = ["--radius", "0.25", "--levels", "3"]

_ALIVE: list["Child"] = []  # every child still to be reaped, for the atexit guard


class LaunchError(Exception):
    """A one-line failure: a failed start, a process that died or was not ready."""


class Child:
    """One process in its own session (process group), with its output collected."""

    def __init__(self, name: str, argv: list[str], prog: str = "spott-demo", env: dict | None = None):
        self.name, self.prog = name, prog
        self.argv = argv
        self.stderr: collections.deque[str] = collections.deque(maxlen=200)
        self.stdout: list[str] = []
        self._cond = threading.Condition()
        try:
            self.proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                         stderr=subprocess.PIPE, text=True, bufsize=1,
                                         start_new_session=True,
                                         env={**os.environ, **env} if env else None)
        except OSError as e:
            raise LaunchError(f"{name}: cannot start {argv[0]}: {e.strerror or e}") from None
        self.pid = self.proc.pid
        _ALIVE.append(self)
        print(f"{self.prog}: started {name} (pid {self.pid})", file=sys.stderr, flush=True)
        self._threads = [threading.Thread(target=self._read, args=(s, sink), daemon=True)
                         for s, sink in ((self.proc.stdout, self.stdout.append),
                                         (self.proc.stderr, self.stderr.append))]
        for t in self._threads:
            t.start()

    def _read(self, stream, sink) -> None:
        for line in stream:
            with self._cond:
                sink(line.rstrip("\n"))
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    def wait_line(self, match, timeout: float, note: tuple[float, str] | None = None) -> str:
        """The first stderr line for which ``match(line)`` holds; LaunchError if the
        process exits first or nothing comes within ``timeout`` seconds. ``note``,
        (seconds, text): said once, when the line is that late."""
        start = time.monotonic()
        end = start + timeout
        with self._cond:
            while True:
                for line in list(self.stderr):
                    if match(line):
                        return line
                if self.proc.poll() is not None and not any(t.is_alive() for t in self._threads):
                    raise LaunchError(f"{self.name} exited with status {self.proc.returncode} "
                                    f"before it was ready{self.tail()}")
                now = time.monotonic()
                if note is not None and now - start >= note[0]:
                    print(f"{self.prog}: note: {note[1]}", file=sys.stderr, flush=True)
                    note = None
                left = end - now
                if left <= 0:
                    raise LaunchError(f"{self.name} was not ready within {timeout:g} s{self.tail()}")
                self._cond.wait(min(left, 0.1))

    def said(self, text: str) -> bool:
        """Whether ``text`` is in any stderr line kept so far."""
        return any(text in line for line in list(self.stderr))

    def tail(self, n: int = 3) -> str:
        lines = [s.strip() for s in list(self.stderr)[-n:] if s.strip()]
        return (": " + " | ".join(lines)) if lines else ""

    def stop(self, grace: float = GRACE) -> int | None:
        """SIGTERM the group, wait ``grace`` seconds, then SIGKILL it. The exit status."""
        if self.proc.poll() is None:
            signal_group(self.pid, signal.SIGTERM)
            try:
                self.proc.wait(grace)
            except subprocess.TimeoutExpired:
                signal_group(self.pid, signal.SIGKILL)
                self.proc.wait()
        signal_group(self.pid, signal.SIGKILL)   # stragglers left in the group
        for t in self._threads:
            t.join(1.0)
        if self in _ALIVE:
            _ALIVE.remove(self)
        return self.proc.returncode

    def output(self) -> tuple[str, str]:
        """What it wrote so far: all of stdout, the last 200 lines of stderr."""
        return "\n".join(self.stdout), "\n".join(self.stderr)

    def last_json(self) -> dict | None:
        for line in reversed(self.stdout):
            try:
                value = json.loads(line)
            except ValueError:
                continue
            if isinstance(value, dict):
                return value
        return None


def signal_group(pid: int, sig: int) -> None:
    try:
        os.killpg(pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def kill_all() -> None:
    """SIGKILL every child's group at once, without waiting (safe in a signal handler)."""
    for child in list(_ALIVE):
        signal_group(child.pid, signal.SIGKILL)


@atexit.register
def reap_all() -> None:
    """The last guard: nothing this process started outlives it."""
    kill_all()
    for child in list(_ALIVE):
        try:
            child.proc.wait(2.0)
        except subprocess.TimeoutExpired:
            pass
        _ALIVE.remove(child)


def free_port(kind=socket.SOCK_STREAM) -> int:
    """A free loopback port (TCP, or UDP with ``socket.SOCK_DGRAM``). Free now: another
    process may take it before the one it is meant for binds it. Prefer port 0 and
    reading the port back from the process; else ``held_port``."""
    with held_port(kind) as port:
        return port


@contextlib.contextmanager
def held_port(kind=socket.SOCK_STREAM):
    """A loopback port, bound here (so nobody else takes it) until the block ends."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        yield s.getsockname()[1]


def tool(name: str) -> str:
    """The console script ``name``: on PATH first, else next to this Python."""
    found = shutil.which(name)
    if found:
        return found
    here = Path(sys.executable).parent / name
    return str(here) if here.exists() else name


# harmonic-planner's serving line: "harmonic-planner: serving MAP on ENDPOINT[, ...]"
SERVING = re.compile(r"^harmonic-planner: serving .* on (\S+)(?: with [^/]*)?$")


def ask_status(client, timeout: float, alive=None) -> dict:
    """The planner's ``status`` through ``client`` (short timeouts, so that a job
    that restarts is asked again soon), asked until it answers; LaunchError after
    ``timeout`` seconds, or as soon as ``alive()`` (when given) says the job has gone."""
    from harmonic_mpi.service.client import PlannerTimeout
    end = time.monotonic() + timeout
    while True:
        try:
            return client.request("status")
        except PlannerTimeout:
            pass
        if alive is not None and not alive():
            raise LaunchError("the planner exited before it answered status")
        if time.monotonic() > end:
            raise LaunchError(f"the planner did not answer status within {timeout:g} s")


def _chosen_port(endpoint: str) -> bool:
    """True for tcp://HOST:0 and tcp://HOST:*, where the planner picks the port."""
    return endpoint.startswith("tcp://") and endpoint.rsplit(":", 1)[-1] in ("0", "*")


class PlannerProcess(Child):
    """``harmonic-planner --bind ENDPOINT OPTIONS`` (``mpiexec -n RANKS`` before it for
    ranks > 1; ``harmonic-supervise --`` before that with ``supervise``) on a loopback
    port of its choosing unless ``endpoint`` is given; ``curve`` (a
    service.client.Curve) for one started with --curve-dir; ``command`` in place of
    the harmonic-planner found by ``tool`` (``[python, "-m", module]``, say)."""

    def __init__(self, options, *, endpoint: str | None = None, ranks: int = 1,
                 env: dict | None = None, prog: str = "spott-demo", curve=None,
                 command: list[str] | None = None, supervise: bool = False):
        # port 0 by default: the planner binds a port of its choosing and names it in its
        # serving line, so no port is reserved, closed and raced for
        self.bind = endpoint or "tcp://127.0.0.1:0"
        self.endpoint = None if _chosen_port(self.bind) else self.bind
        self.curve = curve
        argv = [*(command or [tool("harmonic-planner")]), "--bind", self.bind,
                *map(str, options)]
        if ranks > 1:
            argv = [tool("mpiexec"), "-n", str(ranks), *argv]
        if supervise:            # started again when it fails, on the port it first took
            argv = [tool("harmonic-supervise"), "--", *argv]
        super().__init__("harmonic-planner", argv, prog=prog, env=env)

    def wait_endpoint(self, timeout: float) -> str:
        """The endpoint the planner bound, from its serving line (LaunchError if it
        exits first or says nothing within ``timeout`` seconds)."""
        if self.endpoint is None:
            line = self.wait_line(SERVING.match, timeout, note=(
                COMPILE_NOTE_S, f"{self.name} is still starting: a first run compiles its "
                "numba kernels (a minute or so; later runs load them from the cache)"))
            self.endpoint = SERVING.match(line).group(1)
        return self.endpoint

    def client(self, **kw):
        """A PlannerClient of this planner (1 s, 2 tries unless ``kw`` says otherwise)."""
        from harmonic_mpi.service.client import PlannerClient
        return PlannerClient(self.endpoint, **{"timeout": 1.0, "retries": 2, "curve": self.curve, **kw})

    def wait_serving(self, timeout: float) -> None:
        """Until it answers ``status``; LaunchError if it exits first or does not
        answer within ``timeout`` seconds (numba loads its cache at start)."""
        end = time.monotonic() + timeout
        self.wait_endpoint(timeout)
        with self.client(timeout=0.25, retries=1) as c:
            try:
                ask_status(c, max(0.0, end - time.monotonic()), alive=lambda: self.proc.poll() is None)
                return
            except LaunchError:
                pass
        if self.proc.poll() is not None:
            for t in self._threads:      # its last words, for the message
                t.join(1.0)
            raise LaunchError(f"{self.name} exited with status {self.proc.returncode} "
                              f"before it served{self.tail()}")
        raise LaunchError(f"{self.name} did not answer status within {timeout:g} s{self.tail()}")


def start_planner(options, *, timeout: float = PLANNER_READY_TIMEOUT, **kw) -> PlannerProcess:
    """A PlannerProcess (``kw``: endpoint, ranks, env, prog, curve, command) once it serves; stopped
    again and LaunchError if it does not within ``timeout`` seconds."""
    planner = PlannerProcess(options, **kw)
    try:
        planner.wait_serving(timeout)
    except BaseException:
        planner.stop()
        raise
    return planner
