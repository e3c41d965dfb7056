"""docker-compose.yml and .dockerignore, parsed and checked against the code:
controller/node.py (ROLES, PORTS, ROLE_PORTS, ENV) and pyproject.toml's entry points.
No Docker engine is needed; `docker compose config` is run only where `docker compose`
(or docker-compose) works.  The Dockerfile's checks, with these parsers, are in
test_dockerfile.py."""
import ast
import importlib
import inspect
import re
import shlex
import shutil
import subprocess
import tomllib
from pathlib import Path

import pytest
import yaml

from controller import node  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = ROOT / "docker-compose.yml"
DOCKERFILE = ROOT / "Dockerfile"
DOCKERIGNORE = ROOT / ".dockerignore"
IMAGE = "spott:latest"
APP = "/app"
KEYS_VOLUME = "keys"

# Who waits for whom (docker-compose.yml): the head starts once the workers have
# started (it waits for their sshd itself), the link once the robot serves, and the
# controller once the planner and the link serve.
DEPENDS = {
    "planner-head": {"planner-worker": "service_started"},
    "planner-worker": {},
    "robot": {},
    "radio-link": {"robot": "service_healthy"},
    "controller": {"planner-head": "service_healthy", "radio-link": "service_healthy"},
}
# Restart policies (docker-compose.yml): what brings a part back that exits with an
# error.  A killed or stopped container is not restarted by docker (it was stopped by
# hand); planner-head's supervisor heals the job around it instead.
RESTART = {
    "planner-head": "on-failure:3",     # its supervisor gave up (no worker answers): again, later
    "planner-worker": "on-failure",     # sshd died: a worker comes back, joins at the next start
    "radio-link": "on-failure",         # holds nothing: the link's packets are signed anew
    "robot": "no",                      # the simulated world: a restart would teleport the robot
    "controller": "no",                 # its exit ends the demo; its summary is the result
}
# The variables that name another host, and the role that host has.
HOST_VARS = {"SPOTT_PLANNER": "planner-head", "SPOTT_ROBOT": "robot",
             "SPOTT_LINK": "radio-link", "SPOTT_WORKERS": "planner-worker"}
# Variables that name a file of the project (relative to WORKDIR, the project's copy);
# empty: the bundled map of controller.node.BUNDLED.
FILE_VARS = ("SPOTT_MAP", "SPOTT_WORLD")
# Values in docker-compose.yml that differ from ENV's defaults, with the reason.
OVERRIDES = {}


# -- parsing -----------------------------------------------------------------------------

def compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


def services() -> dict:
    return compose()["services"]


def words(command) -> list:
    """A compose command, or a Dockerfile CMD (JSON array or shell form), as words."""
    if isinstance(command, list):
        return [str(w) for w in command]
    command = str(command).strip()
    if command.startswith("["):
        return [str(w) for w in yaml.safe_load(command)]
    return shlex.split(command)


def environment(service: dict) -> dict:
    env = service.get("environment") or {}
    if isinstance(env, list):
        env = dict(item.split("=", 1) if "=" in item else (item, None) for item in env)
    return env


def effective(service: dict, name: str) -> str:
    """The value the role sees: the service's setting, else ENV's default."""
    return str(environment(service).get(name, node.ENV[name][0]))


def port_specs(entries) -> set:
    """{(port, protocol)} from compose `expose` entries or Dockerfile EXPOSE words."""
    found = set()
    for entry in entries:
        spec, _, proto = str(entry).partition("/")
        low, _, high = spec.partition("-")
        for port in range(int(low), int(high or low) + 1):
            found.add((port, (proto or "tcp").lower()))
    return found


def published(service: dict) -> list:
    """The container side (port, protocol) of each `ports` entry (short or long)."""
    found = []
    for entry in service.get("ports") or []:
        if isinstance(entry, dict):
            found.append((int(entry["target"]), entry.get("protocol", "tcp")))
        else:
            spec, _, proto = str(entry).partition("/")
            found.append((int(spec.rsplit(":", 1)[-1]), proto or "tcp"))
    return found


