"""Moving AI scenario batches (harmonic_mpi/scen.py, docs/scenarios.md):
``harmonic-plan MAP --scen FILE`` in one process and with its goals farmed over
mpiexec, on files from scripts/make_scen.py and on hand-written lines in the
real format, bad ones each a one-line error."""
import csv
import io
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from conftest import OFFICE, ROOT, tool

sys.path.insert(0, str(ROOT / "scripts"))
from make_scen import make, octile_dijkstra, write_scen  # noqa: E402

from harmonic_mpi.maps import load_map  # noqa: E402
from harmonic_mpi.scen import read_scen, valid_path  # noqa: E402

PLAN = tool("harmonic-plan")
MPIEXEC = tool("mpiexec")
needs_mpi = pytest.mark.skipif(not (PLAN and MPIEXEC),
                               reason="mpiexec or the installed harmonic-plan is missing")


def run(*args, mpi=0, timeout=300):
    argv = [PLAN, *map(str, args)]
    if mpi:
        argv = [MPIEXEC, "-n", str(mpi), *argv]
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def office_scen(tmp_path_factory):
    path = tmp_path_factory.mktemp("scen") / "office.scen"
    grid = load_map(OFFICE)
    write_scen(path, OFFICE.name, grid.blocked.shape, make(grid.blocked, 60, 5, seed=3))
    return path


def test_the_dijkstra_is_octile_without_corner_cutting():
    b = np.zeros((3, 3), dtype=bool)
    assert octile_dijkstra(b, (0, 0))[2, 2] == pytest.approx(2 * math.sqrt(2))
    b[0, 1] = True                               # (1, 0) blocked: no diagonal past it
    d = octile_dijkstra(b, (0, 0))
    assert d[1, 1] == pytest.approx(2.0)         # round (1, 0): down, then right
    assert d[0, 2] == pytest.approx(4.0)         # and no diagonal past it on the far side
    assert np.isinf(octile_dijkstra(np.array([[False, True, False]]), (0, 0))[0, 2])


def test_valid_paths_are_told_from_invalid_ones():
    b = np.zeros((3, 3), dtype=bool)
    b[0, 1] = True
    assert valid_path(b, [(0, 0), (0, 1), (1, 1), (2, 1), (2, 0)], (0, 0), (2, 0))
    assert not valid_path(b, [(0, 0), (1, 1)], (0, 0), (1, 1))          # cuts (1, 0)'s corner
    assert not valid_path(b, [(0, 0), (1, 0)], (0, 0), (1, 0))          # onto a blocked cell
    assert not valid_path(b, [(0, 0), (2, 0)], (0, 0), (2, 0))          # a jump
    assert not valid_path(b, [(0, 1), (0, 2)], (0, 0), (0, 2))          # not from the start


def test_a_batch_answers_every_query_with_a_valid_path(office_scen):
    proc = run(OFFICE, "--scen", office_scen)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""                     # no bar off a terminal, nothing else
    lines = [json.loads(s) for s in proc.stdout.splitlines()]
    recs, summary = lines[:-1], lines[-1]["summary"]
    assert len(recs) == 60 and [r["index"] for r in recs] == list(range(60))
    assert summary["queries"] == 60 and summary["goals"] == 5 and summary["ranks"] == 1
    assert summary["found"] == summary["valid"] == 60
    for r in recs:
        # the harmonic path is never shorter than the optimal one, and not much longer
        assert r["found"] and r["valid"] and 1 - 1e-6 <= r["ratio"] < 2, r
        assert r["ratio"] == pytest.approx(r["length"] / r["optimal"] if r["optimal"] else 1.0, abs=1e-5)
    ratios = [r["ratio"] for r in recs]
    assert summary["ratio"]["max"] == pytest.approx(max(ratios))
    assert summary["ratio"]["median"] == pytest.approx(float(np.median(ratios)))


