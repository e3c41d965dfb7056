"""``[HOST:]PORT`` as the view (``spott-view --bind``, ``spott-demo --view``) and the
live Foxglove server (``--foxglove``) take it."""
from __future__ import annotations

from harmonic_mpi.errors import UserError
from harmonic_mpi.service.protocol import is_loopback

DEFAULT_HOST = "127.0.0.1"


def parse_bind(text: str, flag: str = "--bind"):
    """(host, port) from [HOST:]PORT (``[v6]:PORT`` too); a bad one names ``flag``."""
    host, sep, port = str(text).rpartition(":")
    host = host.strip("[]") if sep else DEFAULT_HOST
    try:
        number = int(port)
    except ValueError:
        number = -1
    if not 0 <= number < 65536:
        raise UserError(f"{flag} {text}: expected [HOST:]PORT with a port 0 to 65535")
    return host or DEFAULT_HOST, number


def live_bind(spec: str, flag: str = "--foxglove") -> tuple:
    """(host, port) of ``--foxglove [HOST:]PORT``; UserError when bad or not loopback."""
    host, port = parse_bind(spec, flag)
    if not is_loopback(host):
        raise UserError(f"{flag} {spec}: loopback only (the server checks no token; "
                        f"reach it through a tunnel, e.g. ssh -L {port}:127.0.0.1:{port})")
    return host, port


def check_peers(args) -> None:
    """``--controller`` and ``--planner`` endpoints, and the CURVE key pair, as the
    view (spott-view) and the Foxglove bridge (spott-foxglove) take them."""
    for name in ("controller", "planner"):
        ep = getattr(args, name)
        if ep is not None and not ep.startswith(("tcp://", "ipc://")):
            raise UserError(f"--{name} {ep}: expected tcp://HOST:PORT or ipc://PATH")
    if bool(args.curve_server_key) != bool(args.curve_client_key):
        raise UserError("--curve-server-key and --curve-client-key go together")
