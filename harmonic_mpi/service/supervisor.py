"""The planner job's supervisor (``harmonic-supervise``, docs/service.md): it starts
the ``mpiexec`` job, and when the job ends abnormally (a rank lost, killed, hung) it
starts it again at once, with back-off, on the same endpoint, so that clients
reconnect by themselves (their Lazy Pirate retries).  MPI has no repair without
ULFM: a job that lost a rank is restarted, not mended, as Kubernetes' and Docker's
restart policies do for a container, with a bound on the restarts in a window.

Each restart is one line on stderr naming its cause (the job's own last error
line: a lost rank's sentinel names the rank, its host and the signal).  The job learns
its restart count and the last cause from ``SPOTT_SUPERVISOR`` (JSON), and its
``status`` reply gives them under ``supervisor``."""
from __future__ import annotations

import collections
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

from ..lines import write_line
from ..orphans import die_with_parent

ENV = "SPOTT_SUPERVISOR"          # the job's restart count and last cause (JSON)
TAIL_LINES = 40                   # of the job's output, kept for the cause
STOP_GRACE_S = 10.0               # a stopped job's time to exit before SIGKILL
PROBE_S = 5.0                     # a host that has not answered by then is down
HOST_WATCH_S = 5.0                # a running job's hosts are asked this often, and one
HOST_MISSES = 2                   # that misses this many in a row is lost whole

# A killed rank names itself: its sentinel (``mpi.sentinel``) says "harmonic-planner:
# error: lost rank 2 (pid 1234 on w2): killed by SIGKILL" on stderr.  Hydra's own
# report, on stdout, names a pid of its choosing (in a run here, rank 0's, for a
# killed rank 2), so only its signal is kept, for a job that said nothing.
_SIGNAL = re.compile(r"KILLED BY SIGNAL: (\d+)|\(signal (\d+)\)")
_ERROR = re.compile(r"^(harmonic-planner|harmonic-plan): error: (.*)$")
# a sentinel's word on its rank, killed: the job cannot go on (mpi.sentinel)
_LOST = re.compile(r"^(harmonic-planner|harmonic-plan): error: lost rank \d+ \(pid \d+ on ")
LOST_GRACE_S = 2.0                # a lost rank's job, ended here, before SIGKILL


@dataclass
class Policy:
    """At most ``max_restarts`` restarts within any ``window_s`` seconds; the n-th
    restart in a row waits ``backoff_s * 2**(n-1)``, at most ``max_backoff_s``."""
    max_restarts: int = 5
    window_s: float = 60.0
    backoff_s: float = 0.25
    max_backoff_s: float = 8.0

    def __post_init__(self):
        if (self.max_restarts < 0 or not 0 < self.window_s < math.inf
                or not 0 <= self.backoff_s < math.inf):
            raise ValueError("--max-restarts must be at least 0, --window positive and "
                             "--backoff at least 0, both finite")


@dataclass
class History:
    """The restarts so far: their times (for the window), the last cause, and when the
    last failed job's exit was seen (unix seconds)."""
    policy: Policy
    times: collections.deque = field(default_factory=collections.deque)
    count: int = 0
    last_cause: str | None = None
    last_exit: float | None = None

    def allow(self, now: float) -> bool:
        while self.times and now - self.times[0] > self.policy.window_s:
            self.times.popleft()
        return len(self.times) < self.policy.max_restarts

    def record(self, now: float, cause: str, exit_unix: float | None = None) -> float:
        """Count a restart; the back-off before it."""
        self.times.append(now)
        self.count += 1
        self.last_cause, self.last_exit = cause, exit_unix
        p = self.policy
        return min(p.backoff_s * 2 ** (len(self.times) - 1), p.max_backoff_s)

    def env(self, started: float | None = None, hosts=None, dropped=None) -> str:
        """What the job is told (``status.supervisor``): ``started`` is when it was;
        with a host pool, the hosts it was given and those dropped."""
        return json.dumps({"restarts": self.count, "last_cause": self.last_cause,
                           "last_exit": self.last_exit, "started": started,
                           "hosts": hosts, "dropped": dropped})


class NoStart(Exception):
    """The job's command cannot be run at all: no restart can help."""


