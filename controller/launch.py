"""What the launchers (spott-demo, spott-node) and the test and benchmark harnesses
share: the planner's options, free loopback ports, and child processes that are
started in their own session and always reaped."""
from __future__ import annotations

import atexit
import collections
import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

GRACE = 5.0                 # seconds between SIGTERM and SIGKILL
# the planner plans for the robot's disc (0.23 m and a margin) on three levels
PLANNER_OPTIONS = ["--radius", "0.25", "--levels", "3"]

_ALIVE: list["Child"] = []  # every child still to be reaped, for the atexit guard


class LaunchError(Exception):
    """A one-line failure: a failed start, a process that died or was not ready."""


class Child:
    """One process in its own session (process group), with its output collected."""

    def __init__(self, name: str, argv: list[str], prog: str = "spott-demo"):
        self.name, self.prog = name, prog
        self.argv = argv
        self.stderr: collections.deque[str] = collections.deque(maxlen=200)
        self.stdout: list[str] = []
        self._cond = threading.Condition()
        try:
            self.proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                         stderr=subprocess.PIPE, text=True, bufsize=1,
                                         start_new_session=True)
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

    def wait_line(self, match, timeout: float) -> str:
        """The first stderr line for which ``match(line)`` holds; LaunchError if the
        process exits first or nothing comes within ``timeout`` seconds."""
        end = time.monotonic() + timeout
        with self._cond:
            while True:
                for line in list(self.stderr):
                    if match(line):
                        return line
                if self.proc.poll() is not None and not any(t.is_alive() for t in self._threads):
                    raise LaunchError(f"{self.name} exited with status {self.proc.returncode} "
                                    f"before it was ready{self.tail()}")
                left = end - time.monotonic()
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
    for child in list(_ALIVE):
        signal_group(child.pid, signal.SIGKILL)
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
