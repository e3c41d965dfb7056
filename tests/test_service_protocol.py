"""The planner service's protocol: decoding and validation of every request type, the
reason of every kind of bad message, fuzzing of the decoder, the field's packing and
the client's retry.  ``Service.handle``'s answers on a small map are in
test_service_handle.py."""
import threading

import msgpack
import numpy as np
import pytest
import zmq
from hypothesis import given, settings, strategies as st

from conftest import asked

from harmonic_mpi.service import protocol as P
from harmonic_mpi.service.client import PlannerClient, PlannerError, PlannerTimeout


def msg(kind, id=7, **fields):
    return P.encode(P.request(kind, id, **fields))


VALID = {
    "set_goal": {"x": 1.0, "y": 2},
    "unset_goal": {},
    "set_intermediate": {"name": "door", "x": 1.5, "y": 2.5},
    "unset_intermediate": {"name": "door"},
    "add_obstacles": {"cells": [[1, 2], [3.5, 4]], "rects": [[0, 0, 1, 1]]},
    "remove_obstacles": {"rects": [[0, 0, 1, 1]]},
    "set_robot": {"x": 1, "y": 2, "theta": -0.5},
    "get_command": {}, "get_field": {}, "status": {}, "shutdown": {},
}


def test_every_request_type_is_in_the_schema_and_decodes():
    assert set(VALID) == set(P.SCHEMA)
    for kind, fields in VALID.items():
        req = P.decode(msg(kind, 41, **fields))
        assert req["type"] == kind and req["id"] == 41
        for key, value in fields.items():
            if isinstance(value, list):
                assert req[key] == [tuple(float(c) for c in item) for item in value]
            else:
                assert req[key] == value and type(req[key]) is type(value if key == "name" else 1.0)
        reply = msgpack.unpackb(P.encode(P.ok(req, extra=1)))
        assert reply == {"v": 1, "type": f"{kind}_ok", "id": 41, "extra": 1}


BAD = [
    (b"", "not_msgpack"),
    (b"\xc1", "not_msgpack"),                                  # a never-used byte
    (P.encode({"v": 1}) + b"\x00", "not_msgpack"),            # trailing data
    (b"\xa3\xff\xfe\xfd", "not_msgpack"),                      # a str that is not UTF-8
    (P.encode({1: 2}), "not_msgpack"),                          # a non-string key
    (P.encode({b"v": 1, "type": "status", "id": 1}), "not_msgpack"),    # a bin key
    (msg("add_obstacles", cells={b"x": 1}), "not_msgpack"),       # a bin key, nested
    (P.encode([1, 2]), "not_map"),
    (P.encode("set_goal"), "not_map"),
    (P.encode({"type": "status", "id": 1}), "missing_field"),
    (P.encode({"v": 2, "type": "status", "id": 1}), "bad_version"),
    (P.encode({"v": True, "type": "status", "id": 1}), "bad_version"),
    (P.encode({"v": "1", "type": "status", "id": 1}), "bad_version"),
    (P.encode({"v": 1, "type": "status"}), "missing_field"),
    (P.encode({"v": 1, "id": 1}), "missing_field"),
    (P.encode({"v": 1, "type": "status", "id": "1"}), "wrong_type"),
    (P.encode({"v": 1, "type": "status", "id": 1.0}), "wrong_type"),
    (P.encode({"v": 1, "type": 3, "id": 1}), "wrong_type"),
    (msg("teleport"), "unknown_type"),
    (msg("status", verbose=True), "unknown_field"),
    (msg("set_goal", x=1.0), "missing_field"),
    (msg("set_goal", x="1", y=2), "wrong_type"),
    (msg("set_goal", x=True, y=2), "wrong_type"),
    (msg("set_goal", x=float("nan"), y=2), "non_finite"),
    (msg("set_robot", x=1, y=2, theta=float("inf")), "non_finite"),
    (msg("set_intermediate", name="", x=1, y=2), "bad_value"),
    (msg("set_intermediate", name="n" * 65, x=1, y=2), "bad_value"),
    (msg("unset_intermediate", name=5), "wrong_type"),
    (msg("add_obstacles"), "missing_field"),
    (msg("add_obstacles", cells=[[1, 2, 3]]), "wrong_type"),
    (msg("add_obstacles", cells=[1, 2]), "wrong_type"),
    (msg("add_obstacles", cells={"x": 1}), "wrong_type"),
    (msg("remove_obstacles", rects=[[0, 0, 1, float("-inf")]]), "non_finite"),
    (b"\x00" * (P.MAX_FRAME + 1), "too_large"),
]


@pytest.mark.parametrize("payload, reason", BAD)
def test_each_bad_message_has_its_reason(payload, reason):
    with pytest.raises(P.ProtocolError) as e:
        P.decode(payload)
    assert e.value.reason == reason and e.value.reason in P.REASONS
    reply = P.error(e.value)
    assert reply["type"] == "error" and "\n" not in reply["error"] and reply["error"]


def test_the_id_is_echoed_when_it_can_be_read():
    with pytest.raises(P.ProtocolError) as e:
        P.decode(msg("set_goal", id=99, x="far", y=0))
    assert e.value.id == 99 and P.error(e.value)["id"] == 99
    with pytest.raises(P.ProtocolError) as e:
        P.decode(P.encode([1]))
    assert e.value.id is None


@pytest.mark.parametrize("rid", [0, -2 ** 63, 2 ** 64 - 1])
def test_any_msgpack_integer_is_an_id_and_is_echoed(rid):
    assert P.decode(msg("status", id=rid))["id"] == rid
    with pytest.raises(P.ProtocolError) as e:
        P.decode(msg("set_goal", id=rid, x="far", y=0))
    assert msgpack.unpackb(P.encode(P.error(e.value)))["id"] == rid


