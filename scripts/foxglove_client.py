"""A client of the Foxglove WebSocket protocol, as Foxglove and Lichtblick speak it
(https://github.com/foxglove/ws-protocol), for ``--foxglove``'s test and benchmark: it
connects, reads the channels the server advertises, subscribes to some, and
decodes their messages (protobuf from the advertised FileDescriptorSet, or JSON).
tests/test_live.py and scripts/bench_live.py use it.  Every wait is bounded.

A subscription the server refuses as ``Unknown channel ID: N`` is made again, a
few times, 20 ms apart: foxglove-sdk (0.30.3) sends a channel's advertisement
before it records the channel for that client, so a client that answers at once
may ask before the server knows what it asks for (docs/recording.md, "Live")."""
from __future__ import annotations

import asyncio
import base64
import json
import re
import struct
import time
from types import SimpleNamespace

import aiohttp

SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
MESSAGE_DATA = 0x01
RESUBSCRIBE_TRIES, RESUBSCRIBE_S = 10, 0.02
UNKNOWN = re.compile(r"Unknown channel ID: (\d+)")


def _decoder(channel: dict):
    if channel["encoding"] == "json":
        return lambda data: json.loads(data)
    from mcap_protobuf.decoder import DecoderFactory
    schema = SimpleNamespace(id=channel["id"], name=channel["schemaName"], encoding="protobuf",
                             data=base64.b64decode(channel["schema"]))
    return DecoderFactory().decoder_for("protobuf", schema)


async def _watch(url: str, topics: set, want: dict, timeout: float) -> dict:
    """{"channels": {topic: advertised channel}, "messages": {topic: [(seconds after
    the subscription, decoded)]}, "subscribed_at": monotonic}; ``want``: {topic: count}
    to wait for."""
    out = {"channels": {}, "messages": {t: [] for t in topics}, "subscribed_at": None,
           "ended": "timeout",          # why the watch ended: a failed check says it
           "status": [], "resubscribed": 0}
    subs, decoders, tries = {}, {}, {}
    start = time.monotonic()
    end = start + timeout
    async with aiohttp.ClientSession() as session:
        async with session.ws_connect(url, protocols=SUBPROTOCOLS,
                                      timeout=aiohttp.ClientWSTimeout(ws_close=timeout)) as ws:
            while time.monotonic() < end:
                if out["subscribed_at"] is not None and all(
                        len(out["messages"][t]) >= n for t, n in want.items()):
                    out["ended"] = "want met"
                    break
                try:
                    msg = await ws.receive(timeout=max(0.01, end - time.monotonic()))
                except asyncio.TimeoutError:
                    break
                if msg.type == aiohttp.WSMsgType.TEXT:
                    body = json.loads(msg.data)
                    if body.get("op") == "status":
                        out["status"].append(body.get("message"))
                        await _resubscribe(ws, body, subs, out, tries)
                    if body.get("op") != "advertise":
                        continue
                    fresh = []
                    for ch in body["channels"]:
                        out["channels"][ch["topic"]] = ch
                        if ch["topic"] in topics and ch["topic"] not in subs.values():
                            sid = len(subs) + 1
                            subs[sid], decoders[sid] = ch["topic"], _decoder(ch)
                            fresh.append({"id": sid, "channelId": ch["id"]})
                    if fresh:
                        await ws.send_str(json.dumps({"op": "subscribe", "subscriptions": fresh}))
                        if out["subscribed_at"] is None:
                            out["subscribed_at"] = time.monotonic()
                elif msg.type == aiohttp.WSMsgType.BINARY:
                    data = msg.data
                    if data[0] != MESSAGE_DATA:
                        continue
                    sid, _log_time = struct.unpack_from("<IQ", data, 1)
                    if sid in subs:
                        t = time.monotonic() - out["subscribed_at"]
                        out["messages"][subs[sid]].append((t, decoders[sid](data[13:])))
                elif msg.type in (aiohttp.WSMsgType.CLOSE, aiohttp.WSMsgType.CLOSED,
                                  aiohttp.WSMsgType.ERROR):
                    out["ended"] = f"{msg.type.name} after {time.monotonic() - start:.1f} s: " \
                                   f"code {ws.close_code}, {msg.data!r} {msg.extra!r}"
                    break
    return out


async def _resubscribe(ws, status: dict, subs: dict, out: dict, tries: dict) -> None:
    """The subscription a status refused as an unknown channel, asked again (bounded)."""
    m = UNKNOWN.search(str(status.get("message", "")))
    if m is None:
        return
    channel_id = int(m.group(1))
    for sid, topic in subs.items():
        ch = out["channels"].get(topic)
        if ch is not None and ch["id"] == channel_id and tries.get(sid, 0) < RESUBSCRIBE_TRIES:
            tries[sid] = tries.get(sid, 0) + 1
            await asyncio.sleep(RESUBSCRIBE_S)
            again = {"op": "subscribe", "subscriptions": [{"id": sid, "channelId": channel_id}]}
            await ws.send_str(json.dumps(again))
            out["resubscribed"] += 1


def watch(url: str, topics, want: dict | None = None, timeout: float = 20.0) -> dict:
    return asyncio.run(_watch(url, set(topics), want or {t: 1 for t in topics}, timeout))
