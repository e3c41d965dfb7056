"""Shared fixtures and helpers: where the real benchmark maps are, small maps made
here, the project's commands, free ports, planner processes; and, under CI=true, a
skip that is not listed in EXPECTED_SKIPS fails the run."""
import fcntl
import json
import os
import queue
import re
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from controller import launch

ROOT = Path(__file__).resolve().parents[1]
MOVINGAI_DIR = ROOT.parent / "shared" / "maps" / "movingai"
NO_REAL_MAPS = f"real Moving AI maps not found at {MOVINGAI_DIR} (shared/ beside the repo is absent)"
OFFICE = ROOT / "harmonic_mpi" / "data" / "office.map"
PLANNER_START_S = 60.0      # numba loads its cache at start: generous, never waited out
PLANNER_COMMAND = None      # what the planner fixtures start; None: harmonic-planner, by tool()

# The skips CI accepts (CI=true): a pattern of the skip's reason -> why it is expected.
# Any other skip fails the run there: a test that CI cannot run is a test that is lost.
EXPECTED_SKIPS = {
    # CI has shared/ beside the checkout, root, network namespaces, and (.ci/run installs
    # and starts them) chromium and a Docker engine: a skip for any of those there means
    # a test was lost.  Only `docker compose config` may be missing where the compose
    # tool could not be installed; the file is still parsed then
    r"^neither `docker compose` nor docker-compose works": "the compose tool could not be "
                                                           "installed; the file is parsed",
}


def tool(name: str) -> str | None:
    """The command ``name`` (mpiexec, harmonic-plan, ...): on PATH or beside
    sys.executable, so that ``.venv/bin/python -m pytest`` finds the venv's own
    without activating it; None if neither has it."""
    found = launch.tool(name)
    return found if os.path.isfile(found) else None


def _under_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() in ("true", "1", "yes")


def unexpected_skip(reason: str) -> bool:
    return not any(re.search(pattern, reason) for pattern in EXPECTED_SKIPS)


def _fail_unexpected_skip(report) -> None:
    """Under CI=true, turn a skip whose reason EXPECTED_SKIPS does not list into a failure."""
    if not (_under_ci() and report.skipped) or hasattr(report, "wasxfail"):
        return
    longrepr = report.longrepr
    reason = (longrepr[2] if isinstance(longrepr, tuple) else str(longrepr)).removeprefix("Skipped: ")
    if unexpected_skip(reason):
        report.outcome = "failed"
        report.longrepr = (f"unexpected skip under CI=true: {reason}\n(make it run, or list "
                           f"its reason in EXPECTED_SKIPS of tests/conftest.py with why)")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    _fail_unexpected_skip(report)
    _timeline(report, item)


def _timeline(report, item):
    """SPOTT_TIMELINE=FILE: one JSON line a phase (worker, test, phase, unix start and
    stop, exclusive), the workers' timeline that scripts/test_report.py --timeline reads."""
    path = os.environ.get("SPOTT_TIMELINE")
    if path:
        row = {"worker": os.environ.get("PYTEST_XDIST_WORKER", "main"), "test": report.nodeid,
               "when": report.when, "start": report.start, "stop": report.stop,
               "exclusive": _exclusive(item), "light": item.path.name in LIGHT}
        with open(path, "a") as f:
            f.write(json.dumps(row) + "\n")


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    outcome = yield
    _fail_unexpected_skip(outcome.get_result())



# -- two workers (pytest-xdist), and the tests that need the machine to themselves ----------

def pytest_xdist_auto_num_workers(config):
    """``-n auto`` (pyproject's addopts): three workers where there are two cores or
    more.  Two take the CPU-bound tests (MPI jobs of up to four ranks each, solves),
    and never more than two of those run at once (``MachineLock.cpu``); the third fills
    the cores' idle time with a real-time drive (``LIGHT``), whose processes mostly
    wait on each other: a drive file used 37 to 39% of a core over its wall time."""
    return 3 if len(os.sched_getaffinity(0)) >= 2 else 1


CPU_SLOTS = 2          # CPU-bound tests at once: one a core, as with two workers
SLOT_WAIT_S = 1800.0   # a slot frees when a test ends, and a test has pytest-timeout's 900 s


