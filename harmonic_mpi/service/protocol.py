"""The planner service's messages (docs/protocol.md): msgpack maps, version 1.

A request is ``{"v": 1, "type": str, "id": int, ...fields}``; its reply is
``{"v": 1, "type": <type>_ok or "error", "id": <the same id>, ...}``.  ``decode``
turns one payload frame into a checked request or raises ``ProtocolError``, and
nothing else, whatever the bytes (the fuzz tests hold it to that).
"""
from __future__ import annotations

import ipaddress
import math

import msgpack
import numpy as np

VERSION = 1
MAX_FRAME = 64 * 1024          # default --max-frame: the largest payload taken or sent
MAX_NAME = 64                  # characters of an intermediate goal's name
LOG_V_FLOOR = -3.0e38          # get_field: stands for log V = -inf (blocked, unreachable)

# Error reasons, the ``reason`` of an error reply and the keys of status.errors.
REASONS = {
    "bad_frame": "a multipart shape other than [identity, (empty,) payload]",
    "too_large": "a payload over --max-frame (checked before unpacking)",
    "not_msgpack": "the payload is not one msgpack value",
    "not_map": "the value is not a map",
    "bad_version": "v is not 1",
    "missing_field": "a required field is absent",
    "wrong_type": "a field has the wrong type",
    "unknown_type": "no such request type",
    "unknown_field": "a field this type does not take",
    "non_finite": "a number is NaN or infinite",
    "bad_value": "a value outside its range (an empty name, a list too long)",
    "outside_map": "a point outside the map",
    "blocked_cell": "a goal on a blocked cell",
    "no_field": "get_field before there is a field",
    "field_too_large": "the field does not fit --max-frame even downsampled",
    "internal": "a bug in the service; the request was not applied",
}


class ProtocolError(Exception):
    """A request that cannot be served: ``reason`` (a key of REASONS), a one-line
    message, and the request's id where it could be read."""

    def __init__(self, reason: str, message: str, id=None):
        super().__init__(message)
        self.reason, self.message, self.id = reason, message, id


# -- field checkers: each returns the normalised value or raises ProtocolError ------

def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def number(v, where):
    if not _is_number(v):
        raise ProtocolError("wrong_type", f"{where} must be a number, not {_kind(v)}")
    v = float(v)
    if not math.isfinite(v):
        raise ProtocolError("non_finite", f"{where} must be finite")
    return v


def name(v, where):
    if not isinstance(v, str):
        raise ProtocolError("wrong_type", f"{where} must be a string, not {_kind(v)}")
    if not 0 < len(v) <= MAX_NAME:
        raise ProtocolError("bad_value", f"{where} must have 1 to {MAX_NAME} characters")
    return v


def _tuples(n):
    """A list of n-number lists: points (n = 2) or rectangles (n = 4)."""
    def check(v, where):
        if not isinstance(v, list):
            raise ProtocolError("wrong_type", f"{where} must be a list, not {_kind(v)}")
        out = []
        for i, item in enumerate(v):
            if not isinstance(item, list) or len(item) != n:
                raise ProtocolError("wrong_type", f"{where}[{i}] must be a list of {n} numbers")
            out.append(tuple(number(c, f"{where}[{i}][{j}]") for j, c in enumerate(item)))
        return out
    return check


points, rects = _tuples(2), _tuples(4)


def index(v, where):
    """A non-negative integer (get_field's level); the service checks its range."""
    if not isinstance(v, int) or isinstance(v, bool):
        raise ProtocolError("wrong_type", f"{where} must be an integer, not {_kind(v)}")
    if v < 0:
        raise ProtocolError("bad_value", f"{where} must be 0 or more")
    return v

# type -> {field: (checker, required)}.  add/remove_obstacles need cells or rects.
_OBSTACLES = {"cells": (points, False), "rects": (rects, False)}
SCHEMA = {
    "set_goal": {"x": (number, True), "y": (number, True)},
    "unset_goal": {},
    "set_intermediate": {"name": (name, True), "x": (number, True), "y": (number, True)},
    "unset_intermediate": {"name": (name, True)},
    "add_obstacles": _OBSTACLES,
    "remove_obstacles": _OBSTACLES,
    "set_robot": {"x": (number, True), "y": (number, True), "theta": (number, True)},
    "get_command": {},
    "get_field": {"level": (index, False)},
    "status": {},
    "shutdown": {},
}
ENVELOPE = ("v", "type", "id")


