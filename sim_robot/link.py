"""``radio-link``: a UDP relay between the controller and the robot that behaves like a radio.

Datagrams from the controller (on ``--listen``) go to ``--robot`` from a second socket, and
the robot's replies to that socket go back to the last controller address seen. Each
direction independently loses, delays, jitters, duplicates and reorders datagrams and
serialises them at a bandwidth cap. It does not look inside datagrams: it is the radio,
not an endpoint. One thread: a selector and a heap of datagrams due to leave.

Exit status: 0 on SIGTERM/SIGINT or after ``--duration`` (one JSON line of counters on
stdout); 1 with one line on stderr for bad arguments or an address that cannot be bound.
See docs/radio.md.
"""
from __future__ import annotations

import argparse
import heapq
import itertools
import json
import math
import random
import selectors
import signal
import socket
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass

from harmonic_mpi.errors import UserError
from harmonic_mpi.errors import ArgumentParser as _Parser
from harmonic_mpi.lines import write_line

DIRECTIONS = ("controller_to_robot", "robot_to_controller")
COUNTERS = ("received", "forwarded", "lost", "duplicated", "reordered", "overflow", "bytes",
            "errors")
DEFAULT_BANDWIDTH = 10e6       # bit/s: the paper's 10 Mbit/s Ethernet
QUEUE_DATAGRAMS = 1000         # serialisation queue: at most this many waiting...
QUEUE_SECONDS = 1.0            # ...or this much traffic ahead of a new datagram
MAX_IN_FLIGHT = 10_000         # datagrams delayed at once per direction (memory bound)
DUPLICATE_GAP = 0.001          # s after the original that a duplicate arrives
REORDER_EXTRA = 0.001          # s added to the extra latency of a reordered datagram
RECV_BYTES = 65535
READ_BATCH = 64                # datagrams read per socket per wake-up
SEND_BATCH = 256               # datagrams sent per wake-up
POLL = 0.05                    # s: the longest sleep, so a stop request is seen promptly
SOCKET_BUFFER = 1 << 20        # asked of the kernel; it may grant less


@dataclass(frozen=True)
class Impairments:
    """What the radio does to each direction."""
    loss: float = 0.0
    latency: float = 0.0
    jitter: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    bandwidth: float = DEFAULT_BANDWIDTH

    def __post_init__(self):
        for name in ("loss", "duplicate", "reorder"):
            _probability(getattr(self, name), f"--{name}")
        for name in ("latency", "jitter"):
            _seconds(getattr(self, name), f"--{name}", zero=True)
        if not (isinstance(self.bandwidth, (int, float)) and self.bandwidth > 0):
            raise UserError(f"--bandwidth {self.bandwidth!r}: must be a positive number of bit/s")


class Channel:
    """One direction of the radio as a model with no sockets: ``admit`` says when the copies
    of a datagram arriving at ``now`` leave the radio. Every datagram draws the same four
    random numbers, so with a seed the k-th datagram's fate does not depend on timing."""

    def __init__(self, impairments: Impairments, rng: random.Random,
                 queue_datagrams: int = QUEUE_DATAGRAMS, queue_seconds: float = QUEUE_SECONDS,
                 max_in_flight: int = MAX_IN_FLIGHT):
        self.imp = impairments
        self._rng = rng
        self._queue_datagrams = queue_datagrams
        self._queue_seconds = queue_seconds
        self._max_in_flight = max_in_flight
        self._departures: deque[float] = deque()   # end of serialisation, datagrams still queued
        self._free_at = -math.inf                   # when the transmitter is next idle
        self.in_flight = 0
        self.counts = dict.fromkeys(COUNTERS, 0)

    def admit(self, now: float, size: int) -> list[float]:
        imp, c, rng = self.imp, self.counts, self._rng
        c["received"] += 1
        u_loss, u_jitter, u_dup, u_reorder = rng.random(), rng.random(), rng.random(), rng.random()
        if u_loss < imp.loss:
            c["lost"] += 1
            return []
        while self._departures and self._departures[0] <= now:
            self._departures.popleft()
        departure = max(now, self._free_at) + 8 * size / imp.bandwidth
        # A datagram meeting an empty queue always goes, however slow the link.
        if self._departures and (len(self._departures) >= self._queue_datagrams
                                 or departure - now > self._queue_seconds) \
                or self.in_flight >= self._max_in_flight:
            c["overflow"] += 1
            return []
        self._departures.append(departure)
        self._free_at = departure
        delay = max(0.0, imp.latency + (2 * u_jitter - 1) * imp.jitter)
        if u_reorder < imp.reorder:
            delay += imp.latency + REORDER_EXTRA     # held back so later datagrams overtake it
            c["reordered"] += 1
        due = [departure + delay]
        if u_dup < imp.duplicate:
            due.append(due[0] + DUPLICATE_GAP)
            c["duplicated"] += 1
        self.in_flight += len(due)
        return due

    def delivered(self, size: int, ok: bool) -> None:
        """One copy left the radio (``ok``) or could not be sent."""
        self.in_flight -= 1
        if ok:
            self.counts["forwarded"] += 1
            self.counts["bytes"] += size
        else:
            self.counts["errors"] += 1

    def snapshot(self) -> dict:
        return {**self.counts, "pending": self.in_flight}


