"""``[HOST:]PORT`` as the view (``spott-view --bind``, ``spott-demo --view``) and the
live Foxglove server (``--foxglove``) take it."""
from __future__ import annotations

from harmonic_mpi.errors import UserError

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
