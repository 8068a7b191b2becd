"""Bounded ego state and inputs without ROS: zlib bombs, oversized payloads, implausible values,
long and many sender ids, many missing ranges, seq history size, and the gatherer's fairness."""

import json
import time
import tracemalloc
import zlib

import numpy as np
import pytest

from v2vlc_core.channel.codec import CodecError, decode_tensor, encode_tensor, zlib_bound
from v2vlc_core.runtime import FeatureValidator, FrameGatherer, RejectedMessage, SeqTracker, validate_feature
from v2vlc_core.runtime.session import EgoSession
from v2vlc_core.runtime.validate import FeatureFields, max_missing_pairs, max_payload_bytes, plausible_range

SHAPE = (8, 16, 20)
NOW = 10**12


def _msg(x=None, codec="raw", **over):
    x = np.ones(SHAPE, np.float32) if x is None else x
    data, params = encode_tensor(x, codec)
    d = {"sender_id": "3", "ego_id": "0", "stamp_ns": NOW, "seq": 0, "dtype": "float32", "shape": list(SHAPE),
         "codec": codec, "codec_params": json.dumps(params), "data": data, "missing_ranges": []}
    d.update(over)
    return FeatureFields.from_dict(d)


def _bomb(n_bytes: int) -> bytes:
    """zlib of n_bytes zeros, compressed in pieces (never held whole)."""
    c, piece = zlib.compressobj(9), bytes(1 << 20)
    return b"".join(c.compress(piece) for _ in range(n_bytes >> 20)) + c.flush()


def test_zlib_bomb_stops_at_the_tensor_size():
    bomb = _bomb(256 << 20)   # 256 MB of zeros in ~250 KB
    expected = int(np.prod(SHAPE)) * 4
    assert len(bomb) < zlib_bound(expected) * 40
    # a bomb small enough to pass the payload size cap still inflates no further than the tensor
    small = _bomb(64 << 20)[: zlib_bound(expected)]
    tracemalloc.start()
    t0 = time.perf_counter()
    with pytest.raises(CodecError):
        decode_tensor(small, "float32", SHAPE, "zlib+raw")
    dt = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 20 * expected and dt < 1.0, (peak, dt)
    with pytest.raises(CodecError, match="allows at most"):   # the whole bomb: refused by its size
        decode_tensor(bomb, "float32", SHAPE, "zlib+raw")
    with pytest.raises(RejectedMessage) as e:
        validate_feature(_msg(codec="zlib+raw", data=small), SHAPE, ["3"], "0", NOW, 1.0)
    assert e.value.reason == "wrong_size"
    # a good compressed tensor still decodes
    x = np.random.default_rng(0).standard_normal(SHAPE).astype(np.float32)
    data, _ = encode_tensor(x, "zlib+raw")
    assert np.array_equal(decode_tensor(data, "float32", SHAPE, "zlib+raw")[0], x)


def test_oversized_payload_rejected_before_it_is_copied():
    big = memoryview(bytes(50 << 20))
    with pytest.raises(RejectedMessage) as e:
        validate_feature(_msg(data=big), SHAPE, ["3"], "0", NOW, 1.0)
    assert e.value.reason == "wrong_size"
    # the largest any codec may send: sparse+raw with no zero (a bit per element + every float)
    n = int(np.prod(SHAPE))
    assert max_payload_bytes(SHAPE) == n * 4 + n // 8 > zlib_bound(n * 4)


def test_implausible_values_rejected_plausible_accepted():
    rng = plausible_range([0.0, 8.0])
    assert rng == (-8.0, 16.0) and plausible_range(None) is None
    val = FeatureValidator(SHAPE, ["3"], "0", max_age_s=1.0, value_range=rng)
    assert val.validate(_msg(np.full(SHAPE, 3e38, np.float32)), NOW) is None
    assert val.last_error.reason == "out_of_range"
    assert val.validate(_msg(np.full(SHAPE, 15.0, np.float32), seq=1), NOW) is not None
    # an erased element (lost bytes, zero) is not judged: only what arrived
    x = np.full(SHAPE, 9.0, np.float32)
    assert FeatureValidator(SHAPE, ["3"], "0", 1.0, value_range=(8.5, 10.0)).validate(
        _msg(x, missing_ranges=[0, 8]), NOW) is not None


def test_long_and_many_sender_ids_leave_no_state():
    val = FeatureValidator(SHAPE, ["3"], "0", max_age_s=1.0)
    session = EgoSession(None, FrameGatherer(["3"], deadline_s=0.1), val, "0", 70.0, 5, on_reject=lambda _t: None)
    session.add_feature(_msg(sender_id="3" * (1 << 20)), now_s=0.0, t_rx_ns=0)
    assert val.last_error.reason == "unknown_sender" and len(str(val.last_error)) < 300
    for i in range(20_000):
        session.add_feature(_msg(sender_id=f"spoof{i}", seq=i), now_s=0.0, t_rx_ns=0)
    text = json.dumps(session.stats())
    assert len(text) < 4000 and "spoof" not in text, len(text)
    assert val.counter.counts["unknown_sender"] == 20_001 and session.bytes_in == {}
    assert val.seq.senders == 0


def test_missing_ranges_count_bounded():
    n = int(np.prod(SHAPE)) * 4
    many = [v for i in range(max_missing_pairs(n) + 1) for v in (i, i)]
    with pytest.raises(RejectedMessage) as e:
        validate_feature(_msg(missing_ranges=many), SHAPE, ["3"], "0", NOW, 1.0)
    assert e.value.reason == "bad_codec" and "pairs" in str(e.value)
    ok = [v for i in range(0, n, 128) for v in (i, i + 4)][: 2 * max_missing_pairs(n)]
    assert validate_feature(_msg(missing_ranges=ok), SHAPE, ["3"], "0", NOW, 1.0)[1] is not None


def test_seq_history_bounded_in_epochs_and_senders():
    t = SeqTracker(window=4, max_epochs=3, max_senders=2)
    for e in range(10):
        t.add("3", 0, epoch=e)
    assert t.seen("3", 0, 9) and not t.seen("3", 0, 0) and len(t._seen["3"]) == 3
    for s in range(10):
        t.add(f"s{s}", 1)
    assert t.senders == 2
    for q in range(10):
        t.add("x", q)
    assert not t.seen("x", 0) and t.seen("x", 9) and len(t._seen["x"][0][0]) == 4


def test_a_flooding_sender_pushes_out_its_own_features_only():
    g = FrameGatherer(["3", "7"], deadline_s=0.1, max_pending=8)
    S = 10**9
    assert g.add_cav(5 * S, "7", "genuine", None, now_s=0.0) == "ok"   # before the ego's scan
    for k in range(200):   # 3 floods stamps the ego never scans (each a new ego-less frame)
        g.add_cav((100 + k) * S + 1, "3", "flood", None, now_s=0.001 * k)
    assert g.add_ego(5 * S, now_s=1.0)
    assert g.add_cav(5 * S, "3", "f3", None, now_s=1.0) == "ok"
    (fr,) = [f for f in g.pop_ready(1.0) if f.stamp_ns == 5 * S]
    assert fr.reason == "complete" and dict((c, f) for c, f, _ in fr.cavs) == {"3": "f3", "7": "genuine"}
    assert g.stats["dropped/3"] > 150 and "dropped/7" not in g.stats
