"""The conftest hook that makes a skip fail under CI=true unless EXPECTED_SKIPS lists
its reason: run on a tiny test folder in a pytest subprocess, with and without CI."""
import os
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET

import pytest

from conftest import ROOT

TINY = '''
import pytest

def test_expected_call():
    pytest.skip("neither `docker compose` nor docker-compose works here")

def test_unexpected_call():
    pytest.skip("no mpiexec on PATH")

@pytest.mark.skipif(True, reason="neither `docker compose` nor docker-compose works (mark)")
def test_expected_mark():
    pass

@pytest.mark.skipif(True, reason="mpiexec or the installed harmonic-plan is missing")
def test_unexpected_mark():
    pass

@pytest.mark.xfail(reason="an expected failure is not a skip")
def test_xfail():
    assert False

def test_passes():
    pass
'''
MODULE_SKIP = 'import pytest\npytest.skip("needs spott-node on PATH", allow_module_level=True)\n'
# the project's hooks, loaded by path: the folder's own conftest must have the name
SHIM = f'''
import importlib.util
spec = importlib.util.spec_from_file_location("project_conftest", {str(ROOT / "tests" / "conftest.py")!r})
project = importlib.util.module_from_spec(spec)
spec.loader.exec_module(project)
pytest_runtest_makereport = project.pytest_runtest_makereport
pytest_make_collect_report = project.pytest_make_collect_report
'''


def run_tiny(tmp_path, ci):
    (tmp_path / "conftest.py").write_text(SHIM)
    (tmp_path / "test_tiny.py").write_text(textwrap.dedent(TINY))
    (tmp_path / "test_gone.py").write_text(MODULE_SKIP)
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    if ci is not None:
        env["CI"] = ci
    xml = tmp_path / "report.xml"
    r = subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider",
                        "--continue-on-collection-errors", f"--junitxml={xml}",
                        "--rootdir", str(tmp_path), str(tmp_path)], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=120)
    out = r.stdout + r.stderr
    outcomes = {}
    for case in ET.parse(xml).iter("testcase"):
        kids = [k.tag for k in case if k.tag in ("skipped", "failure", "error")]
        outcomes[case.get("name")] = kids[0] if kids else "passed"
    return r.returncode, outcomes, out


@pytest.mark.parametrize("ci", [None, "false"])
def test_without_ci_skips_stay_skips(tmp_path, ci):
    rc, got, out = run_tiny(tmp_path, ci)
    assert rc == 0, out
    assert got == {"test_expected_call": "skipped", "test_unexpected_call": "skipped",
                   "test_expected_mark": "skipped", "test_unexpected_mark": "skipped",
                   "test_xfail": "skipped", "test_passes": "passed", "test_gone": "skipped"}, out


def test_under_ci_only_the_listed_skips_pass(tmp_path):
    rc, got, out = run_tiny(tmp_path, "true")
    assert rc == 1, out
    assert got == {"test_expected_call": "skipped", "test_unexpected_call": "failure",
                   "test_expected_mark": "skipped",
                   "test_unexpected_mark": "error",           # skipped in its set-up
                   "test_xfail": "skipped",                   # an xfail is no skip
                   "test_passes": "passed", "test_gone": "error"}, out   # at collection
    assert "unexpected skip under CI=true: no mpiexec on PATH" in out
    assert "unexpected skip under CI=true: needs spott-node on PATH" in out
