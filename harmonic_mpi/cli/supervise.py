"""``harmonic-supervise``: runs the planner job and starts it again when it fails
(``service.supervisor``; docs/service.md).

    harmonic-supervise [--max-restarts N] [--window S] [--backoff S] -- \\
        mpiexec -n 3 harmonic-planner --bind tcp://127.0.0.1:5555 ...

A ``--bind`` on port 0 is given a free port first, so that every restart serves on
the same endpoint.  Exit status 0 after the job ends cleanly (a ``shutdown``
request, SIGTERM) or the supervisor is stopped; 1 with one line on stderr after
giving up, or for bad arguments."""
from __future__ import annotations

import signal
import socket
import sys

from ..errors import ArgumentParser as _Parser, UserError
from ..service.supervisor import Policy, Supervisor

PROG = "harmonic-supervise"


def build_parser():
    p = _Parser(prog=PROG, description="Run the planner job (after --) and start it again, "
                                       "with back-off, when it ends abnormally.")
    p.add_argument("--max-restarts", type=int, default=Policy.max_restarts, metavar="N",
                   help=f"give up after N restarts within --window (default {Policy.max_restarts})")
    p.add_argument("--window", type=float, default=Policy.window_s, metavar="S",
                   help=f"seconds the restarts are counted over (default {Policy.window_s:g})")
    p.add_argument("--backoff", type=float, default=Policy.backoff_s, metavar="S",
                   help=f"the first restart's wait, doubled for each restart in the window, "
                        f"at most {Policy.max_backoff_s:g} s (default {Policy.backoff_s:g})")
    return p


def fixed_endpoint(argv: list) -> list:
    """``argv`` with a tcp ``--bind`` on port 0 or * given a free port of its host."""
    out = list(argv)
    for i, a in enumerate(out):
        if a == "--bind" and i + 1 < len(out):
            at, value, prefix = i + 1, out[i + 1], ""
        elif a.startswith("--bind="):
            at, value, prefix = i, a[len("--bind="):], "--bind="
        else:
            continue
        head, _, port = value.rpartition(":")
        if value.startswith("tcp://") and port in ("0", "*"):
            host = head[len("tcp://"):].strip("[]")
            with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
                try:
                    s.bind(("" if host == "*" else host, 0))
                except OSError as e:
                    raise UserError(f"--bind {value}: {e.strerror or e}") from None
                out[at] = f"{prefix}{head}:{s.getsockname()[1]}"
    return out


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        if "--" not in argv or argv.index("--") == len(argv) - 1:
            raise UserError("give the job's command after --, e.g. -- mpiexec -n 3 "
                            "harmonic-planner --bind tcp://127.0.0.1:5555")
        cut = argv.index("--")
        args = build_parser().parse_args(argv[:cut])
        try:
            policy = Policy(args.max_restarts, args.window, args.backoff)
        except ValueError as e:
            raise UserError(str(e)) from None
        job = fixed_endpoint(argv[cut + 1:])
    except UserError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 1
    sup = Supervisor(job, policy, PROG)
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, sup.stop)
    return sup.run()


if __name__ == "__main__":
    sys.exit(main())
