"""``spott-controller --record FILE.mcap``: the run as MCAP in Foxglove's schemas
(docs/recording.md).

``Recorder`` is one of the controller's sinks: it gets every message that
``controller/frames.py`` and ``controller/watch.py`` build (``send``) and writes
each as the Foxglove message of its topic, at its own ``unix`` time (the MCAP
log time and the messages' timestamps: one clock for the whole file).  The work a
``send`` does is a few small conversions; the writer compresses whole chunks
(zstd), so that the controller's loop keeps its rate.
"""
from __future__ import annotations

import json
import math
import queue
import sys
import threading
from collections import Counter

import numpy as np
import foxglove
from foxglove import channels as C
from foxglove import messages as M         # foxglove-sdk 0.30 (pyproject's floor)

from harmonic_mpi.service.protocol import unpack_bits

from . import frames

NUMERIC = getattr(M, "PackedElementFieldNumericType", None) or M.NumericType
WORLD, ROBOT = "map", "robot"
TRAJECTORY_HZ = 1.0            # the trajectory so far, rewritten whole: not every tick
TRAJECTORY_STEP_M = 0.05       # a pose joins the trajectory this far from the last one
MAX_TRAJECTORY = 1000          # then every other pose goes: a long run keeps small messages
FRAME_SKIP = ("kind", "unix", "pose", "sonar", "bearings", "echoes")   # not for /controller/rule
OCCUPIED = 100                 # /map: 0 free, 100 blocked (as nav_msgs/OccupancyGrid)
FLUSH_S = 1.0                  # a chunk is finished at least this often: a SIGKILL loses less

RULE_SCHEMA = {"title": "spott.Rule", "type": "object",
               "description": "One controller tick: the TR rule fired, its state and command"}
STATUS_SCHEMA = {"title": "spott.PlannerStatus", "type": "object",
                 "description": "The planner's status (null and an error when it does not answer)"}

IDENTITY = M.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)


def unix_ns(unix: float) -> int:
    """A message's ``unix`` seconds as the MCAP log time (integer nanoseconds)."""
    return int(round(float(unix) * 1e9))


def _stamp(ns: int):
    return M.Timestamp(*divmod(ns, 1_000_000_000))


def _yaw(theta: float):
    return M.Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2), w=math.cos(theta / 2))


def _pose(x: float, y: float, theta: float | None = None):
    return M.Pose(position=M.Vector3(x=float(x), y=float(y), z=0.0),
                  orientation=IDENTITY if theta is None else _yaw(theta))


def _along(points) -> list:
    """Poses at ``points`` [[x, y], ...], each heading to the next (the last as the one
    before it), so that Foxglove's arrows follow the path."""
    out, heading = [], 0.0
    for i, (x, y) in enumerate(points):
        if i + 1 < len(points):
            nx, ny = points[i + 1]
            if (nx, ny) != (x, y):
                heading = math.atan2(ny - y, nx - x)
        out.append(_pose(x, y, heading))
    return out


def _grid(ns: int, top_down: np.ndarray, cell: float, corner, name: str, numeric):
    """A Foxglove Grid of ``top_down`` (rows from the top, as our maps): Foxglove's rows
    go from the grid's pose along +x, then +y, so the rows are flipped and the pose is
    the world bottom-left corner ``corner``."""
    a = np.ascontiguousarray(top_down[::-1])
    h, w = a.shape
    return M.Grid(timestamp=_stamp(ns), frame_id=WORLD, pose=_pose(*corner),
                  column_count=w, cell_size=M.Vector2(x=float(cell), y=float(cell)),
                  row_stride=w * a.itemsize, cell_stride=a.itemsize,
                  fields=[M.PackedElementField(name=name, offset=0, type=numeric)],
                  data=a.tobytes())


