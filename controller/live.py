"""``--foxglove [HOST:]PORT``: the run live in Foxglove (or Lichtblick), served by
foxglove-sdk's WebSocket server with the channels and schemas of the recording
(docs/recording.md, "Live").

``LiveServer`` is the recorder with a server where the file was: the same
conversions, into a context of its own whose sink is the server, made only for the
channels a viewer subscribes to.  A viewer that
connects late would miss what is sent once (the map) or only on change (the sonar
map, a converged field), so a new subscription has its topic's latest sent again,
stamped now: the SDK's thread lists each subscription's topic, and the writer's
thread resends that topic's latest (only it: a viewer of the poses gets no map).

The view's rules hold: loopback only.  The SDK's server checks no token, so a
remote viewer reaches it through a tunnel (``ssh -L 8765:127.0.0.1:8765 host``)."""
from __future__ import annotations

import time

import foxglove

from .bind import live_bind
from .record import Recorder

LATCHED = {"/map": "map", "/sonar_map": "sonar_map"}   # topic: the kind sent again to a new subscriber


class _Listener(foxglove.ServerListener):
    def __init__(self, live: "LiveServer"):
        self.live = live

    def on_subscribe(self, client, channel) -> None:     # the SDK's thread
        self.live.subscribed.append(channel.topic)       # list.append: atomic, read by the writer


class LiveServer(Recorder):
    """The controller's messages, live on a Foxglove WebSocket server at ``spec``."""

    def __init__(self, spec: str, flag: str = "--foxglove"):
        host, port = live_bind(spec, flag)
        ctx = foxglove.Context()
        self.subscribed, self._latched = [], {}
        try:
            self._server = foxglove.start_server(name="spott", host=host, port=port, context=ctx,
                                                 server_listener=_Listener(self))
        except Exception as e:          # the SDK's own error for a port in use
            raise OSError(f"cannot serve on {host}:{port}: {e}") from None
        self.url = f"ws://{host if ':' not in host else f'[{host}]'}:{self._server.port}"
        self.path = self.url
        self._writer = None
        self._start(ctx)
        # every channel but the levels' (their number comes with the fields) is made and
        # advertised before a viewer can know where to connect, so that a viewer has
        # them all in the advertisement at its connect.  (foxglove-sdk 0.30.3 sends an
        # advertisement before it records the channel for that client, so a client
        # that subscribes at once can be refused, "Unknown channel ID": runs BD and BG.
        # A client must ask again; scripts/foxglove_client.py does, and
        # docs/recording.md says it.)
        for topic, _ in self._fixed_makers():
            self._channel(topic)

    def send(self, msg: dict) -> None:
        if self.closed:
            return
        if msg.get("kind") in LATCHED.values():
            self._latched[msg["kind"]] = msg
        while self.subscribed:                       # each new subscription, its topic's latch
            topic = self.subscribed.pop(0)
            self._fields.clear()                     # the levels' fields go again at their next update
            latched = self._latched.get(LATCHED.get(topic))
            if latched is not None and latched is not msg:
                super().send({**latched, "unix": time.time()})
        super().send(msg)

    def _wants(self, topic: str) -> bool:
        """Only what a viewer subscribes to is converted: the channel is made (and so
        advertised) on first use, and the SDK's ``has_sinks`` is true while a client
        is subscribed to it."""
        return self._channel(topic).has_sinks()

    def wants_field(self, level: int, steering: bool) -> bool:
        """Is a level's field worth asking the planner for (``PlannerWatch``'s thread)?
        While a viewer subscribes to its channel, or to the descent path that the
        steering level's field gives; and until its channel is made, since only a
        made channel is advertised."""
        ch = self._channels.get(f"/field/level_{level}")
        if ch is None or ch.has_sinks():
            return True
        path = self._channels.get("/paths/descent")
        return steering and (path is None or path.has_sinks())

    def flush(self) -> None:
        """Nothing held: each message went to the viewers as it came."""

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self._server.stop()
