"""The README a newcomer reads in one screen, and docs whose links lead somewhere.

The Quick start must be what CI runs (.ci/run), on the first screen; every relative
link in README.md and docs/*.md must reach a file, and a #fragment a heading there;
the README's two-second plan command must run as written.
"""
import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))
MAX_LINES, FIRST_SCREEN = 250, 40
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
FENCE = re.compile(r"^```.*?^```", re.M | re.S)


def _lines(path: Path) -> list:
    return path.read_text(encoding="utf-8").splitlines()


def ci_commands() -> list:
    """The install-and-demo line and the test line that .ci/run runs."""
    lines = [l.strip() for l in _lines(ROOT / ".ci" / "run")]
    install = [l for l in lines if l.startswith("python3 -m pip install")]
    test = [l for l in lines if l.startswith("python3 -m pytest")]
    assert len(install) == 1 and len(test) == 1, ".ci/run: expected one install line and one pytest line"
    return [install[0], test[0]]


def quick_start() -> tuple:
    """(line number after the Quick start's code block, the block's command lines)."""
    lines = _lines(README)
    head = next((i for i, l in enumerate(lines) if l.strip() == "## Quick start"), None)
    assert head is not None, "README.md has no '## Quick start' heading"
    start = next(i for i in range(head + 1, len(lines)) if lines[i].startswith("```"))
    end = next(i for i in range(start + 1, len(lines)) if lines[i].startswith("```"))
    return end + 1, [l.strip() for l in lines[start + 1:end] if l.strip()]


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower().replace("`", ""))
    return text.replace(" ", "-")


def anchors(path: Path) -> set:
    seen, out = {}, set()
    for line in FENCE.sub("", path.read_text(encoding="utf-8")).splitlines():
        m = re.match(r"#{1,6} (.+)", line)
        if m:
            base = slug(m.group(1))
            n = seen.get(base, 0)
            seen[base] = n + 1
            out.add(base if n == 0 else f"{base}-{n}")
    return out


def links(path: Path) -> list:
    """Relative links outside code blocks: (target path, fragment or '')."""
    out = []
    for target in LINK.findall(FENCE.sub("", path.read_text(encoding="utf-8"))):
        if re.match(r"[a-z][a-z0-9+.-]*:", target):          # http:, https:, mailto:
            continue
        file, _, frag = target.partition("#")
        out.append((path if not file else (path.parent / file).resolve(), frag))
    return out


def test_readme_is_short():
    n = len(_lines(README))
    assert n < MAX_LINES, f"README.md has {n} lines; at most {MAX_LINES - 1}"


def test_quick_start_is_on_the_first_screen_and_is_what_ci_runs():
    end, commands = quick_start()
    assert end <= FIRST_SCREEN, f"the Quick start's commands end on line {end}, after line {FIRST_SCREEN}"
    assert commands == ci_commands()


def test_slug_matches_github():
    assert slug("Distributed: `mpiexec -n P harmonic-plan ...`") == "distributed-mpiexec--n-p-harmonic-plan-"
    assert slug("`spott-node`, docker compose and `scripts/netns_demo.sh`") == \
        "spott-node-docker-compose-and-scriptsnetns_demosh"


@pytest.mark.parametrize("doc", [README, *DOCS], ids=lambda p: p.name)
def test_every_relative_link_resolves(doc):
    broken = []
    for target, frag in links(doc):
        if not target.exists():
            broken.append(f"{target.relative_to(ROOT)}: no such file")
        elif frag and target.suffix == ".md" and frag not in anchors(target):
            broken.append(f"{target.relative_to(ROOT)}#{frag}: no such heading")
    assert not broken, f"{doc.name}: " + "; ".join(broken)


def test_commands_table_names_every_console_script():
    toml = (ROOT / "pyproject.toml").read_text(encoding="utf-8")       # tomllib is 3.11+; this is 3.10+
    section = re.search(r"^\[project\.scripts\]\n(.*?)(?=^\[|\Z)", toml, re.M | re.S).group(1)
    scripts = re.findall(r"^([\w-]+)\s*=", section, re.M)
    assert "harmonic-plan" in scripts
    text = README.read_text(encoding="utf-8")
    table = text[text.index("## Commands"):text.index("## Architecture")]
    rows = [l for l in table.splitlines() if l.startswith("| `")]
    named = {re.match(r"\| `([\w-]+)", l).group(1) for l in rows}
    assert set(scripts) <= named, f"missing from the README's Commands table: {sorted(set(scripts) - named)}"


def test_readme_links_every_doc():
    linked = {target for target, _ in links(README)}
    assert not [d.name for d in DOCS if d.resolve() not in linked]


def test_cli_md_describes_every_harmonic_plan_option():
    from harmonic_mpi.cli.plan import build_parser
    options = set(re.findall(r"(?<![\w-])--[a-z][a-z-]*", build_parser().format_help())) - {"--help"}
    cli = (ROOT / "docs" / "cli.md").read_text(encoding="utf-8")
    assert not sorted(o for o in options if not re.search(f"`{o}[` ]", cli))


def test_readme_plan_command_runs(tmp_path, capsys):
    """The README's one-line plan runs as written, from the repository root."""
    from harmonic_mpi.cli.plan import main
    line = next(l.strip() for l in _lines(README) if l.startswith("harmonic-plan "))
    argv = shlex.split(line)[1:]
    argv[0] = str(ROOT / argv[0])                                # the map, relative to the root
    png = argv.index("--png") + 1
    argv[png] = str(tmp_path / argv[png])
    assert main(argv) == 0
    assert "path from" in capsys.readouterr().out
    assert (tmp_path / "office.png").stat().st_size > 0