@needs_mpi
def test_farmed_over_mpiexec_the_records_are_the_same(office_scen):
    one = run(OFFICE, "--scen", office_scen, "--format", "csv")
    farmed = run(OFFICE, "--scen", office_scen, "--format", "csv", mpi=3)
    assert one.returncode == 0 and farmed.returncode == 0, farmed.stderr
    rows = [list(csv.DictReader(io.StringIO(p.stdout))) for p in (one, farmed)]
    assert len(rows[0]) == 60
    strip = [[{k: v for k, v in r.items() if k != "seconds"} for r in rs] for rs in rows]
    assert strip[0] == strip[1]                  # the same answers, in the file's order
    summaries = [json.loads(p.stderr.strip().splitlines()[-1])["summary"] for p in (one, farmed)]
    assert summaries[1]["ranks"] == 3 and summaries[1]["valid"] == 60
    assert summaries[0]["ratio"] == summaries[1]["ratio"]


HEAD = "version 1\n"
ROW = "0\toffice.map\t96\t64\t3\t3\t90\t60\t100.5\n"


@pytest.mark.parametrize("text, fragment", [
    ("", "not a Moving AI scenario file"),
    ("version 2\n" + ROW, "only version 1"),
    (HEAD, "no queries"),
    (HEAD + ROW.replace("office.map", "maps/dao/arena.map"), "on map 'maps/dao/arena.map', not on 'office.map'"),
    (HEAD + "0\toffice.map\t96\t64\t3\t3\t90\n", ":2: expected 9 tab-separated fields"),
    (HEAD + ROW + ROW.replace("\t3\t3\t", "\tx\t3\t"), ":3: bucket, sizes and cells must be integers"),
    (HEAD + ROW.replace("\t96\t64\t", "\t512\t512\t"), "the query's map is 512x512, the map is 96x64"),
    (HEAD + ROW.replace("\t3\t3\t", "\t0\t0\t"), "start (0, 0) is on a blocked cell"),
    (HEAD + ROW.replace("\t90\t60\t", "\t96\t60\t"), "goal (96, 60) is outside"),
    (HEAD + ROW.replace("100.5", "-1"), "optimal length -1"),
])
def test_a_bad_scenario_file_is_a_one_line_error(tmp_path, text, fragment):
    path = tmp_path / "bad.scen"
    path.write_text(text)
    proc = run(OFFICE, "--scen", path)
    assert proc.returncode == 1 and proc.stdout == "", proc.stdout
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert lines[0].startswith("harmonic-plan: error: ") and fragment in lines[0], lines[0]


def test_the_real_format_s_lines_are_read(tmp_path):
    """Moving AI's own rows: a map path with folders, spaces or tabs between fields."""
    path = tmp_path / "real.scen"
    path.write_text("version 1.0\n"
                    "25\tmaps/office/office.map\t96\t64\t3\t3\t90\t60\t103.05382387\r\n"
                    "1 office.map 96 64 3 3 5 5 2.82842712\n\n")
    qs = read_scen(path, load_map(OFFICE), OFFICE)
    assert [(q.bucket, q.start, q.goal, q.line) for q in qs] == [(25, (3, 3), (90, 60), 2), (1, (3, 3), (5, 5), 3)]


@pytest.mark.parametrize("extra, fragment", [
    (["--start", "3", "3"], "--start plans one path"),
    (["--radius", "0.5"], "--radius with --scen"),
    (["--format", "text"], "--format text with --scen"),
    (["--levels", "2"], "--levels plans one path"),
])
def test_options_for_one_path_are_refused_with_a_batch(office_scen, extra, fragment):
    proc = run(OFFICE, "--scen", office_scen, *extra)
    assert proc.returncode == 1 and fragment in proc.stderr and len(proc.stderr.splitlines()) == 1


def test_one_path_still_needs_its_start_and_goal():
    proc = run(OFFICE)
    assert proc.returncode == 1 and "--start X Y and --goal X Y are required" in proc.stderr
    proc = run(OFFICE, "--start", 3, 3, "--goal", 90, 60, "--format", "csv")
    assert proc.returncode == 1 and "--format csv is for --scen" in proc.stderr


def test_make_scen_refuses_what_it_cannot_make(tmp_path):
    script = [sys.executable, str(ROOT / "scripts" / "make_scen.py")]
    out = subprocess.run([*script, str(OFFICE), "--out", str(tmp_path / "a.scen"), "--queries", "0"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 1 and "must be at least 1" in out.stderr
    out = subprocess.run([*script, str(tmp_path / "none.map"), "--out", str(tmp_path / "a.scen")],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 1 and out.stderr.startswith("make_scen: error:") and "Traceback" not in out.stderr
