#!/usr/bin/env python3
"""The suite's own figures for docs/testing.md: where a run's time went (from the log
of `pytest --durations=0`), and how many checks the tests hold (assert statements and
pytest.raises blocks, counted in the syntax tree, not by grep).

    python3 -m pytest --durations=0 2>&1 | tee run.log
    python3 scripts/test_report.py --log run.log --json times.json
    python3 scripts/test_report.py --count-asserts tests
    SPOTT_TIMELINE=$PWD/tl.jsonl python3 -m pytest; python3 scripts/test_report.py --timeline tl.jsonl

A test's time is its setup, call and teardown together; ``--slow-ids`` (one id a line,
from ``pytest --collect-only -q -m slow``) splits the total into the two tiers."""
from __future__ import annotations

import argparse
import ast
import collections
import json
import re
import sys
from pathlib import Path

DURATION = re.compile(r"^([\d.]+)s (call|setup|teardown)\s+(\S+)", re.M)
SUMMARY = re.compile(r"=+ (.*) in ([\d.]+)s")


def per_test(log: str) -> dict:
    """{test id: seconds} from the 'slowest durations' table of a pytest log."""
    table = log.split("slowest durations", 1)
    if len(table) < 2:
        raise ValueError("the log has no 'slowest durations' table (run pytest with --durations=0)")
    seconds = collections.defaultdict(float)
    for m in DURATION.finditer(table[1]):
        seconds[m.group(3)] += float(m.group(1))
    return dict(seconds)


def report(log: str, slow_ids: set | None) -> dict:
    seconds = per_test(log)
    total = sum(seconds.values())
    files = collections.defaultdict(float)
    for test, s in seconds.items():
        files[test.split("::")[0]] += s
    out = {"tests": len(seconds), "test_seconds": round(total, 1),
           "files": {f: {"seconds": round(s, 1), "share": round(s / total, 4)}
                     for f, s in sorted(files.items(), key=lambda kv: -kv[1])},
           "slowest": [{"test": t, "seconds": round(s, 2), "share": round(s / total, 4)}
                       for t, s in sorted(seconds.items(), key=lambda kv: -kv[1])[:30]]}
    found = SUMMARY.findall(log)
    if found:
        out["outcome"], out["wall_seconds"] = found[-1][0], float(found[-1][1])
    if slow_ids is not None:
        slow = sum(s for t, s in seconds.items() if t in slow_ids)
        out["slow_seconds"], out["quick_seconds"] = round(slow, 1), round(total - slow, 1)
    return out


def count_checks(folder: Path) -> dict:
    """assert statements and ``pytest.raises`` uses (a ``with`` block or a call) in the
    test files and their helpers."""
    asserts = raises = 0
    for path in sorted(folder.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Assert):
                asserts += 1
            elif isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) \
                    and node.func.attr == "raises" and getattr(node.func.value, "id", "") == "pytest":
                raises += 1
    return {"assert": asserts, "pytest.raises": raises, "checks": asserts + raises}


def timeline(rows: list) -> dict:
    """From conftest's SPOTT_TIMELINE lines: the run's span, each worker's busy seconds
    (its tests' setup to teardown), the exclusive tests' seconds, and each file's
    worker, first start and last end (seconds into the run), in the order they began.
    A worker's time between its files' spans is time it waited for the machine lock."""
    tests = {}
    for r in rows:
        t = tests.setdefault(r["test"], {"start": r["start"], "stop": r["stop"], "worker": r["worker"],
                                         "exclusive": r["exclusive"]})
        t["start"], t["stop"] = min(t["start"], r["start"]), max(t["stop"], r["stop"])
    if not tests:
        raise ValueError("the timeline has no test in it")
    t0 = min(t["start"] for t in tests.values())
    busy, files = {}, {}
    for name, t in tests.items():
        busy[t["worker"]] = busy.get(t["worker"], 0.0) + t["stop"] - t["start"]
        f = files.setdefault(name.split("::")[0], {"worker": t["worker"], "start": t["start"] - t0,
                                                   "end": 0.0, "busy": 0.0})
        f["start"], f["end"] = min(f["start"], t["start"] - t0), max(f["end"], t["stop"] - t0)
        f["busy"] += t["stop"] - t["start"]
    return {"span_seconds": max(t["stop"] for t in tests.values()) - t0,
            "busy_seconds": dict(sorted(busy.items())),
            "exclusive_seconds": sum(t["stop"] - t["start"] for t in tests.values() if t["exclusive"]),
            "files": dict(sorted(files.items(), key=lambda kv: kv[1]["start"]))}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="test_report.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--log", type=Path, help="a pytest log with --durations=0's table")
    p.add_argument("--slow-ids", type=Path, help="ids of the slow tier, one a line")
    p.add_argument("--count-asserts", type=Path, metavar="FOLDER", help="count the checks in FOLDER")
    p.add_argument("--timeline", type=Path, help="SPOTT_TIMELINE's file (tests/conftest.py)")
    p.add_argument("--json", type=Path, help="write the figures here too")
    a = p.parse_args(argv)
    if a.log is None and a.count_asserts is None and a.timeline is None:
        p.error("give --log, --count-asserts, --timeline or several")
    out = {}
    try:
        if a.log is not None:
            slow = set(a.slow_ids.read_text().split()) if a.slow_ids else None
            out["times"] = report(a.log.read_text(errors="replace"), slow)
        if a.count_asserts is not None:
            if not a.count_asserts.is_dir():
                raise ValueError(f"{a.count_asserts}: not a folder")
            out["checks"] = count_checks(a.count_asserts)
        if a.timeline is not None:
            out["timeline"] = timeline([json.loads(line) for line in a.timeline.read_text().splitlines()
                                        if line.strip()])
    except KeyError as e:
        print(f"test_report.py: error: {a.timeline}: a line without the field {e}", file=sys.stderr)
        return 1
    except (OSError, ValueError, SyntaxError) as e:
        print(f"test_report.py: error: {e}", file=sys.stderr)
        return 1
    text = json.dumps(out, indent=1)
    if a.json:
        a.json.write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
