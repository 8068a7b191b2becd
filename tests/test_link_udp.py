"""The link's best-effort datagram path (link.udp): datagrams round-trip, reassembly in any order,
partial messages at their deadline with the lost byte ranges, bounds on what the receiver holds,
real sockets, and the receive pipeline delivering what arrived (missing ranges marked)."""

import random
import time

import numpy as np
import pytest
from test_link_pipeline import KEY, OPS, TOPIC, Clock, deserialize, feature, params, serialize

from v2vlc_core.channel.packet import HEADER_SIZE, PacketError, parse_fragment
from v2vlc_core.link.pipeline import FEATURE_MAP, ReceivePipeline
from v2vlc_core.link.udp import PREFIX, Collector, UdpReceiver, UdpSender, datagrams, parse_datagram

PAYLOAD = bytes(np.random.default_rng(0).integers(0, 256, 10_000, dtype=np.uint8))
MTU = 600


def test_datagrams_round_trip_within_the_mtu():
    ds = datagrams(KEY, 7, 123, PAYLOAD, MTU)
    assert all(len(d) <= MTU for d in ds) and len(ds) > 10
    key, seq, t, frag = parse_datagram(ds[0])
    assert (key, seq, t) == (KEY, 7, 123) and len(frag) > HEADER_SIZE
    for bad, reason in ((b"xx", "short"), (b"ZZ" + ds[0][2:], "bad_magic"), (ds[0][:PREFIX.size + 3], "short")):
        with pytest.raises(PacketError) as e:
            parse_datagram(bad)
        assert e.value.reason == reason
    with pytest.raises(PacketError):
        datagrams("k" * 300, 0, 0, PAYLOAD, MTU)


def test_complete_message_then_late_fragments_rejected():
    ds = datagrams(KEY, 3, 9, PAYLOAD, MTU)
    order = list(range(len(ds) - 1))
    random.Random(1).shuffle(order)   # any order before the last fragment
    c = Collector(deadline_s=1.0)
    out = []
    for i in [*order, len(ds) - 1]:
        out += c.add(ds[i], now=0.0)
    assert len(out) == 1 and out[0].tx.complete and out[0].tx.payload == PAYLOAD
    assert (out[0].key, out[0].seq, out[0].t_send_ns, out[0].tx.n_fragments) == (KEY, 3, 9, len(ds))
    # its message already went out whole: a copy, redundant (not a straggler of a partial one)
    assert c.add(ds[0], now=0.1) == [] and c.redundant == 1 and c.rejected["late"] == 0
    assert c.expire(5.0) == []


def test_envelope_copies_stand_in_and_the_gap_ends_a_message_early():
    """With copies=2 a lost envelope fragment is replaced by its copy; a message whose final
    datagrams were lost goes out ``gap_s`` after its latest datagram, not at the deadline."""
    env = (700, 300)
    ds = datagrams(KEY, 0, 5, PAYLOAD, MTU, env, copies=2)
    idx = [parse_fragment(parse_datagram(d)[3]).index for d in ds]
    n_tail = idx.index(0)   # the tail's copies come first
    count = max(idx) + 1
    chunk = len(parse_fragment(parse_datagram(ds[n_tail])[3]).payload)
    assert idx[n_tail:n_tail + count] == list(range(count))
    assert idx[n_tail + count:] == [i for i in range(count) if i * chunk < env[0]]
    assert idx[:n_tail] == [i for i in range(count) if (i + 1) * chunk > len(PAYLOAD) - env[1]]
    c = Collector(deadline_s=10.0, gap_s=0.03)
    out = []
    for i, d in enumerate(ds):
        if i != n_tail:   # the original of fragment 0 (the message's header) is lost
            out += c.add(d, now=0.001 * i)
    (r,) = out
    assert r.tx.complete and r.tx.payload == PAYLOAD and r.tx.n_fragments == count
    ds1 = datagrams(KEY, 1, 5, PAYLOAD, MTU, env, copies=2)
    for i, d in enumerate(ds1[:-1]):
        if i != n_tail + 5:   # a data fragment and the final datagram lost
            assert c.add(d, now=1.0 + 0.001 * i) == []
    t_latest = 1.0 + 0.001 * (len(ds1) - 2)
    assert c.expire(t_latest + 0.02) == []
    (r1,) = c.expire(t_latest + 0.031)
    assert r1.seq == 1 and r1.tx.n_lost == 1 and len(r1.tx.missing) == 1