def keys_targets(service: dict) -> list:
    """Where the service mounts the `keys` volume."""
    targets = []
    for v in service.get("volumes") or []:
        if isinstance(v, dict):
            if v.get("source") == KEYS_VOLUME and v.get("type", "volume") == "volume":
                targets.append(v.get("target"))
        else:
            parts = str(v).split(":")
            if len(parts) >= 2 and parts[0] == KEYS_VOLUME:
                targets.append(parts[1])
    return targets


def depends(service: dict) -> dict:
    dep = service.get("depends_on") or {}
    if isinstance(dep, list):
        return {name: "service_started" for name in dep}
    return {name: (spec or {}).get("condition", "service_started") for name, spec in dep.items()}


DURATION = re.compile(r"(\d+(?:\.\d+)?)(h|ms|m|s|us)")


def seconds(value, default: float) -> float:
    """A compose duration ("1m30s", "120s", "500ms")."""
    if value is None:
        return default
    text = str(value)
    if not re.fullmatch(f"(?:{DURATION.pattern})+", text):
        raise AssertionError(f"not a compose duration: {value!r}")
    unit = {"h": 3600, "m": 60, "s": 1, "ms": 1e-3, "us": 1e-6}
    return sum(float(n) * unit[u] for n, u in DURATION.findall(text))


def health_words(service: dict):
    """The healthcheck's command as words, or None if there is none (or it is disabled)."""
    hc = service.get("healthcheck")
    if not hc or hc.get("disable"):
        return None
    test = hc["test"]
    if isinstance(test, str):
        return shlex.split(test)
    kind, *rest = test
    assert kind in ("CMD", "CMD-SHELL"), f"healthcheck test {test!r}: not CMD or CMD-SHELL"
    return rest if kind == "CMD" else shlex.split(" ".join(rest))


def scripts() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]


def ignore_rules() -> list:
    rules = []
    for line in DOCKERIGNORE.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        negate = line.startswith("!")
        pattern = line.lstrip("!").strip().strip("/")
        regex = ""
        i = 0
        while i < len(pattern):
            if pattern.startswith("**", i):
                regex += ".*"
                i += 2
                if pattern.startswith("/", i):      # "**/" matches no folder too
                    regex = regex[:-2] + "(?:.*/)?"
                    i += 1
            elif pattern[i] == "*":
                regex += "[^/]*"
                i += 1
            elif pattern[i] == "?":
                regex += "[^/]"
                i += 1
            else:
                regex += re.escape(pattern[i])
                i += 1
        rules.append((re.compile(regex), negate))
    return rules


def ignored(path: str) -> bool:
    """Docker's rule: the last matching pattern decides; a folder's exclusion holds for
    everything under it."""
    prefixes = ["/".join(path.split("/")[:i]) for i in range(1, path.count("/") + 2)]
    result = False
    for regex, negate in ignore_rules():
        if any(regex.fullmatch(p) for p in prefixes):
            result = not negate
    return result


def role_reads() -> dict:
    """role -> the ENV names its action in controller/node.py reads, following the
    module's functions it calls or hands on (planner-head gives planner_argv to its
    supervisor): string constants that are ENV keys."""
    tree = ast.parse(inspect.getsource(node))
    funcs = {f.name: f for f in tree.body if isinstance(f, ast.FunctionDef)}

    def reads(name, seen):
        if name in seen or name not in funcs:
            return set()
        seen.add(name)
        found = set()
        for sub in ast.walk(funcs[name]):
            if isinstance(sub, ast.Constant) and sub.value in node.ENV:
                found.add(sub.value)
            elif isinstance(sub, ast.Name):             # a call, or a function handed on
                found |= reads(sub.id, seen)
        return found

    return {role: reads(node.ROLE_RUNNERS[role].__name__, set()) for role in node.ROLES}


# -- the compose file --------------------------------------------------------------------

def test_the_services_are_the_roles():
    assert set(services()) == set(node.ROLES)
    assert {k for k in compose() if not k.startswith("x-")} <= {"services", "volumes",
                                                                "networks", "name"}


@pytest.mark.parametrize("name", node.ROLES)
def test_each_part_has_its_restart_policy(name):
    assert str(services()[name].get("restart")) == RESTART[name], \
        f"{name}: restart {services()[name].get('restart')!r}, expected {RESTART[name]!r}"