class MachineLock:
    """A fair readers-writer lock between the xdist workers of one run (flock on two
    files): every test holds it shared, an ``exclusive`` one alone.  The turnstile
    (taken briefly by everyone, and by a writer until it has the lock) keeps new
    readers out while a writer waits, so that a writer is not starved.  A CPU-bound
    test also holds one of ``CPU_SLOTS`` slots (taken after the shared lock, so that a
    writer waits only for tests that run or will run as soon as a slot frees)."""

    def __init__(self, run_id: str):
        base = Path(tempfile.gettempdir()) / f"spott-tests-{run_id}"
        self.turnstile = open(f"{base}.turnstile", "a")
        self.lock = open(f"{base}.lock", "a")
        self.slots = [open(f"{base}.cpu{k}", "a") for k in range(CPU_SLOTS)]
        self.slot = None
        self.held_alone = False

    def hold(self, exclusive: bool, cpu: bool = False):
        fcntl.flock(self.turnstile, fcntl.LOCK_EX)
        try:
            fcntl.flock(self.lock, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
        finally:
            fcntl.flock(self.turnstile, fcntl.LOCK_UN)
        self.held_alone = exclusive
        if cpu and not exclusive:
            self._take_slot()

    def _take_slot(self):
        deadline = time.monotonic() + SLOT_WAIT_S
        while time.monotonic() < deadline:
            for f in self.slots:
                try:
                    fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    continue
                self.slot = f
                return
            time.sleep(0.02)
        raise RuntimeError(f"no CPU slot came free within {SLOT_WAIT_S:g} s")

    def release(self):
        if self.slot is not None:
            fcntl.flock(self.slot, fcntl.LOCK_UN)
            self.slot = None
        fcntl.flock(self.lock, fcntl.LOCK_UN)
        self.held_alone = False


_RUN_ID = os.environ.get("PYTEST_XDIST_TESTRUNUID")     # set in every worker of a run
_MACHINE = MachineLock(_RUN_ID) if _RUN_ID else None


# The order the workers take the files in (a file goes whole to one worker; xdist
# deals the first files round the workers, then one more to a worker as it runs low):
# the long files first, longest first, so that none is left running alone at the end,
# with a drive (LIGHT) every third, so that the third worker starts on one; the
# compose file after eight others, by when .ci/run's build of its image ahead is done.
# The file with exclusive tests, then drives, last: an exclusive test waits for the
# tests the others have in hand, short ones there, and no drive of a minute or two is
# left to one worker while the others have nothing (test_demo's 118 s did that at the
# end: run X).  test_balance.py stays last: among the first, its exclusive tests
# waited on the other worker's long MPI tests (run AF).  Measured in docs/testing.md.
FIRST = ("test_mpi_strips.py", "test_mpi_multigrid.py", "test_demo.py", "test_mpi.py",
         "test_install.py", "test_controller.py", "test_cli.py", "test_service_mpi.py",
         "test_compose_run.py", "test_multigrid.py", "test_netns_demo.py", "test_soak.py")
LAST = ("test_balance.py", "test_view.py", "test_loop_faults.py", "test_record.py",
        "test_record_demo.py")
# The real-time drives: their processes mostly wait on each other (a robot driving in
# real time, a planner answering it), 37 to 50% of a core over their wall time (run
# alone, `/usr/bin/time`; test_record 70%), so they take no CPU slot.  They were green
# beside two busy loops (Chance failures, docs/testing.md), the load two slots add.
LIGHT = ("test_demo.py", "test_controller.py", "test_compose_run.py", "test_netns_demo.py",
         "test_view.py", "test_loop_faults.py", "test_record.py", "test_record_demo.py",
         "test_soak.py", "test_live.py")


def _file_rank(item) -> int:
    name = item.path.name
    if name in FIRST:
        return FIRST.index(name) - len(FIRST)
    return LAST.index(name) + 1 if name in LAST else 0


def pytest_collection_modifyitems(session, config, items):
    items.sort(key=_file_rank)                  # stable: a file's tests keep their order


def _exclusive(item) -> bool:
    return item is not None and item.get_closest_marker("exclusive") is not None


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """Setup, call and teardown under the machine lock, so that a module's fixtures
    started for an exclusive test are not measured against another worker's test.
    Exclusive tests in a row keep the lock between them: each new taking of it would
    wait for the other worker's test in hand to end, and leave that worker idle."""
    if _MACHINE is None:
        yield
        return
    if not _MACHINE.held_alone:
        _MACHINE.hold(exclusive=_exclusive(item), cpu=item.path.name not in LIGHT)
    try:
        yield
    finally:
        if not (_MACHINE.held_alone and _exclusive(nextitem)):
            _MACHINE.release()


def read_lines(proc):
    """A thread reads ``proc``'s stderr into ``proc.lines`` (a queue; None once the
    stream ends), so that every wait for a line has a bound and no pipe fills up."""
    proc.lines = queue.Queue()

    def read():
        for line in proc.stderr:
            proc.lines.put(line)
        proc.lines.put(None)                     # end of the stream: the process exited
    threading.Thread(target=read, daemon=True).start()
    return proc

def _tagged(tag: str, marks: tuple) -> dict:
    """{pid: parent pid} of the processes with ``SPOTT_TEST_TAG=tag`` and every one of
    ``marks`` (bytes such as ``b"PMI_RANK=2"``) in their environment."""
    want = {f"SPOTT_TEST_TAG={tag}".encode(), *marks}
    found = {}
    for d in Path("/proc").iterdir():
        try:
            if d.name.isdigit() and want <= set((d / "environ").read_bytes().split(b"\0")):
                found[int(d.name)] = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue                    # gone meanwhile, or not ours to read
    return found


def rank_worker(tag: str, rank: int, timeout: float = 30.0) -> int:
    """The process doing rank ``rank``'s MPI work in the job whose environment holds
    ``SPOTT_TEST_TAG=tag`` (mpiexec passes it on): the child of the rank's sentinel
    (``mpi.sentinel``), which inherits its PMI_RANK.  Waits for exactly one."""
    end = time.monotonic() + timeout
    while True:
        found = _tagged(tag, (f"PMI_RANK={rank}".encode(),))
        workers = [p for p, parent in found.items() if parent in found]
        if len(workers) == 1:
            return workers[0]
        if time.monotonic() > end:
            raise AssertionError(f"no single rank {rank} in the job tagged {tag} "
                                 f"within {timeout:g} s: {found}")
        time.sleep(0.1)


def tagged_process(tag: str, program: str, timeout: float = 30.0) -> int:
    """The one process with ``SPOTT_TEST_TAG=tag`` whose command line names
    ``program`` (a console script such as spott-controller, by path or by name)."""
    end = time.monotonic() + timeout
    while True:
        pids = []
        for pid in _tagged(tag, ()):
            try:
                argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if any(Path(a.decode(errors="replace")).name == program for a in argv[:2]):
                pids.append(pid)
        if len(pids) == 1:
            return pids[0]
        if time.monotonic() > end:
            raise AssertionError(f"no single {program} tagged {tag} within {timeout:g} s: {pids}")
        time.sleep(0.1)


def asked(client, kind: str, timeout: float) -> list:
    """``client.request(kind)`` on a thread: what it raised or returned, or nothing if
    it had not come back within ``timeout`` s (a hang fails the test, not the run)."""
    out = []

    def ask():
        try:
            out.append(client.request(kind))
        except Exception as e:                    # noqa: BLE001 (what it raised is the answer)
            out.append(e)
    t = threading.Thread(target=ask, daemon=True)
    t.start()
    t.join(timeout)
    return out


@pytest.fixture
def free_port():
    """``free_port()`` (TCP) or ``free_port(socket.SOCK_DGRAM)``: a free loopback port."""
    return launch.free_port


def start_planner(*options, **kw) -> launch.PlannerProcess:
    """harmonic-planner with these options once it answers status (within
    PLANNER_START_S); ``kw``: ranks, env, endpoint, curve, command.  The caller stops it."""
    kw.setdefault("command", PLANNER_COMMAND)
    return launch.start_planner(options, timeout=PLANNER_START_S, prog="pytest", **kw)


@pytest.fixture
def planner():
    """``planner(*options, **kw)``: start_planner's, each stopped at teardown.  A
    controller.launch.PlannerProcess: .endpoint, .client(), .proc, .stop(), .output()."""
    started = []

    def start(*options, **kw):
        started.append(start_planner(*options, **kw))
        return started[-1]

    yield start
    for p in started:
        p.stop()


def movingai(name: str) -> Path:
    path = MOVINGAI_DIR / f"{name}.map"
    if not path.exists():
        pytest.skip(NO_REAL_MAPS)
    return path


def real_maps() -> list:
    return sorted(MOVINGAI_DIR.glob("*.map")) if MOVINGAI_DIR.is_dir() else []


def pinch_map(n=40, density=0.35, seed=0) -> np.ndarray:
    """Random obstacles with many diagonal pinch points (two blocked orthogonals)."""
    rng = np.random.default_rng(seed)
    b = rng.random((n, n)) < density
    # carve explicit checkerboard pinches as well
    for y in range(2, n - 2, 6):
        for x in range(2, n - 2, 6):
            b[y, x] = b[y + 1, x + 1] = True
            b[y, x + 1] = b[y + 1, x] = False
    return b


# the start of a probe run in a fresh interpreter: ``kernels_loaded()`` gives each of
# harmonic_mpi's numba dispatchers loaded so far and its number of signatures, so a
# probe can show that a warm-up left nothing to load (or compile) on a later path
KERNELS_LOADED = """
import sys, numba, numpy as np
def kernels_loaded():
    return {(m, k): len(v.signatures) for m in list(sys.modules) if m.startswith("harmonic_mpi")
            for k, v in vars(sys.modules[m]).items() if isinstance(v, numba.core.dispatcher.Dispatcher)}
"""


def largest_component_cell(blocked: np.ndarray, seed: int = 0):
    """A free cell of the largest 4-connected component."""
    from harmonic_mpi.problem import components
    best = max(components(~blocked), key=lambda comp: comp.sum())   # first of the largest
    ys, xs = np.nonzero(best)
    k = np.random.default_rng(seed).integers(len(xs))
    return int(xs[k]), int(ys[k])
