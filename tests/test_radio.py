"""The signed datagram codec: round trips, every refusal reason, replay window, fuzzing."""
import hashlib
import hmac
import math
import os
import stat

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from harmonic_mpi.radio import (MAX_DATAGRAM, MAX_SENDERS, REASONS, SIG_BYTES, VERSION, Codec,
                                Packet, RadioError, RadioKeyError, load_key, new_key,
                                write_new_key)

KEY = bytes(range(32))
CONTROLLER, ROBOT = 7, 42
FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


class FakeClock:
    def __init__(self, t=1000.0):
        self.t = t

    def __call__(self):
        return self.t


def pair(**kw):
    clock = FakeClock()
    return Codec(KEY, CONTROLLER, clock=clock, **kw), Codec(KEY, ROBOT, clock=clock, **kw), clock


def refused(codec, data) -> str:
    with pytest.raises(RadioError) as e:
        codec.unpack(data)
    assert e.value.reason in REASONS
    assert "\n" not in str(e.value) and str(e.value)
    return e.value.reason


def signed(fields, key=KEY) -> bytes:
    """A datagram built by hand, signed as the spec says (independent of the codec)."""
    sig = hmac.new(key, msgpack.packb(fields), hashlib.sha256).digest()[:SIG_BYTES]
    return msgpack.packb(fields + [sig])


def test_round_trip_and_counters():
    ctl, rob, clock = pair()
    body = {"v": 0.25, "w": -1.5, "path": [[1, 2], [3, 4]], "note": "ok", "raw": b"\x00\xff"}
    data = ctl.pack("cmd", body)
    assert len(data) <= MAX_DATAGRAM
    p = rob.unpack(data)
    assert p == Packet(kind="cmd", body=body, sender=CONTROLLER, seq=1, stamp=clock.t)
    assert rob.unpack(ctl.pack("cmd", {})).seq == 2          # seq counts up by one per pack
    assert rob.stats == {"accepted": 2, **{r: 0 for r in REASONS}}
    # the layout is the documented one, so another implementation can speak it
    fields = msgpack.unpackb(data)
    assert fields[:6] == [VERSION, "cmd", CONTROLLER, 1, clock.t, body]
    assert len(fields[6]) == SIG_BYTES
    assert signed(fields[:6]) == data


def test_each_reason_is_raised_and_counted():
    ctl, rob, clock = pair()
    good = ctl.pack("state", {"x": 1})
    fields = msgpack.unpackb(good)[:6]
    cases = {
        "oversized": b"\x90" * (MAX_DATAGRAM + 1),
        "malformed": b"\xc1not msgpack",
        "unsigned": msgpack.packb(fields),                           # six fields, no signature
        "bad-signature": good[:-1] + bytes([good[-1] ^ 1]),
        "version": signed([VERSION + 1] + fields[1:]),
        "stale": signed(fields[:4] + [clock.t - 1.5] + fields[5:]),
    }
    for reason, data in cases.items():
        assert refused(rob, data) == reason
    assert rob.unpack(good).seq == 1
    assert refused(rob, good) == "replayed"
    assert rob.stats == {"accepted": 1, **{r: 1 for r in REASONS}}
    # None and empty signatures are unsigned too; a short one is a bad signature
    assert refused(rob, msgpack.packb(fields + [None])) == "unsigned"
    assert refused(rob, msgpack.packb(fields + [b""])) == "unsigned"
    assert refused(rob, msgpack.packb(fields + [b"\x00" * 8])) == "bad-signature"
    assert rob.try_unpack(good) is None and rob.stats["replayed"] == 2