@pytest.mark.parametrize("name", node.ROLES)
def test_command_is_an_entry_point_with_its_role(name):
    cmd = words(services()[name]["command"])
    entry = scripts()
    assert cmd[0] in entry, f"{name}: {cmd[0]!r} is not in pyproject [project.scripts]"
    module, _, func = entry[cmd[0]].partition(":")
    assert getattr(importlib.import_module(module), func) is node.main, \
        f"{name}: {cmd[0]} = {entry[cmd[0]]!r} is not controller.node:main"
    assert cmd[1:] == [name], f"{name}: runs {cmd[1:]}, not its own role"
    runner = node.ROLE_RUNNERS[name]
    assert runner.__name__ == name.replace("-", "_"), \
        f"{name}: spott-node {name} runs {runner.__name__}(), not the role's own function"


@pytest.mark.parametrize("name", node.ROLES)
def test_environment_is_known_strings(name):
    env = environment(services()[name])
    unknown = set(env) - set(node.ENV)
    assert not unknown, f"{name}: {sorted(unknown)} are not in controller.node.ENV"
    bad = {k: v for k, v in env.items() if not isinstance(v, str)}
    assert not bad, f"{name}: values must be strings (quote them): {bad}"


@pytest.mark.parametrize("name", node.ROLES)
def test_environment_is_what_the_role_reads(name):
    """Each service sets exactly the variables its role reads in controller/node.py."""
    env, needs = set(environment(services()[name])), role_reads()[name]
    assert needs, f"found no ENV reads for {name} in controller/node.py"
    assert env == needs, (f"{name}: missing {sorted(needs - env)}, "
                          f"not read by the role {sorted(env - needs)}")


@pytest.mark.parametrize("name", node.ROLES)
def test_environment_values_are_the_defaults(name):
    for var, value in environment(services()[name]).items():
        want = OVERRIDES.get((name, var), node.ENV[var][0])
        assert value == want, f"{name}: {var}={value!r}, the default is {want!r}"


@pytest.mark.parametrize("name", node.ROLES)
def test_host_variables_name_the_services(name):
    svc = services()
    for var, role in HOST_VARS.items():
        hosts = [h.strip() for h in effective(svc[name], var).split(",") if h.strip()]
        assert hosts and all(h == role and h in svc for h in hosts), \
            f"{name}: {var}={effective(svc[name], var)!r} is not the {role} service"
    hostname = svc[name].get("hostname")
    assert hostname in (None, name), f"{name}: hostname {hostname!r} is not the service name"


@pytest.mark.parametrize("name", node.ROLES)
def test_file_variables_name_files_in_the_image(name):
    for var in FILE_VARS:
        path = effective(services()[name], var)
        if not path:
            path = str(node.data.path(node.BUNDLED[var]).relative_to(ROOT))
        assert not path.startswith("/") and (ROOT / path).is_file(), \
            f"{name}: {var}={path!r} is not a file of the project (WORKDIR {APP})"
        assert not ignored(path), f"{name}: {var}={path!r} is left out by .dockerignore"


@pytest.mark.parametrize("name", node.ROLES)
def test_every_service_mounts_the_keys_volume(name):
    svc = services()[name]
    where = node.ENV["SPOTT_KEYS"][0]
    assert keys_targets(svc) == [where], \
        f"{name}: the {KEYS_VOLUME!r} volume is mounted at {keys_targets(svc)}, not [{where!r}]"
    assert effective(svc, "SPOTT_KEYS") == where
    vols = compose().get("volumes") or {}
    assert KEYS_VOLUME in vols, f"no top-level named volume {KEYS_VOLUME!r}"
    assert not (vols[KEYS_VOLUME] or {}).get("external"), "the keys volume must be compose's own"


@pytest.mark.parametrize("name", node.ROLES)
def test_exposed_ports_are_the_roles(name):
    svc = services()[name]
    want = {node.PORTS[k] for k in node.ROLE_PORTS[name]}
    assert port_specs(svc.get("expose") or []) == want, \
        f"{name}: exposes {sorted(port_specs(svc.get('expose') or []))}, its role {sorted(want)}"
    stray = set(published(svc)) - want
    assert not stray, f"{name}: publishes {sorted(stray)}, which its role does not listen on"


