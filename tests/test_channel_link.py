"""The link's channel (channel.link) over the core's packet channel: fragment loss rates, burst
lengths, reassembled bytes and missing ranges, scheduling; its parameters (channel.spec)."""

import math

import numpy as np
import pytest

from v2vlc_core.channel.link import LinkScheduler, PacketStream, loss_model, message_rng, stream_rng
from v2vlc_core.channel.packet import HEADER_SIZE, GilbertElliottLoss
from v2vlc_core.channel.spec import ChannelConfigError, ChannelSpec


def _bursts(lost: np.ndarray) -> list[int]:
    out, run = [], 0
    for v in lost:
        if v:
            run += 1
        elif run:
            out.append(run)
            run = 0
    if run:
        out.append(run)
    return out


def _msg(n: int, seed: int = 0) -> bytes:
    return np.random.default_rng(seed).integers(0, 256, n, dtype=np.uint8).tobytes()


def test_bernoulli_fragment_loss_rate_and_message_survival():
    mtu = 1000 + HEADER_SIZE   # 1000 payload bytes per fragment
    cfg = ChannelSpec(mode="packet", per=0.1, mtu=mtu).validate()
    ch = PacketStream(cfg, np.random.default_rng(1))
    msg = _msg(10_000)
    txs = [ch.transmit(msg, i) for i in range(3000)]   # 10 fragments each
    n = sum(t.n_fragments for t in txs)
    rate = sum(t.n_lost for t in txs) / n
    assert n == 30_000
    assert abs(rate - 0.1) < 4 * math.sqrt(0.1 * 0.9 / n)
    survive = np.mean([t.complete for t in txs])
    expect = 0.9 ** 10
    assert abs(survive - expect) < 4 * math.sqrt(expect * (1 - expect) / len(txs))
    # what the receiver holds: exactly the sent bytes outside the missing ranges, zeros inside
    for t in txs[:200]:
        if t.payload is None:
            continue
        got, want = np.frombuffer(t.payload, np.uint8), np.frombuffer(msg, np.uint8)
        keep = np.ones(len(msg), bool)
        for s, e in t.missing:
            keep[s:e] = False
            assert (s % 1000, e % 1000 if e < len(msg) else 0) == (0, 0)   # fragment-aligned
        assert np.array_equal(got[keep], want[keep]) and not got[~keep].any()
        assert (len(msg) - keep.sum()) == sum(min(1000, len(msg) - 1000 * i) for i in range(10)
                                              if not keep[1000 * i])
    assert txs[0].wire_bytes == 10_000 + 10 * HEADER_SIZE


def test_gilbert_elliott_mean_loss_and_burst_length():
    p, r = 0.05, 0.25
    cfg = ChannelSpec(mode="packet", loss_model="gilbert_elliott", ge_p=p, ge_r=r, ge_k=1.0, ge_h=0.0)
    m = loss_model(cfg, np.random.default_rng(2))
    assert isinstance(m, GilbertElliottLoss)
    assert m.mean_loss() == pytest.approx(p / (p + r)) and m.mean_burst_length() == pytest.approx(1 / r)
    lost = np.concatenate([m.lost(1000) for _ in range(60)])   # state carries across calls
    assert abs(lost.mean() - p / (p + r)) < 0.02
    bursts = _bursts(lost)
    assert abs(np.mean(bursts) - 1 / r) < 0.35   # geometric burst lengths, mean 1/r = 4


def test_gilbert_elliott_partial_loss_states():
    cfg = ChannelSpec(mode="packet", loss_model="gilbert_elliott", ge_p=0.1, ge_r=0.4, ge_k=0.98, ge_h=0.3)
    want = 0.1 / 0.5 * 0.7 + 0.4 / 0.5 * 0.02
    ch = PacketStream(cfg, np.random.default_rng(3))
    assert ch.model.mean_loss() == pytest.approx(want)
    msg = _msg(1400 * 50)
    txs = [ch.transmit(msg, i) for i in range(1000)]
    rate = sum(t.n_lost for t in txs) / sum(t.n_fragments for t in txs)
    assert abs(rate - want) < 0.015