@pytest.mark.parametrize("field, value", [
    (1, ""), (1, "x" * 33), (1, "bad\nkind"), (1, 3),              # kind
    (2, -1), (2, 2 ** 63), (2, True), (2, 1.0),                      # sender
    (3, -5), (3, "1"),                                               # seq
    (4, 1000), (4, math.nan), (4, math.inf),                         # stamp must be a finite float
    (5, [1, 2]), (5, {b"k": 1}), (5, None),                          # body: a map with str keys
])
def test_wrong_field_types_are_malformed_even_when_signed(field, value):
    ctl, rob, _ = pair()
    fields = msgpack.unpackb(ctl.pack("cmd", {"a": 1}))[:6]
    fields[field] = value
    assert refused(rob, signed(fields)) == "malformed"


def test_non_canonical_encoding_is_malformed():
    _, rob, clock = pair()
    fields = [VERSION, "cmd", CONTROLLER, 1, clock.t, {"a": 1.5}]
    sig = hmac.new(KEY, msgpack.packb(fields), hashlib.sha256).digest()[:SIG_BYTES]
    float32 = msgpack.packb(fields + [sig], use_single_float=True)  # same values, other bytes
    assert refused(rob, float32) == "malformed"
    assert refused(rob, signed(fields) + b"\x00") == "malformed"    # trailing byte
    assert rob.unpack(signed(fields)).body == {"a": 1.5}


def test_reordered_packets_inside_the_window_are_accepted_once():
    ctl, rob, _ = pair(replay_window=8)
    datagrams = [ctl.pack("cmd", {}) for _ in range(20)]            # datagrams[k] has seq k + 1
    order = [1, 3, 2, 6, 4, 5, 10, 7, 9, 8]
    assert [rob.unpack(datagrams[s - 1]).seq for s in order] == order
    for s in order:                                                 # every duplicate refused
        assert refused(rob, datagrams[s - 1]) == "replayed"
    rob.unpack(datagrams[19])                                       # top is now 20
    assert rob.unpack(datagrams[11]).seq == 12                      # 20 - 8: still inside
    assert refused(rob, datagrams[10]) == "replayed"                # 11 < 20 - 8: too old
    assert rob.stats["accepted"] == 12 and rob.stats["replayed"] == 11


def test_windows_are_per_sender_and_own_id_is_refused():
    clock = FakeClock()
    a, b, rob = (Codec(KEY, s, clock=clock) for s in (1, 2, ROBOT))
    assert rob.unpack(a.pack("cmd", {})).seq == 1
    assert rob.unpack(b.pack("cmd", {})).seq == 1                  # same seq, other sender
    # one key both ways: a datagram bounced back to its own sender is refused
    assert refused(rob, rob.pack("state", {})) == "replayed"


def test_restarted_sender_gets_back_in_after_its_window_expires():
    ctl, rob, clock = pair()
    for _ in range(5):
        rob.unpack(ctl.pack("cmd", {}))
    old = ctl.pack("cmd", {})
    restarted = Codec(KEY, CONTROLLER, clock=clock)                 # seq from 1 again
    assert refused(rob, restarted.pack("cmd", {})) == "replayed"
    clock.t += 2.5                                                  # > 2 * max_age of silence
    assert rob.unpack(restarted.pack("cmd", {})).seq == 2
    assert refused(rob, old) == "stale"                             # the forgotten ones are stale


def test_replay_windows_of_the_least_recently_used_senders_are_evicted_past_1024():
    assert MAX_SENDERS == 1024
    clock = FakeClock()
    rob = Codec(KEY, ROBOT, clock=clock)
    senders = [Codec(KEY, 1000 + i, clock=clock) for i in range(MAX_SENDERS + 2)]
    first = [c.pack("cmd", {}) for c in senders]                    # each sender's seq 1
    for data in first[:MAX_SENDERS]:
        rob.unpack(data)
    assert refused(rob, first[0]) == "replayed"                     # 1024 windows: all kept
    rob.unpack(senders[0].pack("cmd", {}))                          # sender 0 is used again...
    rob.unpack(first[MAX_SENDERS])                                  # ...so 1025 evicts sender 1
    assert rob.unpack(first[1]).seq == 1                            # its window was forgotten
    # sender 1 came back as the newest and evicted sender 2, now the least recently used;
    # every other window, sender 0's included, still refuses its replays
    for data in first[:2] + first[3:MAX_SENDERS + 1]:
        assert refused(rob, data) == "replayed"
    assert rob.unpack(first[2]).seq == 1
    assert rob.stats["accepted"] == MAX_SENDERS + 4


