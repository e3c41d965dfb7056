"""``harmonic-planner``: the planner service's command line (docs/service.md).

Parses and checks the arguments, loads the map, binds the ROUTER socket (CURVE
where asked) and runs ``service.server.serve``; under ``mpiexec`` rank 0 serves
and the other ranks relax the levels.  Exit status 0 after shutdown, SIGTERM or
SIGINT (one JSON line of the final status on stdout); 1 with one line on stderr
for bad arguments, a bad map or key files, or an address that cannot be bound.
"""
from __future__ import annotations

import json
import math
import signal
import sys
from pathlib import Path

import zmq

from .. import data
from ..errors import ArgumentParser as _Parser, UserError
from ..lines import write_line
from ..mpi.balance import BALANCE_MODES
from ..mpi.config import LEVEL_RANKS      # loads no MPI: mpi4py only under mpiexec
from ..service import protocol as P
from ..service.server import GRACE_S, Service, serve

DEMO_MAP = data.path(data.DEMO_FLOOR)
LOCAL_SOLVERS = ("multigrid", "rbgs", "direct")      # the first is the default
MPI_SOLVERS = ("multigrid", "sor", "rbgs")     # the first is the default
SOLVERS = ("multigrid", "rbgs", "direct", "sor")

HARD_FRAME = 16            # peers sending frames over 16 x --max-frame are cut off by libzmq
SHUTDOWN_LINGER_MS = 500   # after a shutdown request, time for its reply to leave


def build_parser():
    p = _Parser(prog="harmonic-planner",
                description="The planner service: a ZeroMQ ROUTER that keeps the anytime field "
                            "iterating and answers msgpack requests (docs/service.md).")
    p.add_argument("--bind", default="tcp://127.0.0.1:5555",
                   help="endpoint (default tcp://127.0.0.1:5555; port 0 or *: any free one, "
                        "printed when serving); an address other than loopback or ipc needs "
                        "--curve-dir or --insecure")
    p.add_argument("--map", help="map file: .map, .yaml, .png/.pgm or .npy (default: the "
                                 "bundled demo floor, harmonic_mpi/data/spott_office.yaml)")
    p.add_argument("--resolution", type=float, metavar="R",
                   help="metres per cell (default: the map file's own; 1 for .map)")
    p.add_argument("--window", type=int, metavar="W",
                   help="the field covers W x W cells around the robot (default: the whole map)")
    p.add_argument("--radius", type=float, default=0.0, metavar="R",
                   help="robot radius in metres: obstacles (a priori and added) are grown by it, "
                        "so the field lives in configuration space (default 0)")
    p.add_argument("--levels", type=int, default=3, metavar="L", help="anytime levels (default 3)")
    p.add_argument("--solver", choices=SOLVERS,
                   help="one process: multigrid (default; a step is one cycle of the coarsest "
                        "unconverged level, ~30 ms at 512^2), rbgs (a step is one sweep per "
                        "level, ~1 ms) or direct (a step is one LU solve, ~200 ms at 512^2, and "
                        "requests wait for it); under mpiexec, relaxed by the slaves on strips: "
                        "multigrid (default; a step is one cycle of every level), sor or rbgs")
    p.add_argument("--level-ranks", choices=LEVEL_RANKS, default="shared",
                   help="under mpiexec: every slave holds a part of every level (shared, the "
                        "default) or each level has its own slaves (split)")
    p.add_argument("--balance", choices=BALANCE_MODES, default="dynamic",
                   help="under mpiexec: strips follow the slaves' speeds, none, static (a "
                        "calibration at the start) or dynamic (default: also each round's "
                        "measured rates for the next round)")
    p.add_argument("--mpi-timeout", type=float, default=30.0, metavar="S",
                   help="under mpiexec: a rank silent this long ends the job (default 30)")
    p.add_argument("--tol", type=float, default=1e-6, help="convergence tolerance (default 1e-6)")
    p.add_argument("--unknown-free", action="store_true",
                   help="unknown cells of ROS and image maps are free (default blocked)")
    p.add_argument("--curve-dir", metavar="DIR",
                   help="CURVE keys: DIR/server.key_secret and the authorised clients' public "
                        "keys in DIR/clients/*.key")
    p.add_argument("--insecure", action="store_true",
                   help="allow a non-loopback address without CURVE")
    p.add_argument("--max-frame", type=int, default=P.MAX_FRAME, metavar="BYTES",
                   help=f"largest request or reply payload (default {P.MAX_FRAME})")
    p.add_argument("--grace-ms", type=float, default=GRACE_S * 1e3, metavar="MS",
                   help="while iterating, wait this long after a reply for the next request "
                        f"before sweeping (default {GRACE_S * 1e3:g}; 0: sweep at once)")
    return p


