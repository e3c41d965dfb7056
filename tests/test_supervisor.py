"""harmonic-supervise: the planner job started again when it fails, on the same
endpoint, within a bound; a clean end not restarted; the causes named."""
import os
import signal
import subprocess
import time
import uuid

import pytest

from conftest import OFFICE, rank_worker, read_lines, tool
from controller.launch import ask_status
from harmonic_mpi.service.client import PlannerClient
from harmonic_mpi.service.supervisor import History, HostPool, NoHosts, Policy, cause_of

SUPERVISE = tool("harmonic-supervise")
PLANNER = tool("harmonic-planner")
MPIEXEC = tool("mpiexec")
needs = pytest.mark.skipif(not (SUPERVISE and PLANNER), reason="the installed harmonic-supervise "
                                                              "or harmonic-planner is missing")


# -- the policy and the causes ---------------------------------------------------------

def test_the_restarts_in_a_window_are_bounded_and_back_off():
    h = History(Policy(max_restarts=3, window_s=10.0, backoff_s=0.5, max_backoff_s=1.5))
    delays = []
    for t in (0.0, 1.0, 2.0):
        assert h.allow(t)
        delays.append(h.record(t, f"cause {t}"))
    assert delays == [0.5, 1.0, 1.5] and h.count == 3 and h.last_cause == "cause 2.0"
    assert not h.allow(5.0)                  # three within 10 s: give up
    assert h.allow(10.5)                     # the first has left the window
    assert h.record(10.5, "later") == 1.5    # still two in the window: the back-off stays up


def test_a_cause_names_the_lost_rank_its_host_and_the_signal():
    """A killed rank's sentinel names it on stderr; hydra's banner (stdout) names a pid
    of its choosing, so only its signal counts, where the job said nothing."""
    banner = ["=" * 83, "=   BAD TERMINATION OF ONE OF YOUR APPLICATION PROCESSES",
              "=   PID 4240 RUNNING AT w2", "=   EXIT CODE: 9",
              "YOUR APPLICATION TERMINATED WITH THE EXIT STRING: Killed (signal 9)"]
    said = ["harmonic-planner: serving office.map on tcp://127.0.0.1:5555 with 2 relaxing ranks",
            "harmonic-planner: error: lost rank 2 (pid 4242 on w2): killed by SIGKILL"]
    assert cause_of(9, said + banner) == \
        "lost rank 2 (pid 4242 on w2): killed by SIGKILL; exit status 9"
    assert cause_of(9, banner) == "a rank was killed by SIGKILL; exit status 9"
    assert cause_of(-15, []) == "mpiexec killed by SIGTERM"
    assert cause_of(None, said) == \
        "lost rank 2 (pid 4242 on w2): killed by SIGKILL; the job ended by the supervisor"
    assert cause_of(1, ["harmonic-planner: error: --map x.map: no such file"]) == \
        "--map x.map: no such file; exit status 1"


def test_a_host_pool_drops_a_silent_host_and_takes_it_back():
    up = {"a", "b", "c"}
    pool = HostPool(["a", "b", "c"], lambda h: h in up, least=2)
    assert pool.pick() == (["a", "b", "c"], None) and pool.dropped == []
    up.discard("b")
    assert pool.pick() == (["a", "c"], "hosts a, c (b dropped (not answering))")
    assert pool.dropped == ["b"]
    assert pool.pick() == (["a", "c"], None) and pool.dropped == ["b"]     # still down: said once
    up.discard("c")
    with pytest.raises(NoHosts, match=r"^1 of the 2 hosts needed answer \(down: b, c\)$"):
        pool.pick()
    up.update({"b", "c"})
    assert pool.pick() == (["a", "b", "c"], "hosts a, b, c (b taken back)")
    assert pool.dropped == []
    names = [["a"], ["a", "d"]]                  # a DNS name's addresses, changing
    grown = HostPool(lambda: names.pop(0), lambda h: True)
    assert grown.pick() == (["a"], None)
    assert grown.pick() == (["a", "d"], "hosts a, d (d joined)")


