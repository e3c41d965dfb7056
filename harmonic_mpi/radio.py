"""Signed datagrams between the controller and the robot, in the manner of MAVLink 2 signing.

A datagram is the msgpack array ``[VERSION, kind, sender, seq, stamp, body, sig]`` with
``sig = HMAC-SHA256(key, packb([VERSION, kind, sender, seq, stamp, body]))[:16]``.
``Codec.unpack`` accepts a datagram only when it is canonical msgpack, signed with the
key, fresh (``stamp`` within ``max_age`` of the local clock) and not seen before from
that sender (a sliding window of sequence numbers). Everything else raises
``RadioError`` with one of ``REASONS`` and is counted in ``Codec.stats``.
It lives in the core because both ends speak it: the controller and sim_robot import
it from here, never from each other. See docs/radio.md.
"""
from __future__ import annotations

import hashlib
import hmac
import math
import os
import secrets
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import msgpack

from harmonic_mpi.errors import UserError

VERSION = 1
MAX_DATAGRAM = 1400            # bytes; larger datagrams are rejected before unpacking
SIG_BYTES = 16                 # truncated HMAC-SHA256
REASONS = ("oversized", "malformed", "unsigned", "bad-signature", "replayed", "stale", "version")
KEY_BYTES = 32
MIN_KEY_BYTES = 16             # shorter HMAC keys are guessable
MAX_KIND = 32                  # characters
MAX_SENDERS = 1024             # replay windows kept at once (least recently used evicted)
_U63 = 2 ** 63

