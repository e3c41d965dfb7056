"""The Dockerfile and .dockerignore, parsed and checked against the code: the base image,
what it installs (as README.md's install command does), the ports it exposes
(controller/node.py's PORTS), that it runs no role by default, and what the build
context keeps.  The parsers of the compose file are test_compose.py's."""
import re
import tomllib

from controller import node
from test_compose import APP, DOCKERFILE, ROOT, ignored, port_specs, scripts, words


# -- parsing -----------------------------------------------------------------------------

def dockerfile(text=None) -> list:
    """[(INSTRUCTION, arguments)] with backslash continuations joined and comments
    (and comment lines inside a continuation) dropped."""
    text = DOCKERFILE.read_text() if text is None else text
    out, pending = [], None
    for raw in text.splitlines():
        line = raw.strip()
        if not line or (line.startswith("#")):
            continue
        more = line.endswith("\\")
        if more:
            line = line[:-1].rstrip()
        pending = line if pending is None else f"{pending} {line}"
        if not more:
            word, _, rest = pending.partition(" ")
            out.append((word.upper(), rest.strip()))
            pending = None
    if pending is not None:
        word, _, rest = pending.partition(" ")
        out.append((word.upper(), rest.strip()))
    return out


def instr(name: str, text=None) -> list:
    return [args for word, args in dockerfile(text) if word == name]


def readme_install() -> str:
    """The pip part of the first command of README.md's Quick start."""
    text = (ROOT / "README.md").read_text()
    quick = text.split("## Quick start", 1)[1]
    block = re.search(r"```\w*\n(.*?)```", quick, re.S).group(1)
    first = block.strip().splitlines()[0]
    pip = [part.strip() for part in first.split("&&") if "pip install" in part]
    assert pip, f"no pip install in README's Quick start command {first!r}"
    return pip[0]


# -- the Dockerfile ----------------------------------------------------------------------

def test_dockerfile_parser_joins_continuations():
    text = "FROM a\n# c\nRUN x \\\n  # inner\n  && y\nEXPOSE 1 \\\n 2/udp\n"
    assert dockerfile(text) == [("FROM", "a"), ("RUN", "x && y"), ("EXPOSE", "1 2/udp")]


def test_base_image_is_debian_python_311():
    froms = instr("FROM")
    assert len(froms) == 1, f"one stage expected, FROM {froms}"
    image = froms[0].split()[0]
    assert re.fullmatch(r"(?:docker\.io/)?(?:library/)?python:3\.11(?:\.\d+)?-slim-bookworm",
                        image), f"FROM {image}: not python:3.11-slim-bookworm"
    from packaging.specifiers import SpecifierSet
    requires = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["requires-python"]
    assert "3.11" in SpecifierSet(requires), f"requires-python {requires} excludes 3.11"


def test_dockerfile_installs_ssh():
    runs = " && ".join(instr("RUN"))
    assert re.search(r"apt-get update\s*&&\s*apt-get install -y --no-install-recommends", runs)
    for pkg in ("openssh-server", "openssh-client"):
        assert re.search(rf"apt-get install[^&]*\b{pkg}\b", runs), f"{pkg} not installed"
    assert "rm -rf /var/lib/apt/lists/*" in runs
    assert "/run/sshd" in runs, "sshd needs /run/sshd"


def test_dockerfile_installs_like_the_readme():
    pip = readme_install()
    workdir, copied, installed = "/", set(), False
    for word, args in dockerfile():
        if word == "WORKDIR":
            workdir = args if args.startswith("/") else f"{workdir.rstrip('/')}/{args}"
        elif word == "COPY":
            parts = [p for p in args.split() if not p.startswith("--")]
            *sources, dest = parts
            dest = dest if dest.startswith("/") else f"{workdir.rstrip('/')}/{dest}"
            if "." in sources:
                copied.add(dest.rstrip("/") or "/")
        elif word == "RUN" and pip in args:
            assert workdir == APP, f"pip runs in {workdir}, not {APP}"
            assert APP in copied, f"pip runs before the project is copied into {APP}"
            installed = True
    assert installed, f"no RUN has README's {pip!r}"
    assert workdir == APP, f"the image's WORKDIR is {workdir}, not {APP}"


def test_dockerfile_exposes_every_port():
    exposed = port_specs(w for args in instr("EXPOSE") for w in args.split())
    assert exposed == set(node.PORTS.values()), \
        f"EXPOSE {sorted(exposed)}, controller.node.PORTS {sorted(node.PORTS.values())}"


def test_dockerfile_runs_no_role_by_default():
    assert not instr("ENTRYPOINT"), "an ENTRYPOINT would prefix every service's command"
    assert not instr("HEALTHCHECK"), "the controller would inherit a HEALTHCHECK"
    for cmd in instr("CMD"):
        cmd_words = words(cmd)
        assert not set(cmd_words) & set(node.ROLES), f"CMD {cmd} runs a role"
        assert cmd_words[0] in scripts()


def test_dockerignore_keeps_the_project_and_drops_the_rest():
    for path in (".git/config", "out/bench.json", "controller/__pycache__/node.cpython-311.pyc",
                 "__pycache__/x.pyc", "spott_harmonic.egg-info/PKG-INFO",
                 ".pytest_cache/README.md", ".hypothesis/examples/x", "log", "demo.json",
                 "run.mcap", "test-artifacts/demo.png", "harmonic_mpi/kernels/__pycache__/k.nbi"):
        assert ignored(path), f".dockerignore keeps {path}"
    for path in ("pyproject.toml", "README.md", "controller/node.py", "harmonic_mpi/__init__.py",
                 "sim_robot/__init__.py", "harmonic_mpi/data/spott_office.yaml",
                 "harmonic_mpi/data/spott_office.pgm", "scripts", "Dockerfile"):
        assert not ignored(path), f".dockerignore drops {path}"