class NoHosts(Exception):
    """Fewer hosts answer than the job needs: a failed start, as a failed job is."""


def tcp_probe(port: int, timeout: float = PROBE_S) -> Callable[[str], bool]:
    """A host answers when it accepts a TCP connection on ``port`` (sshd's, say)."""
    def probe(host: str) -> bool:
        try:
            with socket.create_connection((host, port), timeout=timeout):
                return True
        except OSError:
            return False
    return probe


def exec_probe(command: list, timeout: float = PROBE_S) -> Callable[[str], bool]:
    """A host answers when ``command HOST true`` exits 0 in time: the launcher mpiexec
    uses (``ssh``, or ``scripts/netns_launcher.sh``), asked to do nothing."""
    def probe(host: str) -> bool:
        try:
            return subprocess.run([*command, host, "true"], stdin=subprocess.DEVNULL,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                  timeout=timeout).returncode == 0
        except (OSError, subprocess.TimeoutExpired):
            return False
    return probe


class HostPool:
    """The hosts a job may use, asked before each start which of them answer: a host
    that does not is dropped from that start, and taken back at the first start it
    answers again.  ``names``: a list, or a callable giving it anew each time (a DNS
    name's addresses, which change as containers come and go)."""

    def __init__(self, names, probe: Callable[[str], bool], least: int = 1):
        if least < 1:
            raise ValueError("at least one host must answer (--min-hosts >= 1)")
        self._names, self.probe, self.least = names, probe, least
        self.used: list | None = None           # the last start's hosts
        self.dropped: list = []

    def names(self) -> list:
        return list(self._names() if callable(self._names) else self._names)

    def ask(self, names: list) -> list:
        """Whether each of ``names`` answers, asked at once: a host gone costs its
        probe's timeout, not one a host."""
        if len(names) <= 1:
            return [self.probe(h) for h in names]
        from concurrent.futures import ThreadPoolExecutor
        with ThreadPoolExecutor(min(len(names), 16)) as pool:
            return list(pool.map(self.probe, names))

    def pick(self) -> tuple[list, str | None]:
        """The hosts that answer, in order, and a line on what changed since the last
        start (None if nothing did); NoHosts when fewer than ``least`` answer."""
        names = self.names()
        answers = self.ask(names)
        up = [h for h, ok in zip(names, answers) if ok]
        down = [h for h in names if h not in up]
        if len(up) < self.least:
            raise NoHosts(f"{len(up)} of the {self.least} hosts needed answer"
                          + (f" (down: {', '.join(down)})" if down else ""))
        before, was_dropped = self.used, set(self.dropped)
        self.used = up
        self.dropped = sorted(set(self.dropped + down + [h for h in before or () if h not in up])
                              - set(up))
        if before is None:
            return up, (None if not down else
                        f"hosts {', '.join(up)} ({', '.join(down)} down: not used)")
        gone = [h for h in before if h not in up]
        back = [h for h in up if h not in before and h in was_dropped]
        new = [h for h in up if h not in before and h not in was_dropped]
        said = [f"{', '.join(gone)} dropped (not answering)"] if gone else []
        said += [f"{', '.join(back)} taken back"] if back else []
        said += [f"{', '.join(new)} joined"] if new else []
        return up, (f"hosts {', '.join(up)} ({'; '.join(said)})" if said else None)


def cause_of(returncode: int | None, tail: list) -> str:
    """One line: the job's last error line (a lost rank names itself, its host and its
    signal) or else mpiexec's word on the signal, then the exit status (None: the
    supervisor ended the job)."""
    errors = [m.group(2) for m in map(_ERROR.match, tail) if m]
    sig = _SIGNAL.search("\n".join(tail))
    parts = errors[-1:]
    if not errors and sig:
        num = int(sig.group(1) or sig.group(2))
        try:
            parts.append(f"a rank was killed by {signal.Signals(num).name}")
        except ValueError:
            parts.append(f"a rank was killed by signal {num}")
    if returncode is None:
        parts.append("the job ended by the supervisor")
    elif returncode < 0:
        parts.append(f"mpiexec killed by {signal.Signals(-returncode).name}")
    else:
        parts.append(f"exit status {returncode}")
    return "; ".join(parts)