def test_the_last_fragment_or_the_next_message_ends_a_message_without_waiting():
    """One path keeps a sender's datagrams in order: when the last fragment (or a fragment of the
    sender's next message) is in, what is still missing was lost - no deadline wait."""
    ds = datagrams(KEY, 0, 0, PAYLOAD, MTU)
    c = Collector(deadline_s=10.0)
    for d in ds[:3] + ds[4:-1]:
        assert c.add(d, now=0.0) == []
    (r,) = c.add(ds[-1], now=0.0)
    assert r.tx.n_lost == 1 and len(r.tx.missing) == 1
    assert c.add(ds[3], now=0.0) == [] and c.rejected["late"] == 1   # a straggler after the end
    nxt = datagrams(KEY, 1, 0, PAYLOAD, MTU)
    assert c.add(nxt[0], now=0.0) == []
    (r1,) = c.add(datagrams(KEY, 2, 0, PAYLOAD, MTU)[0], now=0.0)   # seq 2 begins: seq 1 is over
    assert r1.seq == 1 and r1.tx.n_fragments == len(nxt) and r1.tx.n_lost == len(nxt) - 1


def test_lost_fragments_go_out_at_the_deadline_with_their_ranges():
    ds = datagrams(KEY, 0, 0, PAYLOAD, MTU)
    lost = {1, 4, 5, len(ds) - 1}   # the last one too: only the deadline ends the message
    c = Collector(deadline_s=0.25)
    for i, d in enumerate(ds):
        if i not in lost:
            assert c.add(d, now=0.0) == []
    c.add(ds[0], now=0.01)   # a repeat (as an envelope copy would be): stored once, no rejection
    assert c.rejected["duplicate"] == 0 and c.streams[KEY][0].duplicates == 1
    assert c.expire(0.2) == []
    (r,) = c.expire(0.3)
    assert r.tx.n_lost == len(lost) and not r.tx.complete
    got = np.frombuffer(r.tx.payload, np.uint8)
    want = np.frombuffer(PAYLOAD, np.uint8).copy()
    for s, e in r.tx.missing:
        assert not got[s:e].any()
        want[s:e] = 0
    assert np.array_equal(got, want)
    # the missing ranges are exactly the lost fragments' bytes
    per = len(parse_datagram(ds[0])[3]) - HEADER_SIZE
    spans = sorted((i * per, min(len(PAYLOAD), (i + 1) * per)) for i in lost)
    merged = []
    for s, e in spans:
        if merged and merged[-1][1] == s:
            merged[-1] = (merged[-1][0], e)
        else:
            merged.append((s, e))
    assert r.tx.missing == merged


