"""The link's channel model (pure): fragment loss rates, burst lengths, ranges, scheduling."""

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "ros2_ws" / "src" / "v2vlc_ros"))

from v2vlc_ros.link_channel import (  # noqa: E402
    ChannelConfig,
    ChannelConfigError,
    GilbertElliottLoss,
    LinkScheduler,
    PacketChannel,
    lost_ranges_from_mask,
    ranges_inside,
    wire_bytes,
)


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


def test_bernoulli_fragment_loss_rate_and_message_survival():
    cfg = ChannelConfig(mode="packet", per=0.1, mtu=1000).validate()
    ch = PacketChannel(cfg, np.random.default_rng(1))
    txs = [ch.transmit(10_000) for _ in range(3000)]   # 10 fragments each
    n = sum(t.n_fragments for t in txs)
    rate = sum(t.n_lost for t in txs) / n
    assert n == 30_000
    assert abs(rate - 0.1) < 4 * math.sqrt(0.1 * 0.9 / n)
    survive = np.mean([t.complete for t in txs])
    expect = 0.9 ** 10
    assert abs(survive - expect) < 4 * math.sqrt(expect * (1 - expect) / len(txs))


def test_gilbert_elliott_mean_loss_and_burst_length():
    p, r = 0.05, 0.25
    cfg = ChannelConfig(mode="packet", loss_model="gilbert_elliott", ge_p=p, ge_r=r, ge_k=1.0, ge_h=0.0)
    assert cfg.mean_fragment_loss() == pytest.approx(p / (p + r))
    m = GilbertElliottLoss(p, r, 1.0, 0.0, np.random.default_rng(2))
    lost = np.concatenate([m.draw(1000) for _ in range(60)])   # state carries across calls
    assert abs(lost.mean() - p / (p + r)) < 0.02
    bursts = _bursts(lost)
    assert abs(np.mean(bursts) - 1 / r) < 0.35   # geometric burst lengths, mean 1/r = 4


def test_gilbert_elliott_partial_loss_states():
    cfg = ChannelConfig(mode="packet", loss_model="gilbert_elliott", ge_p=0.1, ge_r=0.4, ge_k=0.98, ge_h=0.3)
    want = 0.1 / 0.5 * 0.7 + 0.4 / 0.5 * 0.02
    assert cfg.mean_fragment_loss() == pytest.approx(want)
    ch = PacketChannel(cfg, np.random.default_rng(3))
    txs = [ch.transmit(1400 * 50) for _ in range(1000)]
    rate = sum(t.n_lost for t in txs) / sum(t.n_fragments for t in txs)
    assert abs(rate - want) < 0.015


def test_full_loss_and_ranges():
    ch = PacketChannel(ChannelConfig(mode="packet", per=1.0, mtu=100), np.random.default_rng(0))
    t = ch.transmit(1234)
    assert t.n_fragments == 13 and t.n_lost == 13 and t.lost_ranges == [(0, 1234)]
    rng = lost_ranges_from_mask(np.array([0, 1, 1, 0, 1], bool), 10, 45)
    assert rng == [(10, 30), (40, 45)]
    assert ranges_inside(rng, 10, 45) and not ranges_inside(rng, 11, 45)
    assert PacketChannel(ChannelConfig(mode="packet", per=0.0), np.random.default_rng(0)).transmit(5000).complete


def test_same_seed_same_losses():
    def run(seed):
        ch = PacketChannel(ChannelConfig(mode="packet", per=0.3, mtu=64), np.random.default_rng(seed))
        return [ch.transmit(4096).lost_ranges for _ in range(20)]

    assert run(5) == run(5) and run(5) != run(6)


def test_scheduler_bandwidth_delay_backlog():
    cfg = ChannelConfig(bandwidth_mbps=8.0, delay_ms=20.0, max_backlog_s=1.5)
    s = LinkScheduler(cfg)
    assert s.schedule(0.0, 1_000_000) == pytest.approx(1.02)    # 8 Mbit at 8 Mbps + 20 ms
    assert s.schedule(0.0, 1_000_000) == pytest.approx(2.02)    # queued behind the first
    assert s.schedule(0.0, 1_000_000) is None                   # would wait 2 s > 1.5 s
    assert LinkScheduler(ChannelConfig(delay_ms=5)).schedule(1.0, 10**9) == pytest.approx(1.005)
    assert wire_bytes(ChannelConfig(mode="packet", mtu=1000, fragment_overhead=28), 2500) == 2500 + 3 * 28


@pytest.mark.parametrize("bad", [dict(mode="nope"), dict(per=1.5), dict(mtu=4), dict(partial="x"),
                                 dict(loss_model="markov"), dict(value_range="3"), dict(delay_ms=-1)])
def test_config_validation(bad):
    with pytest.raises(ChannelConfigError):
        ChannelConfig(**bad).validate()