# Nothing in a datagram of MAX_DATAGRAM bytes can be longer; ext types are never used.
_LIMITS = dict(max_str_len=MAX_DATAGRAM, max_bin_len=MAX_DATAGRAM, max_array_len=MAX_DATAGRAM,
               max_map_len=MAX_DATAGRAM // 2, max_ext_len=0)


class RadioError(Exception):
    """A datagram refused by the codec. ``reason`` is one of ``REASONS``."""

    def __init__(self, reason: str, message: str):
        if reason not in REASONS:
            raise ValueError(f"unknown radio error reason {reason!r}")
        super().__init__(message)
        self.reason = reason


class RadioKeyError(UserError, ValueError):
    """A missing or malformed radio key (file or environment variable)."""


@dataclass
class Packet:
    kind: str
    body: dict
    sender: int
    seq: int
    stamp: float


class _Window:
    """Sequence numbers accepted from one sender: the highest, and a bitmap below it."""
    __slots__ = ("top", "bits", "last")

    def __init__(self, seq: int, now: float):
        self.top, self.bits, self.last = seq, 1, now    # bit d: top - d was accepted


class Codec:
    """Packs and unpacks signed datagrams for one endpoint (``sender`` is its own id)."""

    def __init__(self, key: bytes, sender: int, max_age: float = 1.0, replay_window: int = 64,
                 clock=time.time):
        if not isinstance(key, (bytes, bytearray)) or len(key) < MIN_KEY_BYTES:
            raise ValueError(f"radio key must be at least {MIN_KEY_BYTES} bytes")
        if not _is_u63(sender):
            raise ValueError(f"sender {sender!r}: must be an integer in [0, 2**63)")
        if not (isinstance(max_age, (int, float)) and 0 < max_age < math.inf):
            raise ValueError(f"max_age {max_age!r}: must be a positive number of seconds")
        if not (isinstance(replay_window, int) and 1 <= replay_window <= 65536):
            raise ValueError(f"replay_window {replay_window!r}: must be an integer in [1, 65536]")
        self._key = bytes(key)
        self.sender = sender
        self.max_age = float(max_age)
        self.replay_window = replay_window
        self._mask = (1 << (replay_window + 1)) - 1    # offsets 0..replay_window are inside
        self._clock = clock
        self._seq = 0
        self._windows: OrderedDict[int, _Window] = OrderedDict()
        self.stats = {"accepted": 0, **{r: 0 for r in REASONS}}

    # -- sending --------------------------------------------------------------------------
    def pack(self, kind: str, body: dict) -> bytes:
        """Sign ``body`` as the next datagram. Raises RadioError if the peer would refuse it."""
        seq, stamp = self._seq + 1, float(self._clock())
        fields = [VERSION, kind, self.sender, seq, stamp, body]
        try:
            data = msgpack.packb(fields + [self._sign(fields)])
        except (TypeError, ValueError, OverflowError) as e:
            raise RadioError("malformed",
                             f"cannot pack {_short(kind)} body: {_one_line(e)}") from None
        if len(data) > MAX_DATAGRAM:
            raise RadioError("oversized", f"{_short(kind)} datagram is {len(data)} bytes, "
                                          f"over the {MAX_DATAGRAM}-byte limit")
        try:
            _parse(data)                 # the peer's format checks, so what we send it accepts
        except RadioError as e:
            raise RadioError(e.reason, f"cannot pack {_short(kind)}: {e}") from None
        self._seq = seq                  # a refused pack does not use up a sequence number
        return data

    # -- receiving ------------------------------------------------------------------------
    def unpack(self, data: bytes) -> Packet:
        """The packet in ``data``, or RadioError. Every outcome is counted in ``stats``."""
        try:
            packet = self._check(data)
        except RadioError as e:
            self.stats[e.reason] += 1
            raise
        self.stats["accepted"] += 1
        return packet

    def try_unpack(self, data: bytes) -> Packet | None:
        """As ``unpack``, but None for a refused datagram (still counted)."""
        try:
            return self.unpack(data)
        except RadioError:
            return None

    def _check(self, data) -> Packet:
        fields = _parse(data)
        sig = fields[6] if len(fields) == 7 else None
        if sig is None or sig == b"":
            raise RadioError("unsigned", "unsigned datagram")
        if not isinstance(sig, bytes):
            raise RadioError("malformed", "malformed datagram: signature is not binary")
        # Authenticate before any bookkeeping, so forged datagrams cannot move the window.
        if len(sig) != SIG_BYTES or not hmac.compare_digest(sig, self._sign(fields[:6])):
            raise RadioError("bad-signature", "bad signature (wrong key or altered datagram)")
        _, kind, sender, seq, stamp, body = fields[:6]
        now = self._clock()
        if abs(now - stamp) > self.max_age:
            raise RadioError("stale", f"stale datagram from sender {sender}: stamp is "
                                      f"{now - stamp:+.3f} s from now (limit {self.max_age:g} s)")
        if sender == self.sender:
            # Same key both ways: our own datagram bounced back must not pass as the peer's.
            raise RadioError("replayed", f"datagram claims this codec's own sender id {sender}")
        self._admit(sender, seq, now)
        return Packet(kind=kind, body=body, sender=sender, seq=seq, stamp=stamp)

    def _admit(self, sender: int, seq: int, now: float) -> None:
        w = self._windows.get(sender)
        # Every datagram in a window idle for 2*max_age is stale by now (its stamp is over
        # max_age old), so the window may go: a restarted sender (seq from 1) gets back in.
        if w is not None and now - w.last > 2 * self.max_age:
            del self._windows[sender]
            w = None
        if w is None:
            self._windows[sender] = _Window(seq, now)
            while len(self._windows) > MAX_SENDERS:
                self._windows.popitem(last=False)
            return
        if seq > w.top:
            shift = seq - w.top
            w.bits = ((w.bits << shift) | 1) & self._mask if shift <= self.replay_window else 1
            w.top = seq
        else:
            d = w.top - seq
            if d > self.replay_window:
                raise RadioError("replayed", f"sequence {seq} from sender {sender} is older than "
                                             f"the replay window ({w.top} - {self.replay_window})")
            if (w.bits >> d) & 1:
                raise RadioError("replayed",
                                 f"sequence {seq} from sender {sender} already accepted")
            w.bits |= 1 << d
        w.last = now
        self._windows.move_to_end(sender)

    def _sign(self, fields: list) -> bytes:
        return hmac.new(self._key, msgpack.packb(fields), hashlib.sha256).digest()[:SIG_BYTES]


def _parse(data) -> list:
    """The seven (or six, unsigned) fields of a well-formed datagram, or RadioError."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise RadioError("malformed", f"malformed datagram: {type(data).__name__}, not bytes")
    data = bytes(data)
    if len(data) > MAX_DATAGRAM:
        raise RadioError("oversized", f"datagram of {len(data)} bytes is over the "
                                      f"{MAX_DATAGRAM}-byte limit")
    try:
        fields = msgpack.unpackb(data, raw=False, strict_map_key=True, **_LIMITS)
    except Exception as e:   # msgpack raises many types (ValueError, FormatError, Unicode...)
        raise RadioError("malformed", f"malformed datagram: not msgpack "
                                      f"({type(e).__name__}: {_one_line(e)[:80]})") from None
    if not isinstance(fields, list) or len(fields) not in (6, 7):
        raise RadioError("malformed", "malformed datagram: not an array of 6 or 7 fields")
    version = fields[0]
    if not isinstance(version, int) or isinstance(version, bool):
        raise RadioError("malformed", "malformed datagram: version is not an integer")
    if version != VERSION:          # before the other fields: another version may differ there
        raise RadioError("version", f"datagram version {version}, this codec speaks {VERSION}")
    kind, sender, seq, stamp, body = fields[1:6]
    for ok, problem in (
            (_is_kind(kind), f"kind is not 1 to {MAX_KIND} printable ASCII characters"),
            (_is_u63(sender), "sender is not an integer in [0, 2**63)"),
            (_is_u63(seq), "seq is not an integer in [0, 2**63)"),
            (isinstance(stamp, float) and math.isfinite(stamp), "stamp is not a finite float"),
            (isinstance(body, dict) and all(isinstance(k, str) for k in body),
             "body is not a map with string keys")):
        if not ok:
            raise RadioError("malformed", f"malformed datagram: {problem}")
    try:
        canonical = msgpack.packb(fields) == data
    except Exception:                     # e.g. nesting too deep to re-pack
        canonical = False
    # One encoding per packet: no float32, padded ints, duplicate keys or trailing bytes,
    # so the signed bytes are the bytes that were sent.
    if not canonical:
        raise RadioError("malformed", "malformed datagram: not canonical msgpack")
    return fields


def _is_u63(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool) and 0 <= x < _U63


def _is_kind(x) -> bool:
    return isinstance(x, str) and 1 <= len(x) <= MAX_KIND and x.isascii() and x.isprintable()


def _short(kind) -> str:
    return ascii(kind)[:MAX_KIND + 2] if isinstance(kind, str) else type(kind).__name__


def _one_line(e: Exception) -> str:
    return " ".join(str(e).split())[:200]


def load_key(path=None, env: str = "SPOTT_RADIO_KEY") -> bytes:
    """The 32-byte key: 64 hex digits in the file ``path``, else in the variable ``env``."""
    if path is not None:
        try:
            text = Path(path).read_text(encoding="ascii")
        except (OSError, UnicodeDecodeError) as e:
            why = e.strerror if isinstance(e, OSError) and e.strerror else "not ASCII text"
            raise RadioKeyError(f"radio key file {path}: {why}") from None
        where = f"radio key file {path}"
    else:
        text = os.environ.get(env)
        if text is None:
            raise RadioKeyError(f"no radio key: give a key file or set {env} to 64 hex digits")
        where = f"${env}"
    text = text.strip()
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = None
    if key is None or len(key) != KEY_BYTES or len(text) != 2 * KEY_BYTES:
        raise RadioKeyError(f"{where}: must hold exactly {2 * KEY_BYTES} hex digits "
                            f"({KEY_BYTES} bytes), found {len(text)} characters")
    return key


def new_key() -> bytes:
    """A fresh random key (write it as ``key.hex()`` for ``load_key``)."""
    return secrets.token_bytes(KEY_BYTES)


def write_new_key(path) -> Path:
    """A fresh key in a new file that only its owner can read (never readable by
    others, not even for a moment); FileExistsError if ``path`` exists."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(new_key().hex() + "\n")
    return Path(path)
