"""Installed like any package (issue 11, section 9): the wheel built from this tree,
installed into a fresh virtual environment, runs harmonic-plan on a bundled map and a
short spott-demo from a folder that is not the project's.

The venv sees the packages of the interpreter that runs the tests (numpy, numba,
zmq...; nothing is downloaded), whether that is the base interpreter or a venv of its
own, but its own copy of this project comes first, and the test checks that it is that
copy that runs, not an editable install elsewhere."""
import importlib.util
import json
import os
import shutil
import site
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# what a copy of the tree leaves out: build outputs that would leak into the wheel
SKIP = shutil.ignore_patterns(".git", "__pycache__", "build", "dist", "*.egg-info",
                              ".pytest_cache", "*.nbi", "*.nbc", "out")
FIRST_PLAN_S, DEMO_S = 600, 600     # bounds only: a fresh venv compiles numba's kernels


def _run(argv, cwd, env, timeout):
    r = subprocess.run([str(a) for a in argv], cwd=cwd, env=env, capture_output=True,
                       text=True, timeout=timeout)
    assert r.returncode == 0, f"{argv[:3]} exited {r.returncode}: {r.stderr[-2000:]}"
    return r


def _build_wheel(tmp: Path) -> Path:
    """The wheel of a clean copy of the tree (setuptools writes build/ and egg-info
    beside the sources). Without build isolation where setuptools can make wheels
    here, so that no download is needed."""
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=SKIP)
    offline = importlib.util.find_spec("wheel") is not None
    argv = [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", tmp / "dist", src]
    if offline:
        argv[4:4] = ["--no-build-isolation"]
    _run(argv, tmp, dict(os.environ), 600)
    wheels = list((tmp / "dist").glob("spott_harmonic-*.whl"))
    assert len(wheels) == 1, wheels
    return wheels[0]


def _see_this_interpreters_packages(env_dir: Path) -> None:
    """``--system-site-packages`` shows the base interpreter's packages, which are not
    ours when the tests run in a venv: a .pth lists this interpreter's own site folders
    (a venv's, and the base's where it sees them) after the new venv's.  Plain lines of
    a .pth add folders without running their .pth files, so an editable install of the
    project there is not imported in place of the wheel."""
    own = [p for p in site.getsitepackages() if Path(p).is_dir()]
    found = list((env_dir / "lib").glob("python*/site-packages"))
    assert len(found) == 1, found
    (found[0] / "_tests_parent_site.pth").write_text("".join(f"{p}\n" for p in own))


@pytest.fixture(scope="module")
def venv(tmp_path_factory):
    """(bin folder, environment) of a fresh venv holding the wheel."""
    tmp = tmp_path_factory.mktemp("install")
    wheel = _build_wheel(tmp)
    env_dir = tmp / "venv"
    _run([sys.executable, "-m", "venv", "--system-site-packages", env_dir], tmp,
         dict(os.environ), 300)
    _see_this_interpreters_packages(env_dir)
    bin_dir = env_dir / "bin"
    _run([bin_dir / "python", "-m", "pip", "install", "-q", "--no-deps", "--no-index",
          "--force-reinstall", wheel], tmp, dict(os.environ), 300)
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "NUMBA_CACHE_DIR", "VIRTUAL_ENV")}
    # spott-demo's children from the new venv; mpiexec (mpich's wheel) from this one's
    env["PATH"] = os.pathsep.join([str(bin_dir), str(Path(sys.executable).parent),
                                   env.get("PATH", "")])
    env.pop("DISPLAY", None)
    return bin_dir, env


@pytest.fixture
def elsewhere(tmp_path):
    d = tmp_path / "elsewhere"
    d.mkdir()
    return d


@pytest.mark.slow
def test_the_venv_runs_its_own_copy_with_the_maps(venv, elsewhere):
    bin_dir, env = venv
    r = _run([bin_dir / "python", "-c",
              "import json, harmonic_mpi, controller, sim_robot\n"
              "from harmonic_mpi import data\n"
              "print(json.dumps({'files': [m.__file__ for m in (harmonic_mpi, controller, "
              "sim_robot)], 'maps': [str(data.path(n)) for n in "
              "(data.OFFICE, data.DEMO_FLOOR, data.DEMO_WORLD)]}))"], elsewhere, env, 120)
    found = json.loads(r.stdout)
    venv_dir = bin_dir.parent.resolve()
    for f in found["files"] + found["maps"]:
        assert Path(f).resolve().is_relative_to(venv_dir), f"{f} is not the venv's copy"
    for m in found["maps"]:
        assert Path(m).is_file(), m
    for pgm in ("spott_office.pgm", "spott_office_world.pgm"):   # the .yaml's images
        assert (Path(found["maps"][1]).parent / pgm).is_file(), pgm
    # the live view's page ships in the package (spott-view serves it from there)
    static = Path(found["files"][1]).parent / "view" / "static"
    assert (static / "index.html").is_file() and (static / "view.js").is_file(), static


@pytest.mark.slow
def test_harmonic_plan_on_a_bundled_map(venv, elsewhere):
    """The demo floor with the demo planner's options; the first run compiles numba's
    kernels and reports that time apart from the solve, the second finds them cached."""
    bin_dir, env = venv
    where = _run([bin_dir / "python", "-c", "from harmonic_mpi import data; "
                  "print(data.path(data.DEMO_FLOOR))"], elsewhere, env, 60).stdout.strip()
    argv = [bin_dir / "harmonic-plan", where, "--world", "--start", "1", "6", "--goal", "18",
            "3", "--radius", "0.25", "--levels", "3", "--solver", "rbgs"]
    first = json.loads(_run(argv, elsewhere, env, FIRST_PLAN_S).stdout)
    assert first["reachable"] and first["arrived"] and first["converged"]
    assert first["compile_seconds"] > 0, "a fresh install compiled nothing?"
    second = json.loads(_run(argv, elsewhere, env, FIRST_PLAN_S).stdout)
    assert second["compile_seconds"] == 0, "the kernels were not cached in the venv"
    assert second["path"] == first["path"]


@pytest.mark.slow
def test_a_short_spott_demo(venv, elsewhere):
    """spott-demo with every default map, its children found in the venv, to a goal
    2 m down the hallway."""
    bin_dir, env = venv
    out = elsewhere / "demo.json"
    r = _run([bin_dir / "spott-demo", "--goal", "3", "6", "--timeout", "120", "--json", out],
             elsewhere, env, DEMO_S)
    assert r.stdout.startswith("reached the goal in "), r.stdout + r.stderr[-2000:]
    s = json.loads(out.read_text())
    assert s["reached"] and s["collisions"] == 0 and s["link"]["sent"] > 0
    started = [line for line in r.stderr.splitlines() if " started " in line]
    assert len(started) == 4, r.stderr
