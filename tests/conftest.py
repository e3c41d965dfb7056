"""Shared fixtures and helpers: where the real benchmark maps are, small maps made
here, the project's commands, free ports, planner processes; and, under CI=true, a
skip that is not listed in EXPECTED_SKIPS fails the run."""
import os
import queue
import re
import threading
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
    _fail_unexpected_skip(outcome.get_result())


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    outcome = yield
    _fail_unexpected_skip(outcome.get_result())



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


def largest_component_cell(blocked: np.ndarray, seed: int = 0):
    """A free cell of the largest 4-connected component."""
    from harmonic_mpi.problem import components
    best = max(components(~blocked), key=lambda comp: comp.sum())   # first of the largest
    ys, xs = np.nonzero(best)
    k = np.random.default_rng(seed).integers(len(xs))
    return int(xs[k]), int(ys[k])