def _check(args, distributed: bool):
    if args.resolution is not None and not (math.isfinite(args.resolution) and args.resolution > 0):
        raise UserError(f"--resolution {args.resolution:g}: must be a positive number of metres")
    if args.window is not None and args.window < 3:
        raise UserError(f"--window {args.window}: must be at least 3 cells")
    if not (math.isfinite(args.radius) and args.radius >= 0):
        raise UserError(f"--radius {args.radius:g}: must be a number of metres >= 0")
    if args.levels < 1:
        raise UserError(f"--levels {args.levels}: must be at least 1")
    if not (math.isfinite(args.tol) and args.tol > 0):
        raise UserError(f"--tol {args.tol:g}: must be positive")
    if args.max_frame < 1024:
        raise UserError(f"--max-frame {args.max_frame}: must be at least 1024 bytes")
    if not (math.isfinite(args.grace_ms) and 0 <= args.grace_ms <= 100):
        raise UserError(f"--grace-ms {args.grace_ms:g}: must be between 0 and 100")
    if not (math.isfinite(args.mpi_timeout) and args.mpi_timeout > 0):
        raise UserError(f"--mpi-timeout {args.mpi_timeout:g}: must be a positive number of seconds")
    allowed = MPI_SOLVERS if distributed else LOCAL_SOLVERS
    args.solver = args.solver or allowed[0]
    if args.solver not in allowed:
        raise UserError(f"--solver {args.solver}: " + (
            f"under mpiexec choose {' or '.join(MPI_SOLVERS)}" if distributed else
            f"{args.solver} needs mpiexec -n P (P >= 2); in one process choose "
            f"{' or '.join(LOCAL_SOLVERS)}"))
    if not P.is_local_endpoint(args.bind) and not (args.curve_dir or args.insecure):
        raise UserError(f"--bind {args.bind} is not a loopback or ipc address: give --curve-dir "
                        "DIR (server.key_secret, clients/*.key) or --insecure")


def _curve_keys(directory):
    """(public, secret) of the server and the clients' folder, checked."""
    import zmq.auth
    d = Path(directory)
    secret_file, clients = d / "server.key_secret", d / "clients"
    if not secret_file.is_file():
        raise UserError(f"--curve-dir {d}: no server.key_secret (make one with "
                        "zmq.auth.create_certificates(DIR, 'server'))")
    if not clients.is_dir() or not any(clients.glob("*.key")):
        raise UserError(f"--curve-dir {d}: no client public keys in {clients}/*.key")
    try:
        public, secret = zmq.auth.load_certificate(secret_file)
    except (OSError, ValueError) as e:
        raise UserError(f"{secret_file}: not a CURVE certificate: {e}") from None
    if not secret:
        raise UserError(f"{secret_file}: holds no secret key")
    return public, secret, clients


