"""The controller's side of ``--foxglove`` (docs/recording.md, "Live"): the bridge
(``foxglove_bridge.py``, spott-foxglove) started as its child and fed from a view
endpoint of its own, so that the controller only builds and sends each tick's
messages, and converts nothing.

The endpoint is an ipc socket in a folder that only this user can open: it offers
nobody else the view's steering, and it is gone with the run."""
from __future__ import annotations

import json
import queue
import shutil
import subprocess
import sys
import tempfile
import threading

from harmonic_mpi.errors import UserError

from .bind import live_bind
from .ui import UiSocket

START_S = 60.0              # the bridge's first line: its imports, on a loaded machine
END_S = 10.0                # its last line, once its stdin closes
PASSED = ("frame", "sonar_map")      # the map comes with the bridge's subscription
IPC_BASE = 64               # bytes of $TMPDIR kept for the bridge's ipc endpoint


class LiveLink:
    """A sink for the controller's messages: the bridge child at ``spec``.  UserError
    when it cannot start (the bridge's own one line: a port in use)."""

    def __init__(self, ctx, spec: str, planner: str | None, curve_keys=(None, None)):
        live_bind(spec)                      # a bad or non-loopback spec, before any process
        self.spec, self.url, self._summary, self._said_gone = spec, None, None, False
        # mode 0700; an ipc path has at most 107 bytes, so a long $TMPDIR gives way to /tmp
        base = tempfile.gettempdir()
        self.dir = tempfile.mkdtemp(prefix="spott-foxglove-", dir=base if len(base) <= IPC_BASE else "/tmp")
        try:
            self.ui = UiSocket(ctx, f"ipc://{self.dir}/view")
        except UserError as e:
            shutil.rmtree(self.dir, ignore_errors=True)
            raise UserError(f"--foxglove {spec}: the bridge's endpoint: {e}") from None
        except BaseException:
            shutil.rmtree(self.dir, ignore_errors=True)
            raise
        cmd = [sys.executable, "-m", "controller.foxglove_bridge", "--stdin",
               "--controller", self.ui.endpoint, "--bind", spec]
        if planner:
            cmd += ["--planner", planner]
        if curve_keys[0]:
            cmd += ["--curve-server-key", curve_keys[0], "--curve-client-key", curve_keys[1]]
        try:
            self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        except OSError:
            self.ui.close()
            shutil.rmtree(self.dir, ignore_errors=True)
            raise
        self._lines = queue.Queue()
        threading.Thread(target=self._read, name="foxglove-bridge", daemon=True).start()
        first = self._line(START_S)
        if first is None or not first.startswith("foxglove at "):
            self.close()
            why = first[len("error: "):] if first and first.startswith("error: ") else \
                f"the bridge did not start (exit {self.proc.returncode})"
            raise UserError(f"--foxglove {spec}: {why}")
        self.url = first[len("foxglove at "):]

    def _read(self) -> None:
        for line in self.proc.stdout:
            self._lines.put(line.strip())
        self._lines.put(None)

    def _line(self, timeout: float):
        try:
            return self._lines.get(timeout=timeout)
        except queue.Empty:
            return None

    def send(self, msg: dict) -> None:
        if msg.get("kind") in PASSED:
            self.ui.send(msg)

    def poll(self, snapshot) -> None:
        """Each tick: the bridge's subscription answered; a bridge gone is said once
        (the robot goes on without it)."""
        for peer, req in self.ui.poll(snapshot):
            self.ui.reply_error(peer, req, "unknown_type", "this endpoint does not steer")
        if not self._said_gone and self.proc.poll() is not None:
            self._said_gone = True
            print(f"spott-controller: --foxglove: the bridge exited {self.proc.returncode}; "
                  f"the run goes on without it", file=sys.stderr, flush=True)

    def summary(self) -> dict | None:
        """After ``close``: the bridge's account (messages sent per topic, failed) and
        the messages it lost by reading too slowly (``dropped``)."""
        return self._summary

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.stdin.close()      # the bridge's signal to end
            except OSError:
                pass
        last = None
        while (line := self._line(END_S)) is not None:
            last = line
        try:
            self.proc.wait(END_S)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.ui.close()
        shutil.rmtree(self.dir, ignore_errors=True)
        try:
            said = json.loads(last) if last else {}
        except ValueError:
            said = {}
        if self.url is not None:
            self._summary = {"url": self.url, "sent": said.get("sent", {}),
                             "dropped": self.ui.stats["dropped"], "failed": said.get("failed"),
                             "bridge_exit": self.proc.returncode}