class Recorder:
    """Writes the controller's messages to the MCAP file ``path`` (created or truncated;
    OSError if it cannot be).  ``send(msg)`` writes one, ``close()`` finishes the file;
    ``counts`` is the messages written per topic."""

    def __init__(self, path):
        self.path = str(path)
        open(self.path, "wb").close()       # a plain OSError (strerror, filename) for a bad path
        ctx = foxglove.Context()            # its own: these channels go to this file only
        self._writer = foxglove.open_mcap(self.path, allow_overwrite=True, context=ctx)
        self._writer.write_metadata("spott", {"clock": "unix", "frame_world": WORLD,
                                              "frame_robot": ROBOT})
        self._start(ctx)

    def _start(self, ctx) -> None:
        """The channels' context (a file's, or a live server's: controller/live.py) and
        the conversions' state."""
        self._ctx = ctx
        self._channels = {}
        self.counts = Counter()
        self.skipped = Counter()            # why messages were not written
        self.map_info = None
        self.trajectory, self._trajectory_ns, self._trajectory_dirty = [], None, False
        self._last_ns = None
        self._flushed_ns, self._dirty = None, False
        self._fields = {}                   # level -> what was written last (unchanged: skipped)
        self._warned = set()
        self.closed = False
        self._handlers = {"map": self._map, "frame": self._frame, "sonar_map": self._sonar_map,
                          "planner": self._planner, "field": self._field, "path": self._path}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- the sink -----------------------------------------------------------------------

    def send(self, msg: dict) -> None:
        if self.closed:
            return
        kind = msg.get("kind")
        handler = self._handlers.get(kind)
        if handler is None:
            self.skipped[f"kind {kind}"] += 1
            return
        try:
            ns = unix_ns(msg["unix"])
            handler(msg, ns)
        except (KeyError, TypeError, ValueError, IndexError) as e:
            # a malformed message loses itself, never the robot's controller loop
            self.skipped[f"bad {kind}"] += 1
            if kind not in self._warned:
                self._warned.add(kind)
                print(f"spott-controller: --record: a {kind} message not written "
                      f"({type(e).__name__}: {e})", file=sys.stderr)
            return
        self._last_ns = ns if self._last_ns is None else max(self._last_ns, ns)
        self._dirty = True
        if self._flushed_ns is None:
            self._flushed_ns = ns
        elif ns - self._flushed_ns >= FLUSH_S * 1e9:
            self.flush()

    def flush(self) -> None:
        """Finish the chunk in hand and write it out.  A controller killed with SIGKILL
        leaves a file without its summary, which a linear reader (``mcap``'s
        NonSeekingReader, spott-replay) reads up to the last chunk finished: without
        this, a run's first megabyte (about a minute of the demo) would be lost whole."""
        if self.closed or not self._dirty:
            return
        self._dirty = False
        self._flushed_ns = self._last_ns
        try:
            self._writer.flush()
        except Exception as e:          # a full disk: the run goes on, and close() says it
            if "flush" not in self._warned:
                self._warned.add("flush")
                print(f"spott-controller: --record: {self.path}: {e}", file=sys.stderr)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        try:
            if self._trajectory_dirty and self._last_ns is not None:
                self._write_trajectory(self._last_ns)     # the whole trajectory, last
        finally:
            try:
                self._writer.close()
            except OSError:
                raise
            except Exception as e:      # the SDK's own errors: the controller prints OSErrors
                raise OSError(f"{self.path}: {e}") from None

    # -- channels -----------------------------------------------------------------------

    def _log(self, topic: str, message, ns: int) -> None:
        self._channel(topic).log(message, log_time=ns)
        self.counts[topic] += 1

    def _channel(self, topic: str):
        """``topic``'s channel, made on first use (a live server advertises it then)."""
        ch = self._channels.get(topic)
        if ch is None:
            ch = self._channels[topic] = self._maker(topic)(topic)
        return ch

    def _wants(self, topic: str) -> bool:
        """Is ``topic``'s message to be made now?  A file wants every one; the live
        server only what a viewer subscribes to (``LiveServer._wants``)."""
        self._channel(topic)
        return True

    def _maker(self, topic: str):
        """The one registry of the channels' schemas: the fixed topics', and a level's
        field, a grid like the map's."""
        if topic.startswith("/field/level_"):
            return self._proto(C.GridChannel)
        return dict(self._fixed_makers())[topic]

    def _json_channel(self, schema):
        return lambda topic: foxglove.Channel(topic, schema=schema, context=self._ctx)

    def _proto(self, cls):
        return lambda topic: cls(topic, context=self._ctx)

    def _fixed_makers(self) -> list:
        """(topic, maker) of every channel a run has whatever its levels."""
        grid, poses = self._proto(C.GridChannel), self._proto(C.PosesInFrameChannel)
        return [("/map", grid), ("/sonar_map", grid), ("/robot/pose", self._proto(C.PoseInFrameChannel)),
                ("/tf", self._proto(C.FrameTransformChannel)), ("/sonar", self._proto(C.LaserScanChannel)),
                ("/paths/trajectory", poses), ("/paths/descent", poses),
                ("/controller/rule", self._json_channel(RULE_SCHEMA)),
                ("/planner/status", self._json_channel(STATUS_SCHEMA))]

    # -- the kinds ----------------------------------------------------------------------

    def _map(self, msg, ns):
        h, w = msg["shape"]
        res, origin = float(msg["resolution"]), (float(msg["origin"][0]), float(msg["origin"][1]))
        self.map_info = {"shape": (int(h), int(w)), "resolution": res, "origin": origin}
        if not self._wants("/map"):
            return
        cells = unpack_bits(msg["blocked"], (h, w)).astype(np.uint8) * OCCUPIED
        self._log("/map", _grid(ns, cells, res, origin, "occupancy", NUMERIC.Uint8), ns)

    def _sonar_map(self, msg, ns):
        if not self._wants("/sonar_map"):
            return
        logodds = frames.unpack_logodds(msg).astype("<f4")
        self._log("/sonar_map", _grid(ns, logodds, msg["resolution"], msg["origin"], "log_odds",
                                      NUMERIC.Float32), ns)

    def _field(self, msg, ns):
        """One level's log V, -inf kept as the protocol's -3e38 (finite: a colour map's
        minimum shows it), placed by its top-left map cell and the map's height."""
        if self.map_info is None:
            self.skipped["field before map"] += 1
            return
        level, (fh, fw), (col, row) = int(msg["level"]), msg["shape"], msg["origin"]
        if not self._wants(f"/field/level_{level}"):
            return
        key = (msg["log_v"], tuple(msg["shape"]), tuple(msg["origin"]))
        if self._fields.get(level) == key:      # unchanged (converged): the last one stands
            self.skipped["field unchanged"] += 1
            return
        self._fields[level] = key
        H = self.map_info["shape"][0]
        res, (ox, oy), f = self.map_info["resolution"], self.map_info["origin"], int(msg["factor"])
        corner = (ox + col * res, oy + (H - (row + fh * f)) * res)
        log_v = np.frombuffer(msg["log_v"], dtype="<f4").reshape(fh, fw)
        self._log(f"/field/level_{level}",
                  _grid(ns, log_v, msg["resolution"], corner, "log_v", NUMERIC.Float32), ns)

    def _path(self, msg, ns):
        if not self._wants("/paths/descent"):
            return
        self._log("/paths/descent",
                  M.PosesInFrame(timestamp=_stamp(ns), frame_id=WORLD, poses=_along(msg["points"])), ns)

    def _planner(self, msg, ns):
        if not self._wants("/planner/status"):
            return
        self._log("/planner/status", _json({"status": msg.get("status"), "error": msg.get("error")}), ns)

    def _frame(self, msg, ns):
        # every message of the tick is built before any is written: a malformed frame
        # is left out whole
        rule = _json({k: v for k, v in msg.items() if k not in FRAME_SKIP})
        pose = msg.get("pose")
        if pose is None:                    # no telemetry yet: nothing to place
            if self._wants("/controller/rule"):
                self._log("/controller/rule", rule, ns)
            return
        x, y, th = (float(c) for c in pose)
        stamp = _stamp(ns)
        builds = [("/controller/rule", lambda: rule),
                  ("/robot/pose",
                   lambda: M.PoseInFrame(timestamp=stamp, frame_id=WORLD, pose=_pose(x, y, th))),
                  ("/tf",
                   lambda: M.FrameTransform(timestamp=stamp, parent_frame_id=WORLD, child_frame_id=ROBOT,
                                            translation=M.Vector3(x=x, y=y, z=0.0), rotation=_yaw(th)))]
        if msg.get("sonar") is not None:
            builds.append(("/sonar", lambda: _scan(msg, stamp)))
        out = [(topic, build()) for topic, build in builds if self._wants(topic)]
        for topic, m in out:
            self._log(topic, m, ns)
        self._extend_trajectory(x, y, th)
        if self._trajectory_ns is None or ns - self._trajectory_ns >= 1e9 / TRAJECTORY_HZ:
            self._write_trajectory(ns)

    # -- the trajectory -----------------------------------------------------------------

    def _extend_trajectory(self, x, y, th):
        t = self.trajectory
        if len(t) >= 2 and math.hypot(x - t[-2][0], y - t[-2][1]) < TRAJECTORY_STEP_M:
            t[-1] = [x, y, th]              # near the last pose kept: the tail follows the robot
        else:
            t.append([x, y, th])
            if len(t) > MAX_TRAJECTORY:
                self.trajectory = t[:-1:2] + [t[-1]]
        self._trajectory_dirty = True

    def _write_trajectory(self, ns):
        self._trajectory_ns, self._trajectory_dirty = ns, False
        if not self._wants("/paths/trajectory"):
            return
        poses = [_pose(x, y, th) for x, y, th in self.trajectory]
        self._log("/paths/trajectory", M.PosesInFrame(timestamp=_stamp(ns), frame_id=WORLD, poses=poses), ns)


