"""The link's receive pipeline without ROS (link.pipeline): validation and rejections counted by
reason, the channel per mode (ideal bit-exact, lossy reproducible per message, packet loss,
partial delivery and header loss), backlog drops, the delivery worker, stats and diagnostics."""

import json
import struct
import time
from dataclasses import dataclass, field

import numpy as np
import pytest
import torch

from v2vlc_core.channel import corruption
from v2vlc_core.channel.link import message_rng
from v2vlc_core.channel.spec import DRAW_P, ChannelConfigError
from v2vlc_core.link.pipeline import (
    FEATURE_MAP,
    LinkConfig,
    MessageOps,
    ReceivePipeline,
    ReceiveWorker,
    SendCounters,
    diagnostic_summary,
    key_to_sender_topic,
    link_stats,
    make_attachment,
    message_envelope,
    parse_attachment,
    parse_topic_spec,
    topic_to_key,
)

TOPIC = "/cav_1/feature"
KEY = "v2v/1/cav_1/feature"
TRAILER = b"END!"


@dataclass
class Stamp:
    sec: int = 10
    nanosec: int = 5


@dataclass
class Header:
    stamp: Stamp = field(default_factory=Stamp)


@dataclass
class Feature:
    """Stands in for v2vlc_msgs/FeatureMap (the fields the pipeline reads)."""

    sender_id: str = "1"
    dtype: str = "float32"
    shape: list = field(default_factory=lambda: [4, 5, 6])
    codec: str = "raw"
    data: bytes = b""
    missing_ranges: list = field(default_factory=list)
    header: Header = field(default_factory=Header)


def serialize(msg: Feature) -> bytes:
    """A toy wire format: length-prefixed JSON head, the data, a trailer (like CDR's)."""
    head = json.dumps({"sender_id": msg.sender_id, "dtype": msg.dtype, "shape": msg.shape, "codec": msg.codec,
                       "missing": msg.missing_ranges, "stamp": [msg.header.stamp.sec, msg.header.stamp.nanosec],
                       "n": len(msg.data)}).encode()
    return struct.pack("<I", len(head)) + head + bytes(msg.data) + TRAILER


def deserialize(payload: bytes, type_name: str) -> Feature:
    (n,) = struct.unpack_from("<I", payload)
    h = json.loads(payload[4:4 + n])
    data = payload[4 + n:4 + n + h["n"]]
    if len(data) != h["n"] or payload[4 + n + h["n"]:] != TRAILER:
        raise ValueError("truncated")
    return Feature(h["sender_id"], h["dtype"], h["shape"], h["codec"], data, h["missing"],
                   Header(Stamp(*h["stamp"])))


def data_offset(msg: Feature) -> int:
    return len(serialize(msg)) - len(msg.data) - len(TRAILER)


def decode(msg):
    return np.frombuffer(bytes(msg.data), "<f4").reshape(msg.shape)


def encode(msg, arr):
    msg.data = np.ascontiguousarray(arr, "<f4").tobytes()


OPS = MessageOps(deserialize, serialize, data_offset, decode, encode)


def feature(seed=0, **kw) -> Feature:
    arr = np.random.default_rng(seed).uniform(0, 3, (4, 5, 6)).astype("<f4")
    return Feature(data=arr.tobytes(), **kw)


def params(vehicle="0", receive=(f"{TOPIC}={FEATURE_MAP}",), **channel) -> LinkConfig:
    return LinkConfig.from_values(vehicle, {"receive": list(receive)}, channel)


def att(seq=0, type_name=FEATURE_MAP, t=0):
    return make_attachment(type_name, seq, t, "1")


class Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def test_key_topic_and_attachment_scheme():
    assert topic_to_key("v2v", "1", TOPIC) == KEY and key_to_sender_topic("v2v", KEY) == ("1", TOPIC)
    with pytest.raises(ValueError):
        key_to_sender_topic("v2v", "other/1/x")
    assert parse_topic_spec("cav_1/feature=pkg/msg/T ") == (TOPIC, "pkg/msg/T")
    assert parse_topic_spec("/t") == ("/t", None)
    assert parse_attachment(make_attachment("a/msg/B", 3, 77, "1"), "a/msg/B") == (3, 77)
    for raw in (b"", b"{not json", json.dumps({"type": "x/msg/Y", "seq": 1}).encode(),
                json.dumps({"type": FEATURE_MAP, "seq": "1"}).encode()):
        with pytest.raises(ValueError):
            parse_attachment(raw, FEATURE_MAP)