def _kind(v) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            bytes: "bytes", list: "a list", dict: "a map", type(None): "nil"}.get(type(v), type(v).__name__)


# -- decoding -----------------------------------------------------------------------

class _KeyNotString(ValueError):
    pass


def _str_keys(pairs):
    """A map's pairs as a dict; a key that is not a string (msgpack takes bin keys
    too) is refused, at any depth."""
    for key, _ in pairs:
        if not isinstance(key, str):
            raise _KeyNotString(f"a map key is {_kind(key)}, not a string")
    return dict(pairs)


def unpack(payload: bytes, max_frame: int = MAX_FRAME):
    """One msgpack value from ``payload``, the size checked before unpacking and
    every length bounded by it (msgpack would otherwise trust the length prefixes)."""
    if len(payload) > max_frame:
        raise ProtocolError("too_large", f"payload of {len(payload)} bytes exceeds the "
                                         f"{max_frame}-byte limit")
    try:   # msgpack raises ValueError, FormatError, StackError, ExtraData, UnicodeDecodeError...
        return msgpack.unpackb(payload, raw=False, strict_map_key=True, use_list=True,
                               object_pairs_hook=_str_keys,
                               max_str_len=max_frame, max_bin_len=max_frame, max_array_len=max_frame,
                               max_map_len=max_frame, max_ext_len=max_frame)
    except _KeyNotString as e:
        raise ProtocolError("not_msgpack", f"not a request's msgpack: {e}") from None
    except Exception as e:
        raise ProtocolError("not_msgpack", f"not one msgpack value: {type(e).__name__}") from None


def decode(payload: bytes, max_frame: int = MAX_FRAME) -> dict:
    """The checked request in ``payload``: {"type", "id", fields...}, numbers as float."""
    return validate(unpack(payload, max_frame))


def validate(msg) -> dict:
    if not isinstance(msg, dict):
        raise ProtocolError("not_map", f"a request must be a map, not {_kind(msg)}")
    rid = msg.get("id")
    rid = rid if isinstance(rid, int) and not isinstance(rid, bool) else None
    try:
        return _validate(msg, rid)
    except ProtocolError as e:
        e.id = rid
        raise


def _validate(msg, rid):
    if "v" not in msg:
        raise ProtocolError("missing_field", "missing field 'v' (the protocol version, 1)")
    if type(msg["v"]) is not int or msg["v"] != VERSION:
        raise ProtocolError("bad_version", f"protocol version {msg['v']!r} is not supported: "
                                           f"this service speaks {VERSION}")
    for key in ("id", "type"):
        if key not in msg:
            raise ProtocolError("missing_field", f"missing field {key!r}")
    if rid is None:
        raise ProtocolError("wrong_type", f"id must be an integer, not {_kind(msg['id'])}")
    kind = msg["type"]
    if not isinstance(kind, str):
        raise ProtocolError("wrong_type", f"type must be a string, not {_kind(kind)}")
    if kind not in SCHEMA:
        raise ProtocolError("unknown_type", f"unknown request type {kind[:40]!r}: expected one of "
                                            f"{', '.join(SCHEMA)}")
    fields = SCHEMA[kind]
    extra = [k for k in msg if k not in fields and k not in ENVELOPE]
    if extra:
        raise ProtocolError("unknown_field", f"{kind} takes no field {str(extra[0])[:40]!r}")
    out = {"type": kind, "id": rid}
    for key, (check, required) in fields.items():
        if key in msg:
            out[key] = check(msg[key], key)
        elif required:
            raise ProtocolError("missing_field", f"{kind} needs field {key!r}")
    if fields is _OBSTACLES and not ("cells" in out or "rects" in out):
        raise ProtocolError("missing_field", f"{kind} needs 'cells' or 'rects'")
    return out


