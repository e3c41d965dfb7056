"""The import layers of pyproject.toml's [tool.importlinter] contracts, checked with
``lint-imports``: an import the wrong way (the core importing controller or sim_robot,
say, even inside a function) fails the suite with import-linter's report."""
import subprocess
import sys

from conftest import ROOT, tool


def test_the_import_contracts_are_kept():
    lint = tool("lint-imports")
    assert lint, f"lint-imports is neither beside {sys.executable} nor on PATH (pip install -e '.[test]')"
    r = subprocess.run([lint, "--no-cache"], cwd=ROOT,        # reads ROOT/pyproject.toml
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
