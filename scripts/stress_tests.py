#!/usr/bin/env python3
"""Run a selection of the tests again and again beside busy loops, the load a CI
machine adds, and list every test that ever failed (docs/testing.md, "Chance failures").

    python3 scripts/stress_tests.py --rounds 3 --load 2 --json stress.json -- \\
        tests/test_demo.py tests/test_loop_faults.py -m slow

Each round is one `python3 -m pytest` of the selection (with the suite's own options,
so two xdist workers and the machine lock); the busy loops run through every round and
stop with the script.  A failure is read from the round's JUnit XML: the test's id and
the first line of its message, so that a cause can be looked for."""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BUSY = "import time\nend = time.monotonic() + {limit}\nwhile time.monotonic() < end:\n    pass\n"


def parse_args(argv):
    p = argparse.ArgumentParser(prog="stress_tests", description=__doc__.split("\n\n")[0])
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--load", type=int, default=2, help="busy loops beside the tests (default 2)")
    p.add_argument("--round-timeout", type=float, default=3600.0, help="seconds a round may take")
    p.add_argument("--json", help="write the rounds and the failures here")
    p.add_argument("pytest_args", nargs="*", help="after --: the selection, as pytest takes it")
    a = p.parse_args(argv)
    if a.rounds < 1 or a.load < 0 or a.round_timeout <= 0:
        p.error("--rounds must be at least 1, --load at least 0, --round-timeout positive")
    return a


def failures(junit: Path) -> list:
    """[(test id, first line of its message)] of the failed or erred tests."""
    try:
        root = ET.parse(junit).getroot()
    except (OSError, ET.ParseError) as e:
        return [("(the round wrote no readable JUnit XML)", str(e))]
    found = []
    for case in root.iter("testcase"):
        for bad in list(case.findall("failure")) + list(case.findall("error")):
            test = f"{case.get('classname', '').replace('.', '/')}.py::{case.get('name')}"
            first = next(iter((bad.get("message") or "").splitlines()), "")
            found.append((test, first[:300]))
    return found


def main(argv=None) -> int:
    a = parse_args(sys.argv[1:] if argv is None else argv)
    limit = a.rounds * a.round_timeout
    loops = [subprocess.Popen([sys.executable, "-c", BUSY.format(limit=limit)]) for _ in range(a.load)]
    rounds = []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for i in range(a.rounds):
                junit = Path(tmp) / f"round{i}.xml"
                t0 = time.monotonic()
                try:
                    got = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                                          f"--junitxml={junit}", *a.pytest_args], cwd=ROOT,
                                         capture_output=True, text=True, timeout=a.round_timeout)
                    status = got.returncode
                except subprocess.TimeoutExpired:
                    status = "timeout"
                took = time.monotonic() - t0
                failed = failures(junit)
                rounds.append({"round": i + 1, "status": status, "seconds": round(took, 1),
                               "failed": [{"test": t, "message": m} for t, m in failed]})
                print(f"round {i + 1}: status {status}, {took:.0f} s, {len(failed)} failed"
                      + "".join(f"\n  {t}: {m}" for t, m in failed), flush=True)
    finally:
        for loop in loops:
            loop.kill()
            loop.wait()
    out = {"load": a.load, "selection": a.pytest_args, "rounds": rounds,
           "ever_failed": sorted({f["test"] for r in rounds for f in r["failed"]})}
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0 if not out["ever_failed"] and all(r["status"] == 0 for r in rounds) else 1


if __name__ == "__main__":
    sys.exit(main())