def test_a_host_gone_whole_is_named_in_the_cause_and_asked_once(tmp_path):
    """A job that ends with no rank named (a container killed: mpiexec says only exit
    status 255) has the hosts asked at once; the one that no longer answers joins the
    restart's cause, and that answer serves the restart (each host asked once)."""
    import io
    import sys
    from harmonic_mpi.service.supervisor import Supervisor
    asked, up = [], {"a", "b"}
    marker = tmp_path / "ran"

    def probe(h):
        asked.append(h)
        return h in up

    starts = []

    def job(hosts):
        # the first job (on a and b) loses b and exits 255; the second, on a, ends cleanly
        starts.append(hosts)
        up.discard("b")
        return [sys.executable, "-c", f"import pathlib, sys; p = pathlib.Path({str(marker)!r}); "
                f"first = not p.exists(); p.touch(); sys.exit(255 if first else 0)"]

    pool = HostPool(["a", "b"], probe)
    err = io.StringIO()
    sup = Supervisor(job, Policy(backoff_s=0.01), "sup", err=err, pool=pool)
    assert sup.run() == 0 and starts == [["a", "b"], ["a"]]
    lines = err.getvalue().splitlines()
    restart = [x for x in lines if x.startswith("sup: restart 1")]
    assert restart and restart[0].endswith("exit status 255; b not answering"), lines
    assert "sup: hosts a (b dropped (not answering))" in lines, lines
    assert sorted(asked) == ["a", "a", "b", "b"], asked     # 2 starts, each host asked once a start


def test_a_host_lost_while_the_job_runs_ends_it_and_the_job_starts_again_without_it(tmp_path):
    """The running job's hosts are asked every watch_s: b misses two answers in a row,
    so the job (which would sleep a minute: MPI waiting on a host gone whole) is ended
    by the supervisor and started again on a alone; a one-off miss (c) is no loss."""
    import io
    import sys
    from harmonic_mpi.service.supervisor import Supervisor
    answers = {"a": iter([True] * 1000), "b": iter([True] * 2 + [False] * 1000),
               "c": iter([True, False] + [True] * 1000)}
    marker = tmp_path / "ran"
    starts = []

    def job(hosts):
        starts.append(hosts)
        return [sys.executable, "-c", f"import pathlib, sys, time; p = pathlib.Path({str(marker)!r}); "
                f"first = not p.exists(); p.touch(); time.sleep(60 if first else 0)"]

    pool = HostPool(["a", "b", "c"], lambda h: next(answers[h]))
    err = io.StringIO()
    sup = Supervisor(job, Policy(backoff_s=0.01), "sup", err=err, pool=pool, watch_s=0.05)
    assert sup.run() == 0
    lines = err.getvalue().splitlines()
    assert starts == [["a", "b", "c"], ["a", "c"]], lines
    restart = [x for x in lines if x.startswith("sup: restart 1")]
    assert restart == ["sup: restart 1 in 0.01 s: b stopped answering while the job ran; "
                       "the job ended by the supervisor"], lines
    assert "sup: hosts a, c (b dropped (not answering))" in lines, lines


def test_without_a_watch_the_hosts_are_asked_only_before_a_start(tmp_path):
    import sys
    from harmonic_mpi.service.supervisor import Supervisor
    asked = []
    pool = HostPool(["a"], lambda h: asked.append(h) or True)
    sup = Supervisor(lambda hosts: [sys.executable, "-c", "import time; time.sleep(0.5)"],
                     Policy(), "sup", pool=pool)
    assert sup.run() == 0 and asked == ["a"]


