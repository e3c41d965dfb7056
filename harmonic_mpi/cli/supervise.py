"""``harmonic-supervise``: runs the planner job and starts it again when it fails
(``service.supervisor``; docs/service.md).

    harmonic-supervise [--max-restarts N] [--window S] [--backoff S] -- \\
        mpiexec -n 3 harmonic-planner --bind tcp://127.0.0.1:5555 ...
    harmonic-supervise --hosts h1,h2,h3 [--probe-exec CMD | --probe-port P] \\
        [--min-hosts N] -- mpiexec -hosts {hosts} -n {n} harmonic-planner ...

With ``--hosts``, each start first asks every host whether it answers (``CMD HOST
true`` exits 0, or a TCP connection to port P; default: port 22, sshd's), and the
job gets those that do: ``{hosts}`` becomes their comma list and ``{n}`` their
count.  A host that does not answer is dropped from that start, and taken back at
the first start where it answers again.

A ``--bind`` on port 0 is given a free port first, so that every restart serves on
the same endpoint.  Exit status 0 after the job ends cleanly (a ``shutdown``
request, SIGTERM) or the supervisor is stopped; 1 with one line on stderr after
giving up, or for bad arguments."""
from __future__ import annotations

import shlex
import signal
import socket
import sys

from ..errors import ArgumentParser as _Parser, UserError
from ..service.supervisor import (HOST_MISSES, HOST_WATCH_S, PROBE_S, HostPool, Policy, Supervisor,
                                  exec_probe, tcp_probe)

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
    p.add_argument("--hosts", metavar="H1,H2,...",
                   help="the hosts the job may use: {hosts} and {n} in its command become "
                        "those that answer and their count")
    how = p.add_mutually_exclusive_group()
    how.add_argument("--probe-exec", metavar="CMD",
                     help="a host answers when CMD HOST true exits 0 within "
                          f"{PROBE_S:g} s (mpiexec's launcher, say)")
    how.add_argument("--probe-port", type=int, metavar="P",
                     help="a host answers when it takes a TCP connection on port P "
                          "(default 22, with --hosts)")
    p.add_argument("--watch", type=float, default=HOST_WATCH_S, metavar="S",
                   help=f"with --hosts: ask the running job's hosts every S seconds, and end "
                        f"the job when one misses {HOST_MISSES} in a row, to start it again on "
                        f"those that answer (default {HOST_WATCH_S:g}; 0: only before a start)")
    p.add_argument("--min-hosts", type=int, default=1, metavar="N",
                   help="fewer answering is a failed start, retried as a failed job is "
                        "(default 1)")
    return p


def host_pool(args, job: list):
    """The HostPool and the job's builder for ``--hosts``; (None, job) without it."""
    if args.hosts is None:
        if args.probe_exec or args.probe_port is not None:
            raise UserError("--probe-exec and --probe-port need --hosts")
        return None, job
    hosts = [h.strip() for h in args.hosts.split(",") if h.strip()]
    if not hosts:
        raise UserError("--hosts: give at least one host")
    if not any("{hosts}" in a for a in job):
        raise UserError("--hosts: the job's command must name {hosts} (and {n} for its count)")
    if args.probe_exec is not None:
        command = shlex.split(args.probe_exec)
        if not command:
            raise UserError("--probe-exec: give a command")
        probe = exec_probe(command)
    else:
        port = 22 if args.probe_port is None else args.probe_port
        if not 0 < port < 65536:
            raise UserError(f"--probe-port {port}: expected 1 to 65535")
        probe = tcp_probe(port)
    try:
        pool = HostPool(hosts, probe, args.min_hosts)
    except ValueError as e:
        raise UserError(str(e)) from None

    def build(up: list) -> list:
        return [a.replace("{hosts}", ",".join(up)).replace("{n}", str(len(up))) for a in job]
    return pool, build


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
    if "--" not in argv and {"-h", "--help"} & set(argv):
        build_parser().parse_args(["--help"])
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
        if not (args.watch >= 0 and args.watch < float("inf")):
            raise UserError(f"--watch {args.watch:g}: give seconds, at least 0")
        pool, job = host_pool(args, fixed_endpoint(argv[cut + 1:]))
    except UserError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 1
    sup = Supervisor(job, policy, PROG, pool=pool, watch_s=args.watch or None)
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, sup.stop)
    return sup.run()


if __name__ == "__main__":
    sys.exit(main())