class LinkEmulator:
    """The relay. ``run(stop)`` serves until ``stop.is_set()`` or ``duration`` passes."""

    def __init__(self, listen, robot, impairments: Impairments | None = None, seed=None,
                 clock=time.monotonic):
        impairments = impairments or Impairments()
        if isinstance(listen, str):
            listen = parse_address(listen, "--listen", port_zero=True)
        self.listen = listen
        self.robot = parse_address(robot, "--robot") if isinstance(robot, str) else robot
        self._clock = clock
        base = random.Random(seed).getrandbits(64)
        # One generator per direction, so the traffic one way does not shift the other's fates.
        self.channels = [Channel(impairments, random.Random(f"{base}/{name}"))
                         for name in DIRECTIONS]
        self.controller = None               # the last address the controller sent from
        self._heap: list = []
        self._order = itertools.count()      # FIFO among equal due times
        self._started = None
        self._ear = self._radio = None
        try:
            self._ear = _udp_socket()
            self._bind(self._ear, self.listen, "--listen")
            here = self.listen_address
            if self.robot[1] == here[1] and here[0] in (self.robot[0], "0.0.0.0"):
                raise UserError(f"--robot {_fmt(self.robot)} is the link's own --listen address")
            self._radio = _udp_socket()
            try:
                # an ephemeral port, and the kernel drops datagrams from anyone but the robot
                self._radio.connect(self.robot)
            except OSError as e:
                raise UserError(f"--robot {_fmt(self.robot)}: {e.strerror or e}") from None
        except BaseException:
            self.close()
            raise

    @staticmethod
    def _bind(sock, address, what):
        try:
            sock.bind(address)
        except OSError as e:
            raise UserError(f"{what} {_fmt(address)}: cannot bind ({e.strerror or e})") from None

    @property
    def listen_address(self):
        return self._ear.getsockname()

    @property
    def radio_address(self):
        return self._radio.getsockname()

    def stats(self) -> dict:
        out = {name: ch.snapshot() for name, ch in zip(DIRECTIONS, self.channels)}
        started = self._started if self._started is not None else self._clock()
        out["seconds"] = round(self._clock() - started, 3)
        return out

    def run(self, stop=None, duration=None, stats_every=None, stats_out=None) -> dict:
        now = self._started = self._clock()
        end = now + duration if duration else math.inf
        next_stats = now + stats_every if stats_every else math.inf
        sel = selectors.SelectSelector()    # microsecond timeouts; epoll rounds up to 1 ms
        sel.register(self._ear, selectors.EVENT_READ, 0)
        sel.register(self._radio, selectors.EVENT_READ, 1)
        try:
            while not (stop is not None and stop.is_set()):
                now = self._clock()
                if now >= end:
                    break
                self._send_due(now)
                if now >= next_stats:
                    write_line(json.dumps(self.stats()), stats_out or sys.stderr)
                    next_stats = max(next_stats + stats_every, now)   # no burst after a stall
                wake = min(end, next_stats, now + POLL,
                           self._heap[0][0] if self._heap else math.inf)
                for key, _ in sel.select(max(0.0, wake - self._clock())):
                    self._read(key.fileobj, key.data)
        finally:
            sel.close()
        return self.stats()

    def _read(self, sock, direction: int) -> None:
        channel = self.channels[direction]
        now = self._clock()
        for _ in range(READ_BATCH):
            try:
                data, addr = sock.recvfrom(RECV_BYTES)
            except BlockingIOError:
                return
            except OSError:
                # An ICMP error for an earlier send (robot not listening); that send was counted.
                continue
            if direction == 0:
                self.controller = addr
            for due in channel.admit(now, len(data)):
                heapq.heappush(self._heap, (due, next(self._order), direction, data))

    def _send_due(self, now: float) -> None:
        for _ in range(SEND_BATCH):
            if not self._heap or self._heap[0][0] > now:
                return
            _, _, direction, data = heapq.heappop(self._heap)
            ok = True
            try:
                if direction == 0:
                    self._radio.send(data)
                elif self.controller is not None:
                    self._ear.sendto(data, self.controller)
                else:
                    ok = False              # the robot spoke before any controller did
            except OSError:                 # full buffer, refused: the radio lost it
                ok = False
            self.channels[direction].delivered(len(data), ok)

    def close(self) -> None:
        for sock in (self._ear, self._radio):
            if sock is not None:
                sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _udp_socket() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setblocking(False)
    for opt in (socket.SO_RCVBUF, socket.SO_SNDBUF):
        try:
            sock.setsockopt(socket.SOL_SOCKET, opt, SOCKET_BUFFER)
        except OSError:
            pass                            # a smaller buffer only means earlier kernel drops
    return sock