def test_tampering_and_wrong_key():
    ctl, rob, _ = pair()
    data = ctl.pack("cmd", {"v": 0.5, "w": 0.1})
    for i in range(len(data)):
        for bit in (0x01, 0x80):
            tampered = bytearray(data)
            tampered[i] ^= bit
            assert rob.try_unpack(bytes(tampered)) is None, f"byte {i} bit {bit:#x}"
    intruder = Codec(new_key(), CONTROLLER, clock=ctl._clock)
    assert refused(rob, intruder.pack("cmd", {"v": 9.0})) == "bad-signature"
    assert rob.unpack(data).body == {"v": 0.5, "w": 0.1}            # forgeries did not block it


def test_stale_both_ways_with_a_fake_clock():
    ctl, rob, clock = pair(max_age=0.5)
    early = ctl.pack("cmd", {})
    clock.t += 0.6
    assert refused(rob, early) == "stale"
    late = ctl.pack("cmd", {})
    clock.t -= 0.6                                                  # stamped in our future
    assert refused(rob, late) == "stale"
    clock.t += 0.3
    assert rob.unpack(late).seq == 2
    assert rob.stats["stale"] == 2


def test_pack_refuses_what_the_peer_would_refuse():
    ctl, _, _ = pair()
    for kind, body, reason in [("cmd", {"x": "y" * MAX_DATAGRAM}, "oversized"),
                               ("cmd", {"x": object()}, "malformed"),
                               ("cmd", {1: 2}, "malformed"),
                               ("cmd", {"nested": {3: 4}}, "malformed"),
                               ("", {}, "malformed"), ("cmd", [1], "malformed")]:
        with pytest.raises(RadioError) as e:
            ctl.pack(kind, body)
        assert e.value.reason == reason and "\n" not in str(e.value)
    assert msgpack.unpackb(ctl.pack("cmd", {}))[3] == 1             # refusals used no seq


def test_codec_arguments_are_checked():
    for kw in ({"key": b"short"}, {"sender": -1}, {"max_age": 0}, {"replay_window": 0}):
        args = {"key": KEY, "sender": 1, **kw}
        with pytest.raises(ValueError):
            Codec(**args)


def test_load_key(tmp_path, monkeypatch):
    key = new_key()
    assert len(key) == 32 and key != new_key()
    path = tmp_path / "radio.key"
    path.write_text(key.hex() + "\n")
    assert load_key(path) == key
    monkeypatch.setenv("SPOTT_RADIO_KEY", key.hex().upper())
    assert load_key() == key
    bad = {"short": "ab" * 31, "not hex": "zz" * 32, "spaced": "ab " * 21 + "a", "long": "ab" * 33}
    for name, text in bad.items():
        path.write_text(text)
        with pytest.raises(RadioKeyError, match=r"64 hex digits") as e:
            load_key(path)
        assert "\n" not in str(e.value), name
    path.write_bytes(b"\xff" * 64)
    with pytest.raises(ValueError, match="radio key file"):
        load_key(path)
    with pytest.raises(ValueError, match="No such file"):
        load_key(tmp_path / "missing.key")
    monkeypatch.delenv("SPOTT_RADIO_KEY")
    with pytest.raises(ValueError, match="SPOTT_RADIO_KEY"):
        load_key()


