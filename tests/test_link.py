"""The radio link emulator: the model with a seed in-process, the relay process on 127.0.0.1."""
import json
import random
import selectors
import signal
import socket
import statistics
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from sim_robot.link import DUPLICATE_GAP, REORDER_EXTRA, Channel, Impairments, LinkEmulator

ROOT = Path(__file__).resolve().parents[1]
LOCAL = "127.0.0.1"
COUNTERS = {"received", "forwarded", "lost", "duplicated", "reordered", "overflow", "bytes",
            "errors", "pending"}


# -- the model (no sockets): exact with a seed ----------------------------------------------

def fates(imp, seed, n=2000, size=100, gap=0.001):
    ch = Channel(imp, random.Random(seed))
    return ch, [ch.admit(i * gap, size) for i in range(n)]


def test_loss_share_and_determinism_with_a_seed():
    imp = Impairments(loss=0.2, bandwidth=float("inf"))
    ch, out = fates(imp, seed=5, n=10_000)
    lost = sum(1 for due in out if not due)
    assert ch.counts["lost"] == lost
    assert abs(lost / 10_000 - 0.2) < 0.02                  # 5 binomial standard deviations
    assert fates(imp, seed=5, n=10_000)[1] == out           # same seed, same fates
    assert fates(imp, seed=6, n=10_000)[1] != out


def test_latency_and_jitter_bounds():
    ch, out = fates(Impairments(latency=0.05, jitter=0.01, bandwidth=float("inf")), seed=1)
    delays = [due[0] - i * 0.001 for i, due in enumerate(out)]
    assert all(0.04 - 1e-9 <= d <= 0.06 + 1e-9 for d in delays)
    assert abs(statistics.mean(delays) - 0.05) < 0.001
    assert min(delays) < 0.042 and max(delays) > 0.058     # the whole range is used
    _, out = fates(Impairments(latency=0.001, jitter=0.01, bandwidth=float("inf")), seed=1)
    assert min(due[0] - i * 0.001 for i, due in enumerate(out)) >= 0.0   # never negative


def test_duplicate_and_reorder_timing():
    ch, out = fates(Impairments(latency=0.02, duplicate=1.0, reorder=1.0, bandwidth=float("inf")),
                    seed=2, n=10)
    for i, due in enumerate(out):
        assert len(due) == 2
        assert due[0] == pytest.approx(i * 0.001 + 2 * 0.02 + REORDER_EXTRA)
        assert due[1] == pytest.approx(due[0] + DUPLICATE_GAP)
    assert ch.counts["duplicated"] == ch.counts["reordered"] == 10 and ch.in_flight == 20


def test_bandwidth_serialises_and_bounds_the_queue():
    ch = Channel(Impairments(bandwidth=1e6), random.Random(0))
    due = [ch.admit(0.0, 1250) for _ in range(300)]         # 10 ms each at 1 Mbit/s
    kept = [d[0] for d in due if d]
    assert 99 <= len(kept) <= 101                            # 1 s of traffic is queued
    assert ch.counts["overflow"] == 300 - len(kept)
    assert all(b - a == pytest.approx(0.01) for a, b in zip(kept, kept[1:]))
    assert ch.admit(2.0, 1250) == [pytest.approx(2.01)]      # the queue has drained by then
    slow = Channel(Impairments(bandwidth=100.0), random.Random(0))
    assert slow.admit(0.0, 1400) == [pytest.approx(112.0)]   # an empty queue always takes one
    assert slow.admit(0.0, 10) == []


def test_bad_impairments_are_user_errors():
    from harmonic_mpi.errors import UserError
    for kw in ({"loss": 1.5}, {"duplicate": -0.1}, {"latency": -1.0}, {"jitter": float("inf")},
               {"bandwidth": 0.0}, {"reorder": float("nan")}):
        with pytest.raises(UserError):
            Impairments(**kw)


def test_in_process_emulator_forwards_and_stops():
    with endpoints() as (ctl, robot):
        link = LinkEmulator((LOCAL, 0), robot.getsockname(), Impairments(latency=0.01), seed=0)
        stop, result = threading.Event(), []
        worker = threading.Thread(target=lambda: result.append(link.run(stop)))
        worker.start()
        try:
            ctl.sendto(b"hello", link.listen_address)
            data, addr = robot.recvfrom(100)
            assert data == b"hello" and addr == link.radio_address
            robot.sendto(b"world", addr)
            assert ctl.recvfrom(100) == (b"world", link.listen_address)
        finally:
            stop.set()
            worker.join(5)
            link.close()
        assert not worker.is_alive()
        c2r, r2c = result[0]["controller_to_robot"], result[0]["robot_to_controller"]
        assert (c2r["forwarded"], c2r["bytes"], r2c["forwarded"], r2c["bytes"]) == (1, 5, 1, 5)


# -- the real process ----------------------------------------------------------------------