def _load(args, master=None):
    from ..maps import OccupancyGrid, load_map
    from ..service.engine import FieldEngine
    if args.map is None:
        if not DEMO_MAP.is_file():
            raise UserError(f"no --map given and no bundled map at {DEMO_MAP}")
        args.map = str(DEMO_MAP)
    grid = load_map(args.map, unknown_blocked=not args.unknown_free)
    if args.resolution is not None:
        grid = OccupancyGrid(grid.blocked, args.resolution, grid.origin, grid.name, grid.meta)
    radius_cells = args.radius / grid.resolution
    if radius_cells > 0:
        from ..maps.padding import inflate
        grid = inflate(grid, radius_cells)
    if master is None:
        engine = FieldEngine(grid.blocked, window=args.window, levels=args.levels,
                             solver=args.solver, tol=args.tol)
    else:
        from ..service.mpi_engine import MpiEngine
        engine = MpiEngine(master, grid.blocked, window=args.window, levels=args.levels,
                           solver=args.solver, tol=args.tol, sharing=args.level_ranks,
                           balance=args.balance)
    return Service(grid, engine, args.max_frame, radius_cells)


class _Stop:
    """SIGTERM/SIGINT: stop the loop (or, before it runs, stop it at once)."""

    def __init__(self):
        self.service, self.early = None, False

    def __call__(self, *_):
        if self.service is None:
            self.early = True
        else:
            self.service.stopping = True


def main(argv=None) -> int:
    """One process, or under ``mpiexec -n P`` rank 0 serving while the others relax."""
    from ..mpi.roles import dispatch
    return dispatch("harmonic-planner", lambda: build_parser().parse_args(argv),
                    lambda args: _serve_main(args, None, False), _serve_master, persistent=True)


def _serve_master(args, master) -> int:
    if master.slaves < 1:
        print("harmonic-planner: error: under mpiexec give at least 2 ranks (rank 0 serves, "
              "the others relax)", file=sys.stderr)
        return 1
    return _serve_main(args, master, True)


def _serve_main(args, master, distributed: bool) -> int:
    from ..service import startup
    startup.mark("main")
    stop = _Stop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, stop)
    service = None
    try:
        _check(args, distributed)
        keys = _curve_keys(args.curve_dir) if args.curve_dir else None
        service = _load(args, master)
        startup.mark("map")
        # before serving, so that no request waits for it; rank 0 under mpiexec never sweeps
        service.engine.warm_up(sweep=master is None)
        startup.mark("warm")
    except UserError as e:
        print(f"harmonic-planner: error: {e}", file=sys.stderr)
        if master is not None:
            master.fail(str(e), exit_code=1)
        return 1
    ctx = zmq.Context()
    auth = sock = None
    try:
        sock = ctx.socket(zmq.ROUTER)
        sock.linger = 0
        sock.setsockopt(zmq.MAXMSGSIZE, HARD_FRAME * args.max_frame)
        if keys:
            from zmq.auth.thread import ThreadAuthenticator
            auth = ThreadAuthenticator(ctx)
            auth.start()
            auth.configure_curve(domain="*", location=str(keys[2]))
            sock.curve_publickey, sock.curve_secretkey = keys[0], keys[1]
            sock.curve_server = True
        try:
            sock.bind(args.bind)
        except zmq.ZMQError as e:
            print(f"harmonic-planner: error: --bind {args.bind}: {e}", file=sys.stderr)
            if master is not None:
                master.fail(None, exit_code=1)
            return 1
        service.endpoint = sock.getsockopt_string(zmq.LAST_ENDPOINT)   # port 0 or *: the one taken
        startup.mark("serving")
        stop.service = service
        service.stopping |= stop.early
        ranks = "" if master is None else f" with {master.slaves} relaxing ranks"
        print(f"harmonic-planner: serving {args.map} on {service.endpoint}{ranks}"
              f"{' with CURVE' if keys else ''}", file=sys.stderr, flush=True)
        serve(service, sock, args.grace_ms / 1e3)
        service.engine.close()
        write_line(json.dumps(service._status()))
        return 0
    finally:
        if sock is not None:
            sock.close(linger=SHUTDOWN_LINGER_MS if service.shutdown_asked else 0)
        if auth is not None:
            auth.stop()
        ctx.term()


if __name__ == "__main__":
    sys.exit(main())