# -- encoding -----------------------------------------------------------------------

def encode(obj) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def request(kind: str, id: int, **fields) -> dict:
    return {"v": VERSION, "type": kind, "id": id, **fields}


def ok(req: dict, **fields) -> dict:
    return {"v": VERSION, "type": f"{req['type']}_ok", "id": req["id"], **fields}


def error(err: ProtocolError) -> dict:
    return {"v": VERSION, "type": "error", "id": err.id, "reason": err.reason,
            "error": err.message.splitlines()[0] if err.message else err.reason}


# -- the field ------------------------------------------------------------------------

FIELD_OVERHEAD = 512           # bytes of a get_field reply beyond its two arrays (generous)


def downsample(log_v: np.ndarray, blocked: np.ndarray, factor: int):
    """Blocks of factor x factor cells: the highest log V (the best way through the
    block) and blocked only where every cell is."""
    if factor == 1:
        return log_v, blocked
    h, w = log_v.shape
    hs, ws = -(-h // factor), -(-w // factor)
    lv = np.full((hs * factor, ws * factor), -np.inf)
    lv[:h, :w] = log_v
    bl = np.ones((hs * factor, ws * factor), dtype=bool)
    bl[:h, :w] = blocked
    return (lv.reshape(hs, factor, ws, factor).max(axis=(1, 3)),
            bl.reshape(hs, factor, ws, factor).all(axis=(1, 3)))


def field_factor(shape, max_frame: int) -> int:
    """The least downsampling factor whose get_field reply fits ``max_frame``: 4 bytes
    of log V and one bit of blocked per cell; 0 when none does."""
    h, w = shape
    for f in range(1, max(h, w) + 1):
        n = -(-h // f) * -(-w // f)
        if 4 * n + -(-n // 8) + FIELD_OVERHEAD <= max_frame:
            return f
    return 0


def pack_bits(a: np.ndarray) -> bytes:
    """A boolean array as row-major bits, the first cell in the top bit of the first byte."""
    return np.packbits(np.asarray(a, dtype=bool), axis=None).tobytes()


def unpack_bits(data: bytes, shape) -> np.ndarray:
    """``pack_bits``'s bytes back as an H x W boolean array."""
    h, w = shape
    return np.unpackbits(np.frombuffer(data, dtype=np.uint8), count=h * w).reshape(h, w).astype(bool)


def pack_field(log_v: np.ndarray, blocked: np.ndarray) -> dict:
    """log V as little-endian float32 (-inf as LOG_V_FLOOR), blocked as row-major bits,
    the first cell in the top bit of the first byte."""
    lv = np.where(np.isfinite(log_v), log_v, LOG_V_FLOOR).astype("<f4")
    return {"shape": list(log_v.shape), "log_v": lv.tobytes(),
            "blocked": pack_bits(blocked)}


def unpack_field(reply: dict):
    """(log V with -inf, blocked) from a get_field reply, both H x W arrays."""
    h, w = reply["shape"]
    log_v = np.frombuffer(reply["log_v"], dtype="<f4").reshape(h, w).astype(float)
    log_v[log_v <= LOG_V_FLOOR] = -np.inf
    return log_v, unpack_bits(reply["blocked"], (h, w))


# -- endpoints ------------------------------------------------------------------------

def is_local_endpoint(endpoint: str) -> bool:
    """Whether ``endpoint`` is reachable only from this host: ipc, inproc, or tcp on
    a loopback address (127.0.0.0/8, ::1, localhost).  Anything else ("*", 0.0.0.0,
    an interface name, another address) needs CURVE."""
    scheme, _, rest = endpoint.partition("://")
    if scheme in ("ipc", "inproc"):
        return True
    if scheme != "tcp" or ":" not in rest:
        return False
    return is_loopback(rest.rsplit(":", 1)[0].strip("[]"))


def is_loopback(host: str) -> bool:
    """Whether ``host`` (a name or an address, without brackets) is this host's
    loopback: localhost, 127.0.0.0/8 or ::1."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