PICK_KEPT_S = 2.0          # the hosts asked at an exit serve a restart this soon after


class Supervisor:
    """Runs ``argv`` (the job) until it ends cleanly, is stopped, or fails more often
    than the policy allows.  With a ``pool``, each start first asks which hosts
    answer and builds the job for them (``argv(hosts)``); too few is a failed start.
    ``run`` gives the exit status: 0 after a clean end or a stop, 1 after giving up."""

    def __init__(self, argv, policy: Policy, prog: str = "harmonic-supervise",
                 out=None, err=None, pool: HostPool | None = None, watch_s: float | None = None):
        # argv: the job's command, or with a pool a callable of the hosts that answer
        self.job = argv if callable(argv) else (lambda hosts, fixed=list(argv): fixed)
        self.policy, self.prog, self.pool = policy, prog, pool
        self.watch_s = watch_s           # with a pool: ask the running job's hosts this often
        self.out, self.err = out or sys.stdout, err or sys.stderr
        self.history = History(policy)
        self.proc = None
        self.stopping = False
        self._lock = threading.Lock()
        self._asked = None               # (monotonic, pick()) made at the last exit

    def stop(self, *_):
        """SIGTERM or SIGINT: the job is stopped and not restarted."""
        self.stopping = True
        with self._lock:
            proc = self.proc
        if proc is not None and proc.poll() is None:
            try:
                proc.send_signal(signal.SIGTERM)
            except ProcessLookupError:
                pass

    def _say(self, text: str):
        write_line(f"{self.prog}: {text}", self.err)

    def _start(self, argv: list, hosts: list | None):
        """The job, and threads that pass its stdout and stderr on line by line and
        keep their last lines (hydra reports a dead rank on stdout, the job its errors
        on stderr)."""
        dropped = None if self.pool is None else self.pool.dropped
        env = {**os.environ, ENV: self.history.env(time.time(), hosts, dropped)}
        # in the supervisor's own process group, so that whoever stops the group (a
        # terminal's Ctrl-C, spott-demo's stop) stops the job too; and told to go with
        # the supervisor, should it be killed alone
        proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, errors="replace", env=env,
                                preexec_fn=_die_with_parent)
        tail = collections.deque(maxlen=TAIL_LINES)
        lost = threading.Event()

        def relay(stream, out):
            for line in stream:
                line = line.rstrip("\n")
                tail.append(line)
                write_line(line, out)
                if _LOST.match(line):
                    lost.set()
        readers = [threading.Thread(target=relay, args=(proc.stdout, self.out), daemon=True),
                   threading.Thread(target=relay, args=(proc.stderr, self.err), daemon=True)]
        for t in readers:
            t.start()
        with self._lock:
            self.proc = proc
        return proc, readers, tail, lost

    def _wait(self, proc, lost: threading.Event) -> int | None:
        """The job's exit status; a stop gives it STOP_GRACE_S, then SIGKILL.  A rank
        lost ends the job here: hydra ends it by itself when the rank was on its own
        host, but for one on another host it waited (measured on namespace hosts: 36 s,
        until rank 0's ping went unanswered for --mpi-timeout).  None: ended so."""
        while True:
            try:
                return proc.wait(timeout=0.05)
            except subprocess.TimeoutExpired:
                pass
            if lost.is_set() and not self.stopping:
                proc.terminate()
                try:
                    proc.wait(timeout=LOST_GRACE_S)
                except subprocess.TimeoutExpired:
                    proc.kill()
                proc.wait()
                return None                      # a failure, whatever mpiexec said
            if self.stopping:
                try:
                    return proc.wait(timeout=STOP_GRACE_S)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    return proc.wait()

    def _once(self) -> tuple[int | None, str, float, list]:
        """Start the job and wait for it: its exit status (None: it could not start
        for want of hosts), the cause of a failure, when the exit was seen, and the
        hosts the watch found gone (named in the cause)."""
        hosts = None
        if self.pool is not None:
            asked, self._asked = self._asked, None
            if asked is not None and time.monotonic() - asked[0] <= PICK_KEPT_S:
                hosts, change = asked[1]         # asked at the exit just now
            else:
                try:
                    hosts, change = self.pool.pick()
                except NoHosts as e:
                    return None, str(e), time.time(), []
            if change:
                self._say(change)
        argv = self.job(hosts)
        try:
            proc, readers, tail, lost = self._start(argv, hosts)
        except OSError as e:
            raise NoStart(f"cannot start {argv[0]}: {e.strerror or e}") from None
        gone, done = [], threading.Event()
        if self.watch_s and hosts:
            watch = threading.Thread(target=self._watch_hosts, args=(hosts, lost, gone, done),
                                     daemon=True)
            watch.start()
        code = self._wait(proc, lost)
        done.set()
        exit_unix = time.time()
        for t in readers:
            t.join(timeout=5.0)
        cause = cause_of(code, list(tail))
        if gone:
            cause = f"{', '.join(gone)} stopped answering while the job ran; {cause}"
        return code, cause, exit_unix, gone

    def _watch_hosts(self, hosts: list, lost: threading.Event, gone: list,
                     done: threading.Event) -> None:
        """While the job runs, ask its hosts every ``watch_s``; one that misses
        HOST_MISSES answers in a row is lost whole, and the job is ended (``lost``).
        MPI cannot say so in bounded time wherever the job waits: a slave's set-up
        status may take minutes (a cold compile), and a host whose network went down
        before its sockets closed leaves no reset and no sentinel."""
        misses = dict.fromkeys(hosts, 0)
        while not done.wait(self.watch_s):
            for h, ok in zip(hosts, self.pool.ask(hosts)):
                misses[h] = 0 if ok else misses[h] + 1
            out = [h for h in hosts if misses[h] >= HOST_MISSES]
            if out and not done.is_set():
                gone.extend(out)
                lost.set()
                return

    def _hosts_now(self, cause: str, named=()) -> str:
        """A job that ended with no rank named (a host gone whole: its sentinel with it,
        and mpiexec says only ``exit status 255``): the hosts are asked now, and those
        that no longer answer join the cause (but those ``named`` there already).  The
        answer serves the restart that follows, so that no host is asked twice."""
        if self.pool is None or "lost rank" in cause:
            return cause
        before = list(self.pool.used or [])
        try:
            picked = self.pool.pick()
        except NoHosts as e:
            return f"{cause}; {e}"
        self._asked = (time.monotonic(), picked)
        gone = [h for h in before if h not in picked[0] and h not in named]
        return f"{cause}; {', '.join(gone)} not answering" if gone else cause

    def run(self) -> int:
        while True:
            try:
                code, cause, exit_unix, named = self._once()
            except NoStart as e:
                self._say(f"error: {e}")
                return 1
            if code == 0 or self.stopping:          # a clean end, or stopped: no restart
                return 0
            now = time.monotonic()
            if not self.history.allow(now):
                p = self.policy
                self._say(f"error: gave up after {len(self.history.times)} restarts within "
                          f"{p.window_s:g} s; the last cause: {cause}")
                return 1
            cause = self._hosts_now(cause, named)
            delay = self.history.record(now, cause, exit_unix)
            self._say(f"restart {self.history.count} in {delay:g} s: {cause}")
            deadline = time.monotonic() + delay
            while not self.stopping and time.monotonic() < deadline:
                time.sleep(min(0.05, max(0.0, deadline - time.monotonic())))
            if self.stopping:
                return 0


def _die_with_parent():
    """The job gets SIGTERM when the supervisor dies."""
    die_with_parent(signal.SIGTERM)   # not Linux: the group's signals still reach the job


def from_env() -> dict | None:
    """The supervisor's word to the job (``status``'s ``supervisor``), or None."""
    try:
        got = json.loads(os.environ.get(ENV) or "null")
        restarts = int(got["restarts"])
    except (ValueError, TypeError, KeyError):
        return None
    cause = got.get("last_cause")
    out = {"restarts": restarts, "last_cause": cause if isinstance(cause, str) else None}
    for key in ("last_exit", "started"):          # unix seconds (scripts/bench_recovery.py)
        value = got.get(key)
        out[key] = float(value) if isinstance(value, (int, float)) and math.isfinite(value) else None
    for key in ("hosts", "dropped"):              # with a host pool
        value = got.get(key)
        out[key] = [str(h) for h in value] if isinstance(value, list) else None
    return out
