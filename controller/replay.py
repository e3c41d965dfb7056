"""``spott-replay``: a recording of ``spott-controller --record`` as an animation
(docs/recording.md).

The MCAP file is read whole (the ``mcap`` reader; protobuf channels decoded with
``mcap_protobuf``, JSON ones with ``json``), then drawn with matplotlib at ``--fps``
frames per second of run time: the field of the steering level (log V), the map,
the sonar map's occupied cells, the trajectory so far, the descent path, the goal,
the robot's disc and heading, and the rule fired in the title.
"""
from __future__ import annotations

import bisect
import json
import math
import os
import shutil
import sys
from dataclasses import dataclass, field

import numpy as np

from harmonic_mpi.errors import ArgumentParser as _Parser
from harmonic_mpi.errors import UserError

PROG = "spott-replay"
MAGIC = b"\x89MCAP0\r\n"
DTYPES = {1: "u1", 2: "i1", 3: "<u2", 4: "<i2", 5: "<u4", 6: "<i4", 7: "<f4", 8: "<f8"}
FLOOR = -1e38                   # log V at or below this is -inf (the recorder writes -3e38)
SHOWN_LOGODDS = 4.0             # the sonar map's red is opaque at this log-odds
DEFAULT_RADIUS = 0.23
DPI, WIDTH_PX = 80, 640         # a small GIF