def test_what_the_receiver_holds_is_bounded():
    c = Collector(deadline_s=10.0, max_streams=2, max_pending=2, max_message_bytes=5_000)
    # ids out of order (none ends another), none complete: at most two held, the oldest goes out early
    out = []
    for t, seq in enumerate((10, 5, 7, 6)):
        out += c.add(datagrams(KEY, seq, 0, PAYLOAD[:2_000], MTU)[0], now=float(t))
    assert [r.seq for r in out] == [5, 10] and all(not r.tx.complete for r in out)   # 7 ends 5; 6 overflows: 10
    # a new key takes the place of an idle one (cav_2's message is complete: nothing pending) ...
    c.add(datagrams("v2v/2/cav_2/feature", 0, 0, PAYLOAD[:100], MTU)[0], 4.0)
    got = c.add(datagrams("v2v/3/cav_3/feature", 0, 0, PAYLOAD[:100], MTU)[0], 5.0)
    assert [r.key for r in got] == ["v2v/3/cav_3/feature"] and c.evicted == 1
    assert set(c.streams) == {KEY, "v2v/3/cav_3/feature"}
    # ... never that of a key with a message pending
    c.add(datagrams("v2v/3/cav_3/feature", 1, 0, PAYLOAD[:2_000], MTU)[0], 6.0)   # first fragment: pending
    assert c.add(datagrams("v2v/4/cav_4/feature", 0, 0, PAYLOAD[:100], MTU)[0], 7.0) == []
    assert c.rejected["too_many_streams"] == 1 and c.evicted == 1
    assert c.add(datagrams(KEY, 20, 0, PAYLOAD, MTU)[0], 8.0) == []
    assert c.rejected["too_large"] == 1
    assert c.add(b"garbage-garbage-garbage-garbage", 0.0) == [] and c.rejected["bad_magic"] == 1


def test_real_sockets_on_loopback():
    got = []
    rx = UdpReceiver("127.0.0.1:0", lambda r, t: got.append(r), deadline_s=0.5)
    port = rx.sock.getsockname()[1]
    rx.start()
    tx = UdpSender([f"127.0.0.1:{port}"], MTU)
    try:
        for seq in range(3):
            tx.send(KEY, seq, time.time_ns(), PAYLOAD)
        end = time.monotonic() + 5
        while len(got) < 3 and time.monotonic() < end:
            time.sleep(0.01)
    finally:
        rx.close()
        tx.close()
    assert [r.seq for r in got] == [0, 1, 2] and all(r.tx.payload == PAYLOAD and r.tx.complete for r in got)
    assert rx.datagrams == 3 * len(datagrams(KEY, 0, 0, PAYLOAD, MTU)) and tx.send_errors == 0


def test_pipeline_delivers_what_the_radio_brought():
    """A partial message is delivered with its missing ranges relative to the data; one whose lost
    bytes hit the message's header is lost (counted); a complete one is bit-exact; the simulated
    packet channel is not applied on top."""
    pipe = ReceivePipeline(params(mode="packet", per=0.9), OPS, clock=Clock())
    msg = feature()
    payload = serialize(msg)
    ds = datagrams(KEY, 4, 0, payload, 200)
    c = Collector(deadline_s=0.1)
    (whole,) = [r for d in ds for r in c.add(d, 0.0)]
    d = pipe.process(*pipe.received_item(whole, 0))
    assert d is not None and d.data == payload                # per=0.9 not simulated on top
    c = Collector(deadline_s=0.1)
    (part,) = [r for i, dg in enumerate(datagrams(KEY, 5, 0, payload, 200))
               if i != 3 for r in c.add(dg, 0.0)]           # one fragment inside the data lost
    out = deserialize(pipe.process(*pipe.received_item(part, 0)).data, FEATURE_MAP)
    off = len(payload) - len(msg.data) - 4
    assert out.missing_ranges == [v for s, e in part.tx.missing for v in (s - off, e - off)]
    c = Collector(deadline_s=0.1)
    (headless,) = [r for i, dg in enumerate(datagrams(KEY, 6, 0, payload, 200))
                   if i != 0 for r in c.add(dg, 0.0)]       # the message's header lost
    assert pipe.process(*pipe.received_item(headless, 0)) is None
    counts = pipe.rx_stats()["rx"]["1" + TOPIC]
    assert counts["partial"] == 1 and counts["lost_header"] == 1 and counts["fragments_lost"] == 2
    assert pipe.received_item(type(whole)("v2v/1/cav_1/other", 0, 0, whole.tx), 0) is None
    assert pipe.rejected["unknown_topic"] == 1