def _scan(msg, stamp):
    """The sonar ring in the robot's frame: the ranges count from the rim (the sonars sit
    at ``mount_radius``), so ``mount_radius`` is added to give ranges from the centre;
    intensity 1 marks an echo that the map does not explain."""
    bearings, mount = msg["bearings"], float(msg.get("mount_radius") or 0.0)
    echoes = msg.get("echoes") or [False] * len(bearings)
    return M.LaserScan(timestamp=stamp, frame_id=ROBOT, pose=_pose(0.0, 0.0),
                       start_angle=float(bearings[0]), end_angle=float(bearings[-1]),
                       ranges=[float(r) + mount for r in msg["sonar"]],
                       intensities=[1.0 if e else 0.0 for e in echoes])


def _json(obj) -> bytes:
    try:
        text = json.dumps(obj, separators=(",", ":"), allow_nan=False, default=str)
    except ValueError:              # a NaN or an infinity: not JSON, null instead
        text = json.dumps(_finite(obj), separators=(",", ":"), default=str)
    return text.encode()


def _finite(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


class InThread:
    """A sink whose ``send`` only queues: a thread of its own writes each message (the
    conversions, the chunks' compression) while the control loop waits for its next
    tick, so that a tick's work does not grow with the recording.  A full queue (the
    writer far behind) drops messages, counted, rather than hold the loop."""

    def __init__(self, sink, backlog: int = 4000):
        self.sink, self.dropped, self.failed = sink, 0, 0
        self._q = queue.Queue(maxsize=backlog)
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    def send(self, msg) -> None:
        try:
            self._q.put_nowait(msg)
        except queue.Full:
            self.dropped += 1

    def _run(self):
        while True:
            try:
                msg = self._q.get(timeout=FLUSH_S)
            except queue.Empty:         # a quiet spell: what was written goes to disk
                self.sink.flush()
                continue
            if msg is None:
                return
            try:
                self.sink.send(msg)
            except Exception as e:      # the SDK's own errors: this thread must outlive them,
                self.failed += 1        # or every later message would go nowhere, unsaid
                if self.failed == 1:
                    print(f"spott-controller: {type(self.sink).__name__}: a {msg.get('kind')} "
                          f"message not sent ({type(e).__name__}: {e})", file=sys.stderr, flush=True)

    def close(self, timeout: float = 30.0) -> None:
        """Write what is queued, then finish the file (its errors as OSError)."""
        self._q.put(None)
        self._thread.join(timeout)
        if self.dropped or self.failed:
            print(f"spott-controller: {type(self.sink).__name__}: {self.dropped} messages dropped "
                  f"(the writer fell behind), {self.failed} failed", file=sys.stderr)
        self.sink.close()
