"""spott-node's parts that need no network of hosts: the keys folder, worker
discovery, the mpiexec command, health of UDP ports, and its errors."""
import socket
import subprocess
import sys

import pytest

from controller import node
from harmonic_mpi.cli import serve as server

NODE = [sys.executable, "-m", "controller.node"]


@pytest.fixture
def keys(tmp_path, monkeypatch):
    monkeypatch.setenv("SPOTT_KEYS", str(tmp_path / "keys"))
    return tmp_path / "keys"


def test_make_keys_fills_the_folder_once_and_the_service_takes_them(keys):
    node.make_keys(ssh=False)
    assert (keys / "READY").is_file() and len((keys / "radio.key").read_text().strip()) == 64
    public, secret, clients = server._curve_keys(keys / "curve")     # what --curve-dir checks
    assert secret and [p.name for p in clients.glob("*.key")] == ["controller.key"]
    from harmonic_mpi.service.client import Curve
    assert Curve.from_files(keys / "curve" / "server.key",
                            keys / "curve" / "controller.key_secret").secret
    before = (keys / "radio.key").read_text()
    node.make_keys(ssh=False)                                          # READY: kept as it is
    assert (keys / "radio.key").read_text() == before


def test_the_other_roles_wait_for_the_keys_then_give_up(keys, monkeypatch):
    monkeypatch.setenv("SPOTT_WAIT", "0.3")
    with pytest.raises(node.NodeError, match="no keys .* after 0.3 s"):
        node.wait_keys()
    node.make_keys(ssh=False)
    node.wait_keys()


def test_a_host_list_is_taken_as_it_is(monkeypatch):
    monkeypatch.setenv("SPOTT_WORKERS", "w1, w2,")
    assert node.find_workers() == ["w1", "w2"]


def test_a_dns_name_waits_for_enough_workers_and_takes_late_ones(monkeypatch):
    """Docker's DNS gives one address per replica; the third answers late."""
    monkeypatch.setenv("SPOTT_WORKERS", "planner-worker")
    monkeypatch.setenv("SPOTT_MIN_WORKERS", "2")
    clock = {"t": 0.0}
    monkeypatch.setattr(node.time, "monotonic", lambda: clock["t"])
    monkeypatch.setattr(node.time, "sleep", lambda s: clock.__setitem__("t", clock["t"] + s))
    monkeypatch.setattr(node, "_addresses", lambda name: ["10.0.0.3", "10.0.0.2", "10.0.0.4"])
    up = {"10.0.0.2": 1.0, "10.0.0.3": 1.5, "10.0.0.4": 2.5}        # sshd up at these times
    monkeypatch.setattr(node, "_reachable", lambda host, port: clock["t"] >= up[host])
    assert node.find_workers() == ["10.0.0.2", "10.0.0.3", "10.0.0.4"]
    assert 1.5 <= clock["t"] <= 5.0


def test_too_few_workers_is_an_error_naming_the_count(monkeypatch):
    monkeypatch.setenv("SPOTT_WORKERS", "planner-worker")
    monkeypatch.setenv("SPOTT_MIN_WORKERS", "3")
    monkeypatch.setenv("SPOTT_WAIT", "0.2")
    monkeypatch.setattr(node, "_addresses", lambda name: ["10.0.0.2"])
    monkeypatch.setattr(node, "_reachable", lambda host, port: True)
    with pytest.raises(node.NodeError, match="1 of 3 workers"):
        node.find_workers()


def test_planner_command_puts_rank_0_here_and_one_slave_on_each_worker(keys, monkeypatch):
    monkeypatch.setenv("SPOTT_LAUNCHER_EXEC", "/x/netns_launcher.sh")
    monkeypatch.setenv("SPOTT_IFACE", "eth0")
    argv = node.planner_argv(["w1", "w2"])
    assert argv[:5] == ["mpiexec", "-launcher", "ssh", "-launcher-exec", "/x/netns_launcher.sh"]
    assert argv[argv.index("-hosts") + 1] == f"{socket.gethostname()},w1,w2"
    assert argv[argv.index("-n") + 1] == "3" and argv[argv.index("-iface") + 1] == "eth0"
    cmd = argv[argv.index("harmonic-planner"):]
    assert cmd[cmd.index("--bind") + 1] == "tcp://*:5555"
    assert cmd[cmd.index("--curve-dir") + 1] == str(keys / "curve")
    # the service takes every option the head gives it
    args = server.build_parser().parse_args(cmd[1:])
    assert args.curve_dir == str(keys / "curve") and args.levels == 3


def test_udp_health_sees_a_bound_port_only():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        assert node._udp_bound(port)
    assert not node._udp_bound(port)


@pytest.mark.parametrize("args, env, words", [
    (["bogus"], {}, "ROLE one of"),
    (["health"], {}, "ROLE one of"),
    (["robot"], {"SPOTT_START": "1 2"}, "SPOTT_START='1 2': expected 3 numbers"),
    (["controller"], {"SPOTT_GOAL": "x y"}, "SPOTT_GOAL='x y': expected 2 numbers"),
    (["planner-head"], {"SPOTT_WORKERS": "", "SPOTT_LAUNCHER_EXEC": "/bin/true"},
     "SPOTT_WORKERS is empty"),
    (["planner-head"], {"SPOTT_MIN_WORKERS": "none"}, "SPOTT_MIN_WORKERS='none'"),
])
def test_bad_configuration_one_line_exit_1(tmp_path, args, env, words):
    full = {"PATH": "/usr/bin:/bin", "SPOTT_KEYS": str(tmp_path / "keys"), "SPOTT_WAIT": "5",
            **env}
    if args[0] in ("robot", "controller"):
        node_env = dict(full, SPOTT_KEYS=str(tmp_path / "keys"))
        subprocess.run(NODE + ["planner-head"], env=dict(node_env, SPOTT_WORKERS="",
                                                          SPOTT_LAUNCHER_EXEC="/bin/true"),
                       capture_output=True, timeout=60)       # makes the keys, then refuses
    r = subprocess.run(NODE + args, env=full, capture_output=True, text=True, timeout=60)
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("spott-node: error:") and words in lines[0], r.stderr