def test_full_loss_no_loss_and_ranges():
    ch = PacketStream(ChannelSpec(mode="packet", per=1.0, mtu=100), np.random.default_rng(0))
    t = ch.transmit(_msg(1234), 0)
    chunk = 100 - HEADER_SIZE
    assert t.n_fragments == math.ceil(1234 / chunk) == t.n_lost
    assert t.payload is None and t.missing == [(0, 1234)] and not t.complete
    msg = _msg(5000, 1)
    ok = PacketStream(ChannelSpec(mode="packet", per=0.0), np.random.default_rng(0)).transmit(msg, 7)
    assert ok.complete and ok.missing == [] and ok.payload == msg   # bit-exact reassembly
    # half the fragments lost: missing ranges are merged runs of whole fragments
    half = PacketStream(ChannelSpec(mode="packet", per=0.5, mtu=100), np.random.default_rng(4))
    t = half.transmit(msg, 1)
    assert 0 < t.n_lost < t.n_fragments
    assert sum(e - s for s, e in t.missing) <= t.n_lost * chunk
    assert all(a[1] < b[0] for a, b in zip(t.missing, t.missing[1:]))   # sorted, merged


def test_same_seed_same_losses():
    def run(seed):
        ch = PacketStream(ChannelSpec(mode="packet", per=0.3, mtu=64), np.random.default_rng(seed))
        return [ch.transmit(_msg(4096), i).missing for i in range(20)]

    assert run(5) == run(5) and run(5) != run(6)


def test_scheduler_bandwidth_delay_backlog():
    cfg = ChannelSpec(bandwidth_mbps=8.0, delay_ms=20.0, max_backlog_s=1.5)
    s = LinkScheduler(cfg)
    assert s.schedule(0.0, 1_000_000) == pytest.approx(1.02)    # 8 Mbit at 8 Mbps + 20 ms
    assert s.schedule(0.0, 1_000_000) == pytest.approx(2.02)    # queued behind the first
    assert s.schedule(0.0, 1_000_000) is None                   # would wait 2 s > 1.5 s
    assert LinkScheduler(ChannelSpec(delay_ms=5)).schedule(1.0, 10**9) == pytest.approx(1.005)


@pytest.mark.parametrize("bad", [dict(mode="nope"), dict(per=1.5), dict(mtu=HEADER_SIZE), dict(partial="x"),
                                 dict(loss_model="markov"), dict(value_range="3"), dict(delay_ms=-1),
                                 dict(mtu=65536), dict(value_range=(1.0, 1.0)), dict(p=1.5), dict(p=-1.0)])
def test_config_validation(bad):
    with pytest.raises(ChannelConfigError):
        ChannelSpec(**bad).validate()


def test_channel_draws_depend_on_identity_not_arrival_order():
    # the ego's link receives CAV messages in whatever order they arrive: the draws of a message
    # (Lossy p and its corruption seed) and of a stream (packet losses) follow from who sent what
    draws = {(s, t): message_rng(3, s, t, 5).random(4) for s in ("7455", "3705") for t in (10, 11)}
    for (s, t), d in reversed(list(draws.items())):
        np.testing.assert_array_equal(message_rng(3, s, t, 5).random(4), d)
    assert not np.allclose(draws[("7455", 10)], draws[("3705", 10)])  # senders differ
    assert not np.allclose(draws[("7455", 10)], draws[("7455", 11)])  # stamps differ
    assert not np.allclose(message_rng(4, "7455", 10, 5).random(4), draws[("7455", 10)])  # seed counts
    a = stream_rng(0, "3705", "/cav_3705/feature").random(3)
    stream_rng(0, "7455", "/cav_7455/feature").random(3)  # another stream first: no effect
    np.testing.assert_array_equal(stream_rng(0, "3705", "/cav_3705/feature").random(3), a)
