"""The controller's run history stays bounded however long the robot drives
(controller/series.py), and keeps what its readers need."""
import json

import msgpack
import numpy as np
import pytest

from controller.series import Recent, Thinned, TickTimes


def test_a_thinned_series_spans_the_whole_run_within_its_cap():
    s = Thinned(cap=100)
    for i in range(10_000):
        s.append([i, float(i)])
        assert len(s) < 100
    assert s[0] == [0, 0.0] and s[-1] == [9999, 9999.0]      # first and newest kept
    steps = np.diff([e[0] for e in s[:-1]])
    assert steps.max() <= 2 * steps.min()                      # an even step, no hole
    assert len(s) > 25                                         # and not thinned to nothing


def test_a_short_run_is_kept_whole_and_reads_as_a_list():
    s = Thinned(cap=100)
    for i in range(50):
        s.append([i, i * 0.5])
    assert s == [[i, i * 0.5] for i in range(50)]
    assert json.loads(json.dumps(s)) == s and msgpack.unpackb(msgpack.packb(s)) == s


def test_a_thinned_series_refuses_a_cap_too_small_to_thin():
    with pytest.raises(ValueError, match="at least 4"):
        Thinned(cap=3)


def test_recent_keeps_the_latest_and_counts_the_rest():
    r = Recent([[0.0, "start"]], cap=3)
    for i in range(1, 6):
        r.append([float(i), "goal-set"])
    assert list(r) == [[3.0, "goal-set"], [4.0, "goal-set"], [5.0, "goal-set"]]
    assert r.dropped == 3 and r[-1] == [5.0, "goal-set"] and r[:1] == [[3.0, "goal-set"]]


def test_tick_times_give_the_run_s_mean_and_max_and_the_recent_p99():
    t = TickTimes(cap=1000)
    assert t.summary_ms() == {"mean": None, "p99": None, "max": None}
    t.append(0.5)                                   # one slow tick, long ago
    for _ in range(5000):
        t.append(0.001)
    out = t.summary_ms()
    assert len(t) == 5001 and out["max"] == 500.0
    assert out["p99"] == 1.0                        # the ring holds the latest 1000 only
    assert out["mean"] == pytest.approx((0.5 + 5.0) / 5001 * 1e3, abs=1e-3)
    assert t.ring.nbytes == 8000                    # the size it was born with