def _fmt(address) -> str:
    return f"{address[0]}:{address[1]}"


def parse_address(text: str, what: str, port_zero: bool = False) -> tuple:
    """``HOST:PORT`` as an IPv4 (host, port); UserError naming ``what`` otherwise."""
    host, sep, port = text.rpartition(":")
    low = 0 if port_zero else 1
    digits = port.isascii() and port.isdigit()
    if not sep or not host or not digits or not low <= int(port) <= 65535:
        raise UserError(f"{what} {text!r}: expected HOST:PORT with a port in [{low}, 65535]")
    try:
        infos = socket.getaddrinfo(host, int(port), socket.AF_INET, socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError) as e:
        why = getattr(e, "strerror", None) or e
        raise UserError(f"{what} {text!r}: unknown IPv4 host ({why})") from None
    return infos[0][4]


def _probability(x, what) -> float:
    if not (isinstance(x, (int, float)) and 0.0 <= x <= 1.0):
        raise UserError(f"{what} {x!r}: must be a probability in [0, 1]")
    return float(x)


def _seconds(x, what, zero=False) -> float:
    if not (isinstance(x, (int, float)) and math.isfinite(x) and (x >= 0 if zero else x > 0)):
        raise UserError(f"{what} {x!r}: must be a {'non-negative' if zero else 'positive'} "
                        f"finite number of seconds")
    return float(x)




def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="radio-link",
                description="Relay UDP between controller and robot like a lossy radio.")
    p.add_argument("--listen", required=True, metavar="HOST:PORT",
                   help="where the controller sends")
    p.add_argument("--robot", required=True, metavar="HOST:PORT", help="where the robot listens")
    p.add_argument("--loss", type=_number, default=0.0, metavar="P", help="drop probability")
    p.add_argument("--latency", type=_number, default=0.0, metavar="S", help="one-way delay (s)")
    p.add_argument("--jitter", type=_number, default=0.0, metavar="S",
                   help="delay varies uniformly by +-S (never below 0)")
    p.add_argument("--duplicate", type=_number, default=0.0, metavar="P",
                   help="duplicate probability")
    p.add_argument("--reorder", type=_number, default=0.0, metavar="P",
                   help="probability a datagram is held an extra latency + 1 ms")
    p.add_argument("--bandwidth", type=_number, default=DEFAULT_BANDWIDTH, metavar="BITS_PER_S",
                   help="serialisation rate per direction (default 10e6, 'inf' for none)")
    p.add_argument("--seed", type=int, default=None, metavar="N", help="repeatable fates")
    p.add_argument("--stats-every", type=_number, default=None, metavar="S",
                   help="print the counters to stderr every S seconds")
    p.add_argument("--duration", type=_number, default=None, metavar="S",
                   help="exit after S seconds")
    return p


def main(argv=None) -> int:
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):       # before binding: a prompt kill still reports
        signal.signal(sig, lambda *_: stop.set())
    try:
        args = build_parser().parse_args(argv)
        for name in ("stats_every", "duration"):
            if getattr(args, name) is not None:
                _seconds(getattr(args, name), "--" + name.replace("_", "-"))
        imp = Impairments(loss=args.loss, latency=args.latency, jitter=args.jitter,
                          duplicate=args.duplicate, reorder=args.reorder, bandwidth=args.bandwidth)
        link = LinkEmulator(args.listen, args.robot, imp, seed=args.seed)
    except UserError as e:
        print(f"radio-link: error: {e}", file=sys.stderr)
        return 1
    with link:
        ready = {"listen": _fmt(link.listen_address), "robot": _fmt(link.robot),
                 "radio": _fmt(link.radio_address)}
        write_line(json.dumps({"ready": ready}), sys.stderr)
        counters = link.run(stop, duration=args.duration, stats_every=args.stats_every)
    try:
        write_line(json.dumps(counters))
    except BrokenPipeError:
        pass                                # nobody is reading; the exit is still clean
    return 0


if __name__ == "__main__":
    sys.exit(main())