def test_params_checked():
    p = params()
    assert p.receive == ((TOPIC, FEATURE_MAP),) and p.channel.mode == "ideal" and p.key_prefix == "v2v"
    assert p.forward == () and p.listen == () and p.channel_types == {FEATURE_MAP}
    assert params(mode="lossy", p=-1.0).channel.p is DRAW_P   # the link's number form of the sentinel
    fwd = LinkConfig.from_values(1, {"forward": ["/a", "/b=x/msg/Y", ""], "key_prefix": "/v/"}, {})
    assert fwd.vehicle_id == "1" and fwd.forward == (("/a", None), ("/b", "x/msg/Y")) and fwd.key_prefix == "v"
    for vid, recv, ch, msg in (("", (), {}, "vehicle_id"), ("a/b", (), {}, "vehicle_id"),
                               ("0", ("/t",), {}, "needs '=pkg/msg/Type'"),
                               ("0", ("/cav_*x/f=a/msg/B",), {}, "whole name chunk"),
                               ("0", (), {"mtu": 70000}, "mtu"), ("0", (), {"value_range": "2,2"}, "value_range")):
        with pytest.raises(ChannelConfigError, match=msg):
            params(vid, recv, **ch)


def test_ideal_delivers_bit_exact_and_counts():
    pipe = ReceivePipeline(params(), OPS, clock=Clock())
    payload = serialize(feature())
    d = pipe.process(KEY, payload, att(0))
    assert d.data == payload and d.topic == TOPIC and d.deliver_at == 100.0
    pipe.process(KEY, payload, att(0))   # a repeated seq is counted, still delivered
    rx = pipe.rx_stats()["rx"]["1/cav_1/feature"]
    assert rx == {"received": 2, "bytes_in": 2 * len(payload), "out_of_order": 1}


def test_rejections_counted_by_reason():
    pipe = ReceivePipeline(params(), OPS)
    good = serialize(feature())
    cases = [("bad/key", good, att(), "bad_key"), ("v2v/1/other", good, att(), "unknown_topic"),
             (KEY, good, b"", "bad_attachment"), (KEY, good, att(type_name="x/msg/Y"), "bad_attachment"),
             (KEY, b"\x00\x01garbage", att(), "malformed"),
             (KEY, serialize(feature(sender_id="9")), att(), "sender_mismatch"),
             (KEY, serialize(feature(dtype="float64")), att(), "bad_dtype"),
             (KEY, serialize(feature(shape=[4, 5])), att(), "bad_shape"),
             (KEY, serialize(Feature(data=b"\x00" * 7)), att(), "bad_size")]
    for key, payload, a, _ in cases:
        assert pipe.process(key, payload, a) is None
    st = pipe.rx_stats()
    want = {}
    for *_, reason in cases:
        want[reason] = want.get(reason, 0) + 1
    assert st["rejected"] == want
    rx = st["rx"]["1/cav_1/feature"]
    assert rx["received"] == len(cases) - 2 and rx["rejected_malformed"] == 1 and rx["rejected_bad_attachment"] == 2


def test_lossy_corruption_is_the_message_rngs_and_order_free():
    cfg = dict(mode="lossy", p=-1.0, value_range="0,3", seed=4)
    a, b = ReceivePipeline(params(**cfg), OPS), ReceivePipeline(params(**cfg), OPS)
    m1, m2 = feature(1), feature(2, header=Header(Stamp(11, 0)))
    out_a = [a.process(KEY, serialize(m), att(i)).data for i, m in enumerate((m1, m2))]
    out_b = [b.process(KEY, serialize(m), att(i)).data for i, m in reversed(list(enumerate((m1, m2))))][::-1]
    assert out_a == out_b   # the draws follow the message, not the arrival order
    rng = message_rng(4, "1", 10, 5)
    p = float(rng.random())
    gen = torch.Generator().manual_seed(int(rng.integers(2**62)))
    want = corruption.lossy(torch.from_numpy(decode(m1).copy()), p, (0.0, 3.0), gen).numpy()
    got = deserialize(out_a[0], FEATURE_MAP)
    np.testing.assert_array_equal(decode(got), want)
    assert not np.array_equal(decode(got), decode(m1))