@pytest.mark.parametrize("name", node.ROLES)
def test_healthcheck_asks_the_node(name):
    svc = services()[name]
    hc = health_words(svc)
    cmd = words(svc["command"])
    if not node.ROLE_PORTS[name]:
        assert hc is None, f"{name} serves nothing, so it has no healthcheck"
        return
    assert hc == [cmd[0], "health", name], f"{name}: healthcheck {hc!r}"
    spec = svc["healthcheck"]
    interval = seconds(spec.get("interval"), 30)
    grace = seconds(spec.get("start_period"), 0) + interval * int(spec.get("retries", 3))
    wait = float(effective(svc, "SPOTT_WAIT"))
    assert grace >= wait, (f"{name}: unhealthy after {grace:g} s, but the role may wait "
                           f"SPOTT_WAIT={wait:g} s for keys or peers")


@pytest.mark.parametrize("name", node.ROLES)
def test_depends_on(name):
    svc = services()
    assert depends(svc[name]) == DEPENDS[name], f"{name}: depends_on {depends(svc[name])}"
    for other, condition in depends(svc[name]).items():
        if condition == "service_healthy":
            assert health_words(svc[other]), f"{name} waits for {other} to be healthy, " \
                                             f"but {other} has no healthcheck"


def test_planner_worker_is_scalable():
    svc = services()
    worker = svc["planner-worker"]
    assert "container_name" not in worker, "a container_name stops --scale"
    assert "hostname" not in worker, "every replica would have the same hostname"
    assert not worker.get("ports"), "a host port stops --scale (the second replica clashes)"
    # scale, which both compose versions read (v1 reads deploy.replicas only with
    # --compatibility)
    replicas = worker.get("scale")
    assert "deploy" not in worker, "deploy.replicas: docker-compose v1 ignores it"
    least = int(effective(svc["planner-head"], "SPOTT_MIN_WORKERS"))
    assert isinstance(replicas, int) and replicas >= max(2, least), \
        f"scale {replicas!r}: want at least 2 and SPOTT_MIN_WORKERS={least}"


def test_one_image_every_service_can_build():
    """One image, and one build of it in every service: a fresh engine has no
    spott:latest, and docker-compose v1 pulls (from a registry that has none) the image
    of a service without a build, creating planner-worker before planner-head."""
    svc = services()
    builds = set()
    for name, s in svc.items():
        assert s.get("image") == IMAGE, f"{name}: image {s.get('image')!r}, not {IMAGE}"
        assert "build" in s, f"{name}: no build, so a fresh engine pulls {IMAGE}"
        build = s["build"]
        context = build if isinstance(build, str) else build.get("context", ".")
        dockerfile_name = "Dockerfile" if isinstance(build, str) else build.get("dockerfile",
                                                                                "Dockerfile")
        builds.add((context, dockerfile_name))
    assert len(builds) == 1, f"services build differently: {builds}"
    context, dockerfile_name = builds.pop()
    assert (ROOT / context).resolve() == ROOT and (ROOT / context / dockerfile_name) == DOCKERFILE


# -- docker compose itself, where it runs --------------------------------------------------

def _compose_cli():
    for argv in (["docker", "compose"], ["docker-compose"]):
        if shutil.which(argv[0]) is None:
            continue
        try:
            r = subprocess.run(argv + ["version"], capture_output=True, text=True, timeout=30)
        except (OSError, subprocess.TimeoutExpired):
            continue
        if r.returncode == 0:
            return argv
    return None


def test_docker_compose_config_accepts_the_file():
    cli = _compose_cli()
    if cli is None:
        pytest.skip("neither `docker compose` nor docker-compose works here "
                    "(no compose plugin); the file is checked by parsing only")
    r = subprocess.run(cli + ["-f", str(COMPOSE), "config", "-q"], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr


def test_cli_doc_documents_every_variable():
    """docs/cli.md's table of spott-node's variables lists every variable a role reads."""
    from controller.node import ENV
    doc = (ROOT / "docs" / "cli.md").read_text()
    missing = [k for k in ENV if f"| `{k}` |" not in doc]
    assert not missing, f"docs/cli.md does not document {missing}"