def test_a_new_key_file_is_owner_only_and_never_overwritten(tmp_path):
    old = os.umask(0)                          # even a umask that masks nothing...
    try:
        path = write_new_key(tmp_path / "radio.key")
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600       # ...leaves group and others out
    key = load_key(path)
    assert len(key) == 32 and path.read_text() == key.hex() + "\n"
    with pytest.raises(FileExistsError):
        write_new_key(path)
    assert load_key(path) == key                             # the first key is kept


# -- fuzzing --------------------------------------------------------------------------------

def verified(data: bytes) -> bool:
    """Whether ``data`` carries a true signature under KEY, checked without the codec."""
    try:
        fields = msgpack.unpackb(data)
        want = hmac.new(KEY, msgpack.packb(fields[:6]), hashlib.sha256).digest()[:SIG_BYTES]
        return len(fields) == 7 and fields[6] == want
    except Exception:
        return False


def outcome(data):
    """The codec's answer; anything but a Packet or RadioError fails the test."""
    _, rob, _ = pair()
    try:
        return rob.unpack(data)
    except RadioError as e:
        assert e.reason in REASONS and "\n" not in str(e)
        assert sum(rob.stats.values()) == 1 and rob.stats[e.reason] == 1
        return e


@FUZZ
@given(st.binary(max_size=MAX_DATAGRAM + 64))
def test_fuzz_arbitrary_bytes(data):
    got = outcome(data)
    assert isinstance(got, RadioError) or verified(data)


scalars = st.none() | st.booleans() | st.integers(-2 ** 64, 2 ** 64) | st.floats() \
    | st.text(max_size=20) | st.binary(max_size=20)
structures = st.recursive(scalars, lambda inner: st.lists(inner, max_size=8)
                          | st.dictionaries(st.text(max_size=8) | st.integers(), inner, max_size=6),
                          max_leaves=30)
# shaped like a datagram, mostly with well-typed fields, so the signature check is reached
ids = st.integers(0, 9) | st.integers(-1, 2 ** 64)
sigs = st.binary(min_size=SIG_BYTES, max_size=SIG_BYTES) | st.none() | st.binary(max_size=24)
headers = st.tuples(st.sampled_from([VERSION, VERSION, 0, 2]),
                    st.sampled_from(["cmd", "cmd", "", 5]), ids, ids,
                    st.just(1000.0) | st.floats(), st.just({}) | structures, sigs)


@FUZZ
@pytest.mark.slow
@given(structures | headers.map(list))
def test_fuzz_valid_msgpack_structures(obj):
    try:
        data = msgpack.packb(obj)
    except (OverflowError, ValueError, TypeError):
        return                          # not representable in msgpack at all
    got = outcome(data)
    assert isinstance(got, RadioError) or verified(data)


@FUZZ
@pytest.mark.slow
@given(st.data())
def test_fuzz_mutated_valid_packet_is_never_accepted(draw):
    ctl, rob, _ = pair()
    body = draw.draw(st.dictionaries(st.text(max_size=6), scalars.filter(
        lambda x: not isinstance(x, int) or abs(x) < 2 ** 63), max_size=4))
    good = ctl.pack(draw.draw(st.sampled_from(["cmd", "state", "hello"])), body)
    mutated = bytearray(good)
    for _ in range(draw.draw(st.integers(1, 4))):
        op = draw.draw(st.sampled_from(["flip", "insert", "delete"]))
        i = draw.draw(st.integers(0, max(0, len(mutated) - 1)))
        if op == "flip" and mutated:
            mutated[i] ^= draw.draw(st.integers(1, 255))
        elif op == "insert":
            mutated.insert(i, draw.draw(st.integers(0, 255)))
        elif mutated:
            del mutated[i]
    if bytes(mutated) == good:
        return                          # mutations that undo each other
    with pytest.raises(RadioError):
        rob.unpack(bytes(mutated))
    accepted = rob.unpack(good)           # and the forgery left the window untouched
    assert msgpack.packb(accepted.body) == msgpack.packb(body)   # (NaN != NaN, bytes compare)