class endpoints:
    """A controller socket and a robot socket on 127.0.0.1, closed on exit."""

    def __enter__(self):
        self.socks = []
        for _ in range(2):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind((LOCAL, 0))
            s.settimeout(2.0)
            self.socks.append(s)
        return self.socks

    def __exit__(self, *exc):
        for s in self.socks:
            s.close()


@pytest.fixture
def spawn():
    """Starts ``python -m sim_robot.link ARGS``; every process is killed at the end."""
    procs = []

    def start(*args, wait_ready=True):
        p = subprocess.Popen([sys.executable, "-m", "sim_robot.link", *args], cwd=ROOT,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs.append(p)
        if not wait_ready:
            return p, None
        line = read_line(p.stderr, 10.0)
        assert line, f"radio-link did not start: rc={p.poll()}"
        ready = json.loads(line)["ready"]
        return p, {k: (v.rpartition(":")[0], int(v.rpartition(":")[2])) for k, v in ready.items()}

    yield start
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.communicate(timeout=5)


def read_line(stream, timeout):
    with selectors.DefaultSelector() as sel:
        sel.register(stream, selectors.EVENT_READ)
        return stream.readline() if sel.select(timeout) else ""


def relay(spawn, robot, *args):
    return spawn("--listen", f"{LOCAL}:0", "--robot", f"{LOCAL}:{robot.getsockname()[1]}", *args)


def finish(p, sig=signal.SIGTERM) -> dict:
    """Stop the relay and return its counters; it must exit 0 with one JSON line."""
    p.send_signal(sig)
    out, err = p.communicate(timeout=5)
    assert p.returncode == 0, err
    lines = out.strip().splitlines()
    assert len(lines) == 1
    counters = json.loads(lines[0])
    for direction in ("controller_to_robot", "robot_to_controller"):
        assert set(counters[direction]) == COUNTERS
    return counters


def drain(sock, into, quiet=0.0, limit=5.0):
    """Append (arrival time, payload) until ``quiet`` s pass with nothing, or ``limit`` s."""
    end = time.monotonic() + limit
    sock.settimeout(quiet if quiet > 0 else 0.0)
    while time.monotonic() < end:
        try:
            into.append((time.monotonic(), sock.recv(2048)))
        except (BlockingIOError, socket.timeout):
            return into
    return into


def send_numbered(sock, address, n, every=0.0, size=8, inbox=None, robot=None):
    """Send n datagrams carrying their index (bounded: n sends), reading ``robot`` between them."""
    pad = b"\x00" * max(0, size - 8)
    for i in range(n):
        sock.sendto(struct.pack("!d", float(i)) + pad, address)
        if robot is not None:
            drain(robot, inbox)
        if every:
            time.sleep(every)


def test_forwards_both_ways_and_reports(spawn):
    with endpoints() as (ctl, robot):
        p, ready = relay(spawn, robot)
        ctl.sendto(b"ping", ready["listen"])
        data, addr = robot.recvfrom(100)
        assert data == b"ping" and addr == ready["radio"]
        robot.sendto(b"pong", addr)
        assert ctl.recvfrom(100) == (b"pong", ready["listen"])
        counters = finish(p)
    for direction in ("controller_to_robot", "robot_to_controller"):
        c = counters[direction]
        assert (c["received"], c["forwarded"], c["bytes"], c["lost"], c["pending"]) \
            == (1, 1, 4, 0, 0)


def test_loss_share_over_500_datagrams(spawn):
    with endpoints() as (ctl, robot):
        p, ready = relay(spawn, robot, "--loss", "0.2", "--seed", "11")
        got = []
        send_numbered(ctl, ready["listen"], 500, every=0.0005, inbox=got, robot=robot)
        drain(robot, got, quiet=0.5)
        c = finish(p)["controller_to_robot"]
    assert c["received"] == 500 and c["forwarded"] == len(got) and c["lost"] == 500 - len(got)
    assert 0.12 <= c["lost"] / 500 <= 0.28                   # 0.2 +- 4.5 standard deviations


def test_latency_50ms(spawn):
    with endpoints() as (ctl, robot):
        p, ready = relay(spawn, robot, "--latency", "0.05")
        delays = []
        for _ in range(15):
            sent = time.monotonic()
            ctl.sendto(b"t", ready["listen"])
            robot.recv(100)
            delays.append(time.monotonic() - sent)
        finish(p)
    assert 0.045 <= statistics.median(delays) < 1.0


def test_duplication_and_reordering_are_observed(spawn):
    with endpoints() as (ctl, robot):
        p, ready = relay(spawn, robot, "--latency", "0.02", "--duplicate", "0.3",
                         "--reorder", "0.3", "--seed", "3")
        got = []
        send_numbered(ctl, ready["listen"], 100, every=0.002, inbox=got, robot=robot)
        drain(robot, got, quiet=0.3)
        c = finish(p)["controller_to_robot"]
    order = [int(struct.unpack("!d", data[:8])[0]) for _, data in got]
    assert sorted(set(order)) == list(range(100))            # nothing lost
    assert len(order) == 100 + c["duplicated"] and c["duplicated"] > 10
    assert len(order) > len(set(order))                      # duplicates arrived
    assert c["reordered"] > 10
    assert any(b < a for a, b in zip(order, order[1:]))     # later ones overtook


def test_bandwidth_cap_1mbit(spawn):
    with endpoints() as (ctl, robot):
        p, ready = relay(spawn, robot, "--bandwidth", "1e6")
        got = []
        start = time.monotonic()
        # 1250 bytes = 10 ms at 1 Mbit/s; sent every 6 ms the queue stays under its 1 s bound
        send_numbered(ctl, ready["listen"], 200, every=0.006, size=1250, inbox=got, robot=robot)
        drain(robot, got, quiet=0.5, limit=10.0)
        c = finish(p)["controller_to_robot"]
    assert len(got) == 200 and c["overflow"] == 0 and c["bytes"] == 200 * 1250
    assert 1.8 <= got[-1][0] - start < 8.0


def test_bandwidth_queue_overflow_is_counted(spawn):
    with endpoints() as (ctl, robot):
        p, ready = relay(spawn, robot, "--bandwidth", "1e6")
        got = []
        send_numbered(ctl, ready["listen"], 300, size=1250, inbox=got, robot=robot)   # a burst
        drain(robot, got, quiet=0.5, limit=10.0)
        c = finish(p)["controller_to_robot"]
    assert c["overflow"] > 0 and c["forwarded"] == len(got)
    assert c["received"] == c["forwarded"] + c["overflow"]
    assert 90 <= len(got) <= 160                             # about 1 s of traffic got through


@pytest.mark.parametrize("args, word", [
    (["--loss", "1.5"], "--loss"),
    (["--duplicate", "-0.1"], "--duplicate"),
    (["--latency", "-0.01"], "--latency"),
    (["--jitter", "abc"], "--jitter"),
    (["--bandwidth", "0"], "--bandwidth"),
    (["--duration", "0"], "--duration"),
    (["--listen", "127.0.0.1"], "--listen"),
    (["--listen", "127.0.0.1:70000"], "--listen"),
    (["--robot", "127.0.0.1:x"], "--robot"),
    (["--seed", "1.5"], "--seed"),
])
def test_bad_arguments_exit_1_with_one_line(spawn, args, word):
    base = {"--listen": f"{LOCAL}:0", "--robot": f"{LOCAL}:9"}
    base.update(zip(args[::2], args[1::2]))
    p, _ = spawn(*[x for kv in base.items() for x in kv], wait_ready=False)
    out, err = p.communicate(timeout=10)
    assert p.returncode == 1 and out == ""
    assert len(err.strip().splitlines()) == 1 and err.startswith("radio-link: error:")
    assert word in err


def test_port_in_use_exits_1(spawn):
    with endpoints() as (busy, robot):
        p, _ = spawn("--listen", f"{LOCAL}:{busy.getsockname()[1]}",
                     "--robot", f"{LOCAL}:{robot.getsockname()[1]}", wait_ready=False)
        out, err = p.communicate(timeout=10)
    assert p.returncode == 1 and len(err.strip().splitlines()) == 1 and "cannot bind" in err


def test_robot_on_the_links_own_address_exits_1(spawn):
    with endpoints() as (free, _):
        port = free.getsockname()[1]
    # the link would relay its own output to itself forever
    p, _ = spawn("--listen", f"{LOCAL}:{port}", "--robot", f"{LOCAL}:{port}", wait_ready=False)
    out, err = p.communicate(timeout=10)
    assert p.returncode == 1 and "own --listen address" in err


def test_listen_port_zero_prints_the_ports_it_bound(spawn):
    with endpoints() as (ctl, robot):
        p, ready = relay(spawn, robot)          # --listen 127.0.0.1:0
        (host, port), (_, radio_port) = ready["listen"], ready["radio"]
        assert host == LOCAL and port > 0 and radio_port > 0
        assert ready["robot"] == robot.getsockname()
        ctl.sendto(b"x", (LOCAL, port))          # the printed port is the one that listens
        assert robot.recvfrom(10) == (b"x", (LOCAL, radio_port))
        finish(p)


def test_sigint_duration_and_periodic_stats(spawn):
    with endpoints() as (ctl, robot):
        p, ready = relay(spawn, robot)
        ctl.sendto(b"x", ready["listen"])
        robot.recv(10)
        assert finish(p, signal.SIGINT)["controller_to_robot"]["forwarded"] == 1
        p, _ = relay(spawn, robot, "--duration", "0.6", "--stats-every", "0.1")
        out, err = p.communicate(timeout=10)
    assert p.returncode == 0 and "seconds" in json.loads(out)
    periodic = [json.loads(line) for line in err.splitlines()[1:]]
    assert len(periodic) >= 2 and all("controller_to_robot" in s for s in periodic)