def _positive(text):
    try:
        v = float(text)
    except ValueError:
        raise UserError(f"expected a positive number, got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise UserError(f"expected a positive number, got {text!r}")
    return v


def build_parser():
    p = _Parser(prog=PROG, description=__doc__.splitlines()[0].strip("` "))
    p.add_argument("mcap", metavar="RUN.mcap", help="a recording of spott-controller --record")
    p.add_argument("--gif", metavar="FILE", help="write the animation as a GIF (Pillow)")
    p.add_argument("--mp4", metavar="FILE", help="write the animation as MP4 (needs ffmpeg)")
    p.add_argument("--fps", type=_positive, default=5.0, metavar="N",
                   help="animation frames per second of run time (default 5)")
    p.add_argument("--speed", type=_positive, default=1.0, metavar="X",
                   help="playback speed: 2 plays the run in half its time (default 1)")
    return p


# -- reading ------------------------------------------------------------------------------

@dataclass
class Series:
    """Values at log times (ns), in time order; ``at(t)`` is the last one at or before t."""
    times: list = field(default_factory=list)
    values: list = field(default_factory=list)

    def add(self, t, v):
        self.times.append(t)
        self.values.append(v)

    def at(self, t, default=None):
        i = bisect.bisect_right(self.times, t)
        return self.values[i - 1] if i else default


@dataclass
class Recording:
    map: tuple | None = None            # (array, rows bottom-up; extent)
    poses: Series = field(default_factory=Series)
    rules: Series = field(default_factory=Series)
    sonar_maps: Series = field(default_factory=Series)
    descent: Series = field(default_factory=Series)
    fields: dict = field(default_factory=dict)      # level -> Series of (array, extent)
    warnings: list = field(default_factory=list)
    skipped: int = 0                    # messages that did not decode


def _grid_array(g):
    """A decoded foxglove.Grid as (array with rows bottom-up, extent for imshow with
    origin="lower")."""
    f = g.fields[0]
    dtype = np.dtype(DTYPES.get(f.type, "u1"))
    cols = g.column_count
    rows = len(g.data) // g.row_stride if g.row_stride else 0
    a = np.ndarray((rows, cols), dtype=dtype, buffer=g.data, offset=f.offset,
                   strides=(g.row_stride, g.cell_stride)).copy()
    x0, y0 = g.pose.position.x, g.pose.position.y
    return a, (x0, x0 + cols * g.cell_size.x, y0, y0 + rows * g.cell_size.y)


def _yaw(q) -> float:
    return 2.0 * math.atan2(q.z, q.w)


def _take(rec: Recording, topic: str, t: int, m):
    if topic == "/robot/pose":
        p = m.pose
        rec.poses.add(t, (p.position.x, p.position.y, _yaw(p.orientation)))
    elif topic == "/controller/rule":
        rec.rules.add(t, m)
    elif topic == "/map":
        rec.map = _grid_array(m)
    elif topic == "/sonar_map":
        rec.sonar_maps.add(t, _grid_array(m))
    elif topic.startswith("/field/level_"):
        rec.fields.setdefault(int(topic.rsplit("_", 1)[1]), Series()).add(t, _grid_array(m))
    elif topic == "/paths/descent":
        rec.descent.add(t, [(p.position.x, p.position.y) for p in m.poses])


WANTED = ("/robot/pose", "/controller/rule", "/map", "/sonar_map", "/paths/descent")


def _wanted(topic: str) -> bool:
    return topic in WANTED or topic.startswith("/field/level_")


def read_recording(path: str) -> Recording:
    from mcap.reader import NonSeekingReader
    try:
        f = open(path, "rb")
    except OSError as e:
        raise UserError(f"cannot read {path}: {e.strerror}") from None
    with f:
        if f.read(len(MAGIC)) != MAGIC:
            raise UserError(f"{path} is not an MCAP file")
        f.seek(0)
        rec, items = Recording(), []
        decode = _decoder()
        try:
            # linear: a recording cut short (the controller killed) has no summary
            for schema, channel, message in NonSeekingReader(f).iter_messages(log_time_order=False):
                if _wanted(channel.topic):
                    items.append((message.log_time, channel, schema, message.data))
        except Exception as e:      # the reader's errors (McapError, zstd, struct...): bad input
            if not items:
                raise UserError(f"{path}: not a readable MCAP recording ({_reason(e)})") from None
            rec.warnings.append(f"{path} ends early ({_reason(e)}): "
                                f"replaying the {len(items)} messages before")
    items.sort(key=lambda it: it[0])            # log time order (the file's may differ a little)
    for t, channel, schema, data in items:
        try:
            _take(rec, channel.topic, t, decode(schema, channel, data))
        except Exception:                       # protobuf's DecodeError, JSON's, a Grid of
            rec.skipped += 1                    # another shape: that message is not drawn
    if rec.skipped:
        rec.warnings.append(f"{path}: {rec.skipped} messages did not decode and are left out")
    if not rec.poses.times:
        raise UserError(f"{path} has no /robot/pose messages: not a spott-controller --record recording")
    return rec


def _decoder():
    """decode(schema, channel, data): JSON with json, the rest with mcap_protobuf (one
    decoder per channel, built from its schema)."""
    from mcap_protobuf.decoder import DecoderFactory
    factory, decoders = DecoderFactory(), {}

    def decode(schema, channel, data):
        if channel.message_encoding == "json":
            return json.loads(data)
        dec = decoders.get(channel.id)
        if dec is None:
            dec = decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
            if dec is None:
                raise ValueError(f"{channel.topic}: no decoder for {channel.message_encoding}")
        return dec(data)
    return decode


def _reason(e: Exception) -> str:
    return " ".join(str(e).split()) or type(e).__name__


# -- drawing ------------------------------------------------------------------------------

def _field_norm(rec: Recording):
    """One colour range for the whole run (no flicker): from a low percentile of the
    finite log V to 0 (the goal)."""
    lows = [np.percentile(a[a > FLOOR], 2) for s in rec.fields.values()
            for a, _ in s.values if np.any(a > FLOOR)]
    return (min(lows) if lows else -10.0), 0.0


def _blocked_rgba(a):
    out = np.zeros(a.shape + (4,))
    out[a > 0, 3] = 1.0                             # black, opaque where blocked
    return out


def _sonar_rgba(a):
    out = np.zeros(a.shape + (4,))
    out[..., 0] = 1.0
    out[..., 3] = np.clip(a / SHOWN_LOGODDS, 0.0, 1.0) * 0.9    # red where occupied evidence
    return out


class Animation:
    """The figure and its artists; ``draw(t)`` updates them to log time ``t`` (ns)."""

    def __init__(self, rec: Recording):
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib.patches import Circle
        self.rec, self.plt = rec, plt
        self.t0 = rec.poses.times[0]
        self.xy = np.asarray([p[:2] for p in rec.poses.values])      # the trajectory is a prefix
        self.extent = rec.map[1] if rec.map else self._pose_extent()
        x0, x1, y0, y1 = self.extent
        # 640 px wide, an even height: what libx264's yuv420p needs
        height = 2 * round((WIDTH_PX * (y1 - y0) / max(x1 - x0, 1e-6) * 0.85 + 1.2 * DPI) / 2)
        self.fig, self.ax = plt.subplots(figsize=(WIDTH_PX / DPI, height / DPI), dpi=DPI)
        ax = self.ax
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        vmin, vmax = _field_norm(rec)
        self.field_img = ax.imshow(np.full((1, 1), np.nan), extent=self.extent, origin="lower",
                                   cmap="viridis", vmin=vmin, vmax=vmax, interpolation="nearest",
                                   alpha=0.85, zorder=0)
        self.fig.colorbar(self.field_img, ax=ax, fraction=0.03, pad=0.01, label="log V")
        if rec.map:
            ax.imshow(_blocked_rgba(rec.map[0]), extent=rec.map[1], origin="lower",
                      interpolation="nearest", zorder=1)
        self.sonar_img = ax.imshow(np.zeros((1, 1, 4)), extent=self.extent, origin="lower",
                                   interpolation="nearest", zorder=2)
        self.traj, = ax.plot([], [], "-", color="orange", lw=1.5, zorder=3, label="trajectory")
        self.path, = ax.plot([], [], "--", color="magenta", lw=1.2, zorder=3, label="descent")
        self.goal, = ax.plot([], [], "r*", ms=12, zorder=4, label="goal")
        self.disc = Circle((0, 0), DEFAULT_RADIUS, fc="none", ec="red", lw=1.5, zorder=5)
        ax.add_patch(self.disc)
        self.heading, = ax.plot([], [], "-", color="red", lw=1.5, zorder=5)
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=3, fontsize=7, frameon=False)
        self.title = ax.set_title(" ")
        self._shown = {}                # artist -> the object last drawn (skip redrawing it)
        self.fig.tight_layout()         # once, not a layout engine: frames only change data

    def _pose_extent(self):
        xy = np.asarray([p[:2] for p in self.rec.poses.values])   # no map: 1 m around the run
        lo, hi = xy.min(axis=0) - 1.0, xy.max(axis=0) + 1.0
        return lo[0], hi[0], lo[1], hi[1]

    def _image(self, artist, grid, convert):
        if grid is None or self._shown.get(artist) is grid:
            return
        self._shown[artist] = grid
        artist.set_data(convert(grid[0]))
        artist.set_extent(grid[1])

    def draw(self, t: int):
        rec = self.rec
        rule = rec.rules.at(t, {}) or {}
        level = (rule.get("command") or {}).get("level")
        series = rec.fields.get(level) if level in rec.fields else _finest(rec.fields)
        self._image(self.field_img, series.at(t) if series else None,
                    lambda a: np.where(a > FLOOR, a, np.nan))
        self._image(self.sonar_img, rec.sonar_maps.at(t), _sonar_rgba)
        i = bisect.bisect_right(rec.poses.times, t)
        self.traj.set_data(self.xy[:max(i, 1), 0], self.xy[:max(i, 1), 1])
        x, y, th = rec.poses.values[max(i, 1) - 1]
        r = float(rule.get("radius") or DEFAULT_RADIUS)
        self.disc.center, self.disc.radius = (x, y), r
        self.heading.set_data([x, x + r * math.cos(th)], [y, y + r * math.sin(th)])
        pts = rec.descent.at(t) or []
        self.path.set_data([p[0] for p in pts], [p[1] for p in pts])
        goal = rule.get("goal")
        self.goal.set_data([goal[0]] if goal else [], [goal[1]] if goal else [])
        lvl = "" if level is None else f", level {level}"
        self.title.set_text(f"t = {(t - self.t0) / 1e9:5.1f} s   rule: {rule.get('rule', '-')}"
                            f" ({rule.get('action', '-')}){lvl}")

    def times(self, fps: float) -> list:
        t1 = self.rec.poses.times[-1]
        step = 1e9 / fps
        n = int((t1 - self.t0) // step) + 1
        return [int(self.t0 + k * step) for k in range(n)]

    def save(self, path: str, writer, fps: float) -> int:
        """Each frame drawn once and handed to ``writer`` (a matplotlib MovieWriter);
        FuncAnimation would draw each twice."""
        frames = self.times(fps)
        with writer.saving(self.fig, path, dpi=DPI):
            for t in frames:
                self.draw(t)
                writer.grab_frame()
        return len(frames)

    def close(self):
        self.plt.close(self.fig)


def _finest(fields: dict):
    return fields[min(fields)] if fields else None


# -- the command --------------------------------------------------------------------------

def _check_output(path: str, option: str):
    d = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(path):
        raise UserError(f"{option} {path}: is a directory")
    if not os.path.isdir(d):
        raise UserError(f"{option} {path}: no such directory {d}")
    if not os.access(d, os.W_OK) or (os.path.exists(path) and not os.access(path, os.W_OK)):
        raise UserError(f"{option} {path}: not writable")


def _outputs(args) -> list:
    """(option, path, writer factory) for each output asked for, checked before the
    (slow) drawing starts."""
    if not args.gif and not args.mp4:
        raise UserError("nothing to write: give --gif FILE and/or --mp4 FILE")
    out = []
    fps = args.fps * args.speed
    if args.gif:
        _check_output(args.gif, "--gif")
        out.append(("--gif", args.gif, lambda: _writer("pillow", fps)))
    if args.mp4:
        if shutil.which("ffmpeg") is None:
            raise UserError("--mp4 needs ffmpeg, which is not on PATH (--gif needs nothing)")
        _check_output(args.mp4, "--mp4")
        out.append(("--mp4", args.mp4, lambda: _writer("ffmpeg", fps)))
    return out


def _writer(kind: str, fps: float):
    from matplotlib import animation
    if kind == "pillow":
        return animation.PillowWriter(fps=fps)
    return animation.FFMpegWriter(fps=fps, codec="libx264", extra_args=["-pix_fmt", "yuv420p"])


def run(args) -> int:
    outputs = _outputs(args)
    rec = read_recording(args.mcap)
    for w in rec.warnings:
        print(f"{PROG}: warning: {w}", file=sys.stderr)
    anim = Animation(rec)
    try:
        for option, path, writer in outputs:
            try:
                n = anim.save(path, writer(), args.fps)
            except OSError as e:
                raise UserError(f"{option} {path}: {e.strerror or _reason(e)}") from None
            except Exception as e:      # ffmpeg or Pillow failing: the writer says why
                raise UserError(f"{option} {path}: cannot write ({_reason(e)})") from None
            print(f"{PROG}: wrote {path} ({n} frames)", file=sys.stderr)
    finally:
        anim.close()
    return 0


def main(argv=None) -> int:
    try:
        return run(build_parser().parse_args(argv))
    except (UserError, OSError) as e:
        msg = " ".join(str(e).split())
        print(f"{PROG}: error: {msg}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