def test_packet_full_loss_and_channel_types():
    pipe = ReceivePipeline(params(mode="packet", per=1.0, mtu=100), OPS)
    payload = serialize(feature())
    assert pipe.process(KEY, payload, att()) is None
    rx = pipe.rx_stats()["rx"]["1/cav_1/feature"]
    assert rx["lost"] == 1 and rx["fragments"] == rx["fragments_lost"] == -(-len(payload) // (100 - 26))
    # a type outside channel_types crosses intact
    other = LinkConfig.from_values("0", {"receive": [f"{TOPIC}={FEATURE_MAP}"], "channel_types": [""]},
                                   {"mode": "packet", "per": 1.0})
    assert ReceivePipeline(other, OPS).process(KEY, payload, att()).data == payload


def _partial_run(partial="deliver"):
    """Messages through a 50 % packet channel: (pipeline, [(sent message, delivered bytes or None)])."""
    pipe = ReceivePipeline(params(mode="packet", per=0.5, mtu=126, seed=1, partial=partial), OPS)
    out = []
    for i in range(40):
        m = feature(i)
        d = pipe.process(KEY, serialize(m), att(i))
        out.append((m, None if d is None else d.data))
    return pipe, out


def test_packet_partial_marks_missing_ranges_or_drops():
    pipe, out = _partial_run()
    rx = pipe.rx_stats()["rx"]["1/cav_1/feature"]
    assert rx["partial"] > 0 and rx["lost_header"] > 0
    assert rx["lost"] == sum(d is None for _, d in out) and rx["partial"] == sum(
        bool(d) and bool(deserialize(d, FEATURE_MAP).missing_ranges) for _, d in out)
    for sent, data in out:
        if data is None:
            continue
        got = deserialize(data, FEATURE_MAP)
        keep = np.ones(len(sent.data), bool)
        for s, e in zip(got.missing_ranges[::2], got.missing_ranges[1::2]):
            keep[s:e] = False
        g, w = np.frombuffer(got.data, np.uint8), np.frombuffer(sent.data, np.uint8)
        assert np.array_equal(g[keep], w[keep]) and not g[~keep].any()
    pipe, out = _partial_run("drop")
    rx = pipe.rx_stats()["rx"]["1/cav_1/feature"]
    assert "partial" not in rx and all(d is None or deserialize(d, FEATURE_MAP).missing_ranges == [] for _, d in out)


def test_message_envelope_is_what_surrounds_the_data():
    m = feature(3)
    payload = serialize(m)
    head, tail = message_envelope(OPS, payload, FEATURE_MAP)
    assert head == data_offset(m) and tail == len(TRAILER) and head + len(m.data) + tail == len(payload)
    assert message_envelope(OPS, payload, FEATURE_MAP, m) == (head, tail)
    assert message_envelope(OPS, payload, "std_msgs/msg/String") == (len(payload), 0)   # all envelope
    assert message_envelope(OPS, payload[:-3], FEATURE_MAP) == (len(payload) - 3, 0)   # unparsable: as it is
    said = []   # ... and counted by the caller
    assert message_envelope(OPS, payload[:-3], FEATURE_MAP, on_unparsed=lambda: said.append(1)) == (len(payload) - 3, 0)
    assert message_envelope(OPS, payload, FEATURE_MAP, on_unparsed=lambda: said.append(1)) == (head, tail)
    assert said == [1]
    send = SendCounters()
    assert "envelope_unparsed" not in send.snapshot()
    send.unparsed("cav_1/feature")
    assert send.snapshot()["envelope_unparsed"] == {"cav_1/feature": 1}
    # with the copies (the default) fewer messages lose their header at the same loss rate
    lost = {}
    for copies in (1, 2):
        pipe = ReceivePipeline(params(mode="packet", per=0.2, mtu=126, seed=1, envelope_copies=copies), OPS)
        for i in range(100):
            pipe.process(KEY, serialize(feature(i)), att(i))
        lost[copies] = pipe.rx_stats()["rx"]["1/cav_1/feature"].get("lost_header", 0)
    assert lost[2] < lost[1] / 2


def test_backlog_drop_counted():
    clock = Clock()
    pipe = ReceivePipeline(params(bandwidth_mbps=0.001, max_backlog_s=1.0), OPS, clock=clock)
    payload = serialize(feature())
    assert pipe.process(KEY, payload, att(0)) is not None   # ~8 s on the air
    assert pipe.process(KEY, payload, att(1)) is None
    rx = pipe.rx_stats()["rx"]["1/cav_1/feature"]
    assert rx["lost"] == rx["lost_backlog"] == 1


def test_worker_delivers_in_time_order_and_counts_overflow():
    got = []
    pipe = ReceivePipeline(params(delay_ms=30.0), OPS)
    worker = ReceiveWorker(pipe, lambda topic, data: got.append((topic, data)), lambda exc: None, queue_size=2)
    payload = serialize(feature())
    t0 = time.time_ns()
    for i in range(3):
        worker.offer((KEY, payload, att(i, t=t0), 0))
    assert pipe.rx_stats()["queue_overflow"] == 1   # not started: the third finds the inbox full
    worker.start()
    try:
        deadline = time.monotonic() + 5
        while len(got) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        worker.close()
    assert got == [(TOPIC, payload)] * 2
    rx = pipe.rx_stats()["rx"]["1/cav_1/feature"]
    assert rx["delivered"] == 2 and rx["latency_ms_p50"] >= 30.0


def test_worker_counts_internal_errors_and_survives():
    errors = []
    pipe = ReceivePipeline(params(mode="lossy", p=0.5), MessageOps(deserialize, serialize, data_offset,
                                                                    lambda m: 1 / 0, encode), clock=Clock())
    worker = ReceiveWorker(pipe, lambda *a: None, errors.append)
    worker.offer((KEY, serialize(feature()), att(), 0))
    worker.start()
    try:
        deadline = time.monotonic() + 5
        while not errors and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        worker.close()
    assert isinstance(errors[0], ZeroDivisionError) and pipe.rx_stats()["rejected"] == {"internal_error": 1}


def test_stats_and_diagnostics_keys():
    pipe = ReceivePipeline(params(), OPS, clock=Clock())
    send = SendCounters()
    assert send.next_seq("/x") == 0
    send.count("/x", 10)
    assert send.next_seq("/x") == 1
    pipe.process(KEY, serialize(feature()), att())
    pipe.process("bad", b"", b"")
    s = link_stats("0", "ideal", 2, 1.23456, send, pipe)
    assert list(s) == ["vehicle_id", "channel", "peers", "uptime_s", "sent", "bytes_out", "rx", "rejected",
                       "queue_overflow", "queue_overflow_by_sender"]
    assert s["uptime_s"] == 1.235 and s["sent"] == {"/x": 1} and s["bytes_out"] == {"/x": 10}
    warn, message, values = diagnostic_summary(s)
    assert warn and message == "channel ideal; rejected 1, overflow 0"
    assert ("sent/x", "1") in values and ("rejected/bad_key", "1") in values
    assert ("rx/1/cav_1/feature/received", "1") in values


def test_a_flooding_sender_overflows_only_its_own_queue():
    """Per-sender queues served in turn: a sender offering 10x its share fills its own queue,
    drops counted under its id, while the genuine sender's every sample goes through; a sample of
    one sender id too many is dropped, and an idle sender holds no queue."""
    from v2vlc_core.link.pipeline import FairInbox

    pipe = ReceivePipeline(params(receive=(f"/*/feature={FEATURE_MAP}",)), OPS)
    worker = ReceiveWorker(pipe, lambda *a: None, lambda exc: None, queue_size=4)
    payload = serialize(feature())
    for i in range(40):   # the flood arrives first
        worker.offer(("v2v/9/cav_9/feature", payload, att(i), 0))
    for i in range(4):
        worker.offer((KEY, payload, att(i), 0))
    stats = pipe.rx_stats()
    assert stats["queue_overflow_by_sender"] == {"9": 36} and stats["queue_overflow"] == 36
    order = [worker.inbox.get(0.1)[0] for _ in range(8)]
    assert order == ["v2v/9/cav_9/feature", KEY] * 4      # served in turn, not flood first
    assert worker.inbox.get(0.01) is None and worker.inbox.queues == {}
    inbox = FairInbox(per_sender=2, max_senders=2)
    assert inbox.put("a", 1) and inbox.put("b", 2) and not inbox.put("c", 3)
    assert inbox.get(0.1) == 1 and inbox.put("b", 4) and inbox.put("c", 5)   # a left: room for c