def test_size_is_checked_before_unpacking():
    big = P.encode({"v": 1, "type": "status", "id": 1, "pad": "x" * 2000})
    with pytest.raises(P.ProtocolError, match="exceeds") as e:
        P.decode(big, max_frame=1024)
    assert e.value.reason == "too_large"
    # a length prefix that promises more than the frame holds is refused, not trusted
    with pytest.raises(P.ProtocolError) as e:
        P.decode(b"\xdd\xff\xff\xff\xff", max_frame=1024)          # array of 2^32-1
    assert e.value.reason == "not_msgpack"


@pytest.mark.parametrize("endpoint, local", [
    ("tcp://127.0.0.1:5555", True), ("tcp://127.0.0.2:5555", True), ("tcp://localhost:1", True),
    ("tcp://[::1]:5555", True), ("ipc:///tmp/planner", True), ("inproc://planner", True),
    ("tcp://0.0.0.0:5555", False), ("tcp://*:5555", False), ("tcp://10.0.0.5:5555", False),
    ("tcp://eth0:5555", False), ("tcp://[::]:5555", False), ("udp://127.0.0.1:5555", False),
    ("garbage", False),
])
def test_which_endpoints_need_curve(endpoint, local):
    assert P.is_local_endpoint(endpoint) is local


# -- fuzzing ------------------------------------------------------------------------

values = st.recursive(
    st.none() | st.booleans() | st.integers(-2 ** 63, 2 ** 64 - 1) | st.floats()
    | st.text(max_size=20) | st.binary(max_size=20),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner, max_size=5),
    max_leaves=20)
requests = st.fixed_dictionaries(
    {"v": st.just(1) | values, "type": st.sampled_from(sorted(P.SCHEMA)) | values, "id": values},
    optional={k: values for k in ("x", "y", "theta", "name", "cells", "rects", "extra")})


def _decode_or_protocol_error(payload):
    try:
        P.decode(payload, max_frame=4096)
    except P.ProtocolError as e:
        assert e.reason in P.REASONS and e.message


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_fuzz_arbitrary_bytes(payload):
    _decode_or_protocol_error(payload)


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(values)
def test_fuzz_arbitrary_msgpack_values(value):
    _decode_or_protocol_error(msgpack.packb(value, use_bin_type=True))


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(requests)
def test_fuzz_request_shaped_maps(value):
    _decode_or_protocol_error(msgpack.packb(value, use_bin_type=True))


# -- the field's packing ------------------------------------------------------------

def test_field_packing_round_trip():
    rng = np.random.default_rng(1)
    log_v = -rng.random((7, 13)) * 50
    blocked = rng.random((7, 13)) < 0.3
    log_v[blocked] = -np.inf
    back, bits = P.unpack_field(P.pack_field(log_v, blocked))
    assert (bits == blocked).all()
    assert np.allclose(back[~blocked], log_v[~blocked], rtol=1e-6) and np.isneginf(back[blocked]).all()
    lv, bl = P.downsample(log_v, blocked, 4)
    assert lv.shape == bl.shape == (2, 4)
    assert lv[0, 0] == log_v[:4, :4].max() and bl[1, 3] == blocked[4:, 12:].all()


# -- the client's Lazy Pirate retry ---------------------------------------------------

def test_client_retries_then_gives_up():
    ctx = zmq.Context.instance()
    router = ctx.socket(zmq.ROUTER)
    router.linger = 0
    router.bind("tcp://127.0.0.1:0")
    endpoint = router.getsockopt_string(zmq.LAST_ENDPOINT)
    seen = []

    def serve():              # drops the first try, answers the second with an error
        for _ in range(50):
            if not router.poll(100):
                continue
            ident, payload = router.recv_multipart()
            req = msgpack.unpackb(payload)
            seen.append(req["id"])
            if len(seen) == 2:
                router.send_multipart([ident, P.encode(P.error(P.ProtocolError("outside_map", "far",
                                                                              req["id"])))])
                return

    t = threading.Thread(target=serve)
    t.start()
    try:
        with PlannerClient(endpoint, timeout=0.3, retries=3) as c:
            with pytest.raises(PlannerError, match="outside_map") as e:
                c.request("set_goal", x=1, y=2)
            assert e.value.reason == "outside_map"
    finally:
        t.join(10)
        router.close(linger=0)
    assert seen == [1, 1]                 # the same request, resent on a new socket
    with PlannerClient(endpoint, timeout=0.1, retries=2) as c:   # nobody there now
        with pytest.raises(PlannerTimeout, match="after 2 tries"):
            c.request("status")


def test_a_client_with_no_peer_times_out_instead_of_blocking():
    """A DEALER with no pipe (what a refused CURVE handshake most often leaves) blocks
    a plain send for good; the client's try must end at its timeout all the same."""
    ctx = zmq.Context()
    ctx.setsockopt(zmq.IMMEDIATE, 1)         # no pipe until a connection is made
    probe = ctx.socket(zmq.ROUTER)
    port = probe.bind_to_random_port("tcp://127.0.0.1")
    probe.close(linger=0)                    # a port with nobody behind it
    try:
        c = PlannerClient(f"tcp://127.0.0.1:{port}", timeout=0.2, retries=2, context=ctx)
        assert not c.sock.poll(0, zmq.POLLOUT)   # the state meant: no peer to send to
        out = asked(c, "status", timeout=10.0)
        assert out, "the request blocked"
        assert isinstance(out[0], PlannerTimeout) and "after 2 tries" in str(out[0])
        c.close()
    finally:
        ctx.destroy(linger=0)