@pytest.mark.parametrize("args, words", [
    ([], "after --"),
    (["--"], "after --"),
    (["--window", "0", "--", "true"], "--window positive"),
    (["--backoff", "nan", "--", "true"], "--backoff at least 0"),
    (["--max-restarts", "x", "--", "true"], "--max-restarts"),
    (["--bogus", "--", "true"], "unrecognized arguments"),
    (["--probe-exec", "ssh", "--", "true"], "need --hosts"),
    (["--hosts", "a,b", "--", "mpiexec", "-n", "2"], "must name {hosts}"),
    (["--hosts", ",", "--", "x", "{hosts}"], "at least one host"),
    (["--hosts", "a", "--min-hosts", "0", "--", "x", "{hosts}"], "--min-hosts >= 1"),
    (["--hosts", "a", "--watch", "-1", "--", "x", "{hosts}"], "--watch -1: give seconds"),
    (["--hosts", "a", "--watch", "inf", "--", "x", "{hosts}"], "--watch inf: give seconds"),
    (["--hosts", "a", "--probe-port", "70000", "--", "x", "{hosts}"], "1 to 65535"),
    (["--hosts", "a", "--probe-exec", "ssh", "--probe-port", "22", "--", "x", "{hosts}"],
     "not allowed with"),
])
@needs
def test_bad_arguments_are_one_line_and_exit_1(args, words):
    r = subprocess.run([SUPERVISE, *args], capture_output=True, text=True, timeout=30)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 1 and len(lines) == 1, r.stderr
    assert lines[0].startswith("harmonic-supervise: error:") and words in lines[0]


# -- real jobs -------------------------------------------------------------------------

@needs
def test_a_job_that_fails_at_set_up_every_time_gives_up_after_the_bound(tmp_path):
    missing = tmp_path / "nowhere.map"
    r = subprocess.run([SUPERVISE, "--max-restarts", "2", "--window", "60", "--backoff", "0.05",
                        "--", PLANNER, "--map", str(missing), "--bind", "tcp://127.0.0.1:0"],
                       capture_output=True, text=True, timeout=120)
    lines = r.stderr.strip().splitlines()
    own = [x for x in lines if x.startswith("harmonic-supervise:")]
    assert r.returncode == 1, r.stderr
    assert [x.split(" in ")[0] for x in own[:2]] == ["harmonic-supervise: restart 1",
                                                      "harmonic-supervise: restart 2"]
    assert len(own) == 3 and own[2].startswith("harmonic-supervise: error: gave up after 2 "
                                               "restarts within 60 s; the last cause: ")
    assert str(missing) in own[2] and own[2].endswith("exit status 1")
    # the job ran three times, and its own error lines came through
    assert sum(x.startswith("harmonic-planner: error:") for x in lines) == 3


def _start(tmp_path, *job, tag):
    env = {**os.environ, "SPOTT_TEST_TAG": tag}
    proc = subprocess.Popen([SUPERVISE, "--backoff", "0.05", "--", *map(str, job)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    proc.seen = []
    return read_lines(proc)


def _end(proc) -> list:
    """Every line the supervisor wrote on stderr, once it has exited (killed if not)."""
    if proc.poll() is None:
        proc.kill()
        proc.wait()
    while (line := proc.lines.get(timeout=5)) is not None:
        proc.seen.append(line)
    return proc.seen


def _serving(proc, timeout=120.0) -> str:
    """The endpoint of the job's next serving line (relayed by the supervisor); the
    lines read on the way are kept in ``proc.seen``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            line = proc.lines.get(timeout=max(0.1, deadline - time.monotonic()))
        except Exception:                         # queue.Empty: keep to the deadline
            continue
        if line is None:
            pytest.fail(f"the supervisor exited with {proc.wait()} before the job served")
        proc.seen.append(line)
        if " serving " in line:
            return line.split(" on ")[1].split()[0]
    pytest.fail(f"no serving line within {timeout:g} s")


TICK_S = 0.02            # a process's creation is known to the kernel's tick (10 ms), floored


def _status(endpoint, timeout=60.0) -> dict:
    with PlannerClient(endpoint, timeout=0.5, retries=1) as c:
        return ask_status(c, timeout)


@needs
def test_a_clean_shutdown_is_not_restarted(tmp_path):
    proc = _start(tmp_path, PLANNER, "--map", OFFICE, "--bind", "tcp://127.0.0.1:0",
                  tag=uuid.uuid4().hex)
    try:
        endpoint = _serving(proc)
        assert not endpoint.endswith(":0")       # the supervisor gave it a port of its own
        before = time.time()
        st = _status(endpoint)
        sup = st["supervisor"]
        assert {k: sup[k] for k in ("restarts", "last_cause", "last_exit")} == \
            {"restarts": 0, "last_cause": None, "last_exit": None}
        # the job's start-up, in order, after the supervisor started it
        marks = st["startup"]
        assert list(marks) == ["process", "main", "map", "warm", "serving"], marks
        times = list(marks.values())
        assert times == sorted(times) and times[-1] <= before, marks
        assert sup["started"] - TICK_S <= marks["process"], (sup, marks)
        with PlannerClient(endpoint, timeout=2.0, retries=1) as c:
            c.request("shutdown")
        assert proc.wait(timeout=30) == 0
    finally:
        said = _end(proc)
    assert not any(x.startswith("harmonic-supervise:") for x in said), said


@pytest.mark.slow
@needs
@pytest.mark.skipif(not MPIEXEC, reason="no mpiexec on PATH or beside Python")
def test_a_killed_slave_brings_the_job_back_on_the_same_endpoint(tmp_path):
    tag = uuid.uuid4().hex
    proc = _start(tmp_path, MPIEXEC, "-n", 3, PLANNER, "--map", OFFICE, "--bind",
                  "tcp://127.0.0.1:0", "--mpi-timeout", 10, tag=tag)
    try:
        endpoint = _serving(proc)
        st = _status(endpoint)
        assert st["supervisor"]["restarts"] == 0 and len(st["hosts"]) == 3
        victim = rank_worker(tag, 2)
        killed = time.time()
        os.kill(victim, signal.SIGKILL)
        assert _serving(proc) == endpoint        # the new job, on the same endpoint
        st = _status(endpoint)
        sup = st["supervisor"]
        assert sup["restarts"] == 1, sup
        assert killed < sup["last_exit"] < sup["started"] < st["startup"]["process"], (sup, st)
        assert sup["last_cause"].startswith(f"lost rank 2 (pid {victim} on "), sup
        # ended by hydra (the rank was on its host) or by the supervisor, whichever first
        assert sup["last_cause"].endswith(("killed by SIGKILL; exit status 9",
                                           "killed by SIGKILL; the job ended by the supervisor")), sup
        assert len(st["hosts"]) == 3 and rank_worker(tag, 2) != victim
        proc.send_signal(signal.SIGTERM)         # stopped: not restarted
        assert proc.wait(timeout=60) == 0
    finally:
        said = _end(proc)
    own = [x for x in said if x.startswith("harmonic-supervise:")]
    assert len(own) == 1 and own[0].startswith("harmonic-supervise: restart 1 in "), said
    assert "SIGKILL" in own[0]


@pytest.mark.slow
@needs
@pytest.mark.skipif(not MPIEXEC, reason="no mpiexec on PATH or beside Python")
def test_the_recovery_benchmark_splits_a_kill_into_its_phases(tmp_path):
    """scripts/bench_recovery.py --kills 1: one SIGKILL of the last slave, and the time
    to the new job's first command laid out in phases that follow each other."""
    import json
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    out, png = tmp_path / "recovery.json", tmp_path / "recovery.png"
    r = subprocess.run([sys.executable, str(root / "scripts" / "bench_recovery.py"), "--kills", "1",
                        "--json", str(out), "--png", str(png)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    got = json.loads(out.read_text())
    (kill,) = got["kills"]
    phases = ["notice", "restart", "launch", "imports", "map", "kernels", "bind", "goal", "field"]
    assert all(kill[p] >= -TICK_S for p in phases), kill        # in order, each after the last
    assert abs(sum(kill[p] for p in phases) - kill["total"]) < 1e-6, kill
    assert kill["restart"] >= 0.25 and kill["cause"].startswith("lost rank 2 "), kill
    t = got["targets"]["recovery_s"]
    assert t["target"] == 5.0 and t["pass"] == (t["max"] <= 5.0), t
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
