import math
import struct

import numpy as np
import pytest

from v2vlc_core.channel.packet import (
    HEADER_SIZE,
    BernoulliLoss,
    Delay,
    GilbertElliottLoss,
    PacketError,
    Reassembler,
    TokenBucket,
    fragment,
    parse_fragment,
)
from v2vlc_core.errors import V2VLCError

N = 200_000


def bursts(lost: np.ndarray) -> np.ndarray:
    """Lengths of runs of consecutive True values."""
    x = np.concatenate([[False], lost, [False]]).astype(np.int8)
    d = np.diff(x)
    return np.nonzero(d == -1)[0] - np.nonzero(d == 1)[0]


def batch_sigma(x: np.ndarray, n_batches: int = 100) -> float:
    """Std error of the mean of a correlated sequence by batch means."""
    means = x[: len(x) // n_batches * n_batches].reshape(n_batches, -1).mean(axis=1)
    return means.std(ddof=1) / math.sqrt(n_batches)


@pytest.mark.parametrize("per", [0.01, 0.1, 0.5])
def test_bernoulli_rate_and_bursts(per):
    m = BernoulliLoss(per, np.random.default_rng(1))
    lost = np.concatenate([m.lost(N // 4) for _ in range(4)])
    assert abs(lost.mean() - per) < 4 * math.sqrt(per * (1 - per) / N)
    b = bursts(lost)
    assert abs(b.mean() - m.mean_burst_length()) < 4 * b.std() / math.sqrt(len(b)) + 1e-12


GE_CASES = [
    # (p_gb, r_bg, k_good, h_bad)
    (0.02, 0.25, 1.0, 0.0),  # Gilbert: burst length exactly 1/r = 4
    (0.05, 0.3, 0.99, 0.2),
    (0.3, 0.6, 0.9, 0.5),
]


@pytest.mark.parametrize("p,r,k,h", GE_CASES)
def test_gilbert_elliott_rate_and_bursts(p, r, k, h):
    m = GilbertElliottLoss(p, r, k, h, rng=np.random.default_rng(7))
    expected = p / (p + r) * (1 - h) + r / (p + r) * (1 - k)
    assert m.mean_loss() == pytest.approx(expected)
    # many small calls: the state must carry over between them
    lost = np.concatenate([m.lost(n) for n in [1, 7, 100, 3000] * 16 + [N - 16 * 3108]])
    assert lost.size == N
    sig = batch_sigma(lost.astype(float))
    assert abs(lost.mean() - expected) < 4 * sig
    b = bursts(lost)
    assert abs(b.mean() - m.mean_burst_length()) < 4 * b.std() / math.sqrt(len(b))
    if (k, h) == (1.0, 0.0):
        assert m.mean_burst_length() == pytest.approx(1 / r)


def test_gilbert_elliott_sojourns_and_state_fraction():
    m = GilbertElliottLoss(0.1, 0.4, rng=np.random.default_rng(3))
    bad = np.concatenate([m.states(997) for _ in range(200)])
    assert abs(bad.mean() - 0.2) < 4 * batch_sigma(bad.astype(float))
    good_runs = bursts(~bad)
    assert abs(good_runs.mean() - 10.0) < 4 * good_runs.std() / math.sqrt(len(good_runs))


def test_gilbert_elliott_deterministic_and_absorbing():
    a = GilbertElliottLoss(0.1, 0.2, 0.95, 0.3, rng=np.random.default_rng(5)).lost(5000)
    b = GilbertElliottLoss(0.1, 0.2, 0.95, 0.3, rng=np.random.default_rng(5)).lost(5000)
    c = GilbertElliottLoss(0.1, 0.2, 0.95, 0.3, rng=np.random.default_rng(6)).lost(5000)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    never = GilbertElliottLoss(0.0, 0.5, rng=np.random.default_rng(0), start_bad=False)
    assert not never.lost(1000).any() and never.mean_loss() == 0.0 and never.mean_burst_length() == 0.0
    stuck = GilbertElliottLoss(0.5, 0.0, rng=np.random.default_rng(0), start_bad=True)
    assert stuck.lost(1000).all() and stuck.mean_burst_length() == math.inf


def test_loss_model_errors():
    with pytest.raises(V2VLCError):
        BernoulliLoss(1.2, np.random.default_rng(0))
    with pytest.raises(V2VLCError):
        BernoulliLoss(0.1, None)
    with pytest.raises(V2VLCError):
        GilbertElliottLoss(0.1, -0.1, rng=np.random.default_rng(0))


def test_message_survival_matches_simulation():
    m = BernoulliLoss(0.02, np.random.default_rng(2))
    n_frag, trials = 30, 4000
    whole = np.mean([not m.lost(n_frag).any() for _ in range(trials)])
    p = (1 - 0.02) ** n_frag   # independent loss: every fragment must arrive
    assert abs(whole - p) < 4 * math.sqrt(p * (1 - p) / trials)


def message(n, seed=0):
    return np.random.default_rng(seed).integers(0, 256, n, dtype=np.uint8).tobytes()


def test_header_layout():
    frags = fragment(b"abcdefgh", 0xDEADBEEF, mtu=HEADER_SIZE + 5)
    assert len(frags) == 2 and HEADER_SIZE == 26
    magic, ver, flags, mid, idx, cnt, off, total, plen = struct.unpack_from("<2sBBIHHIIH", frags[1])
    # flags 1: FLAG_LAST, the final fragment sent
    assert (magic, ver, flags, mid, idx, cnt, off, total, plen) == (b"VF", 1, 1, 0xDEADBEEF, 1, 2, 5, 8, 3)
    assert frags[1][HEADER_SIZE:] == b"fgh"
    f = parse_fragment(frags[0])
    assert (f.message_id, f.index, f.count, f.offset, f.total_length, f.payload) == (0xDEADBEEF, 0, 2, 0, 8, b"abcde")
    assert not f.last and parse_fragment(frags[1]).last


@pytest.mark.parametrize("envelope", [(0, 0), (1, 1), (12, 3), (5, 0), (0, 20), (200, 200)])
def test_envelope_copies_order_and_reassembly(envelope):
    msg, chunk = message(40, 1), 5   # 8 fragments of 5 bytes
    frags = fragment(msg, 7, HEADER_SIZE + chunk, envelope, copies=2)
    parsed = [parse_fragment(b) for b in frags]
    order = [f.index for f in parsed]
    head = {i for i in range(8) if i * chunk < envelope[0]}
    tail = {i for i in range(8) if (i + 1) * chunk > 40 - envelope[1]} - head
    # the tail's copies first, every fragment once in order, the head's copies last
    assert order == sorted(tail) + list(range(8)) + sorted(head)
    assert [f.last for f in parsed] == [False] * (len(order) - 1) + [True]
    # one copy of every fragment is enough, whichever one arrived
    for keep in (slice(None, len(tail) + 8), slice(len(tail), None)):
        r = Reassembler()
        for b in frags[keep]:
            r.add(b)
        got = r.pop(7)
        assert got.complete and got.payload == msg
    assert fragment(msg, 7, HEADER_SIZE + chunk, envelope, copies=1) == [
        b for b in frags[len(tail):len(tail) + 8][:-1]] + [fragment(msg, 7, HEADER_SIZE + chunk)[-1]]
    with pytest.raises(PacketError, match="copies"):
        fragment(msg, 7, HEADER_SIZE + chunk, envelope, copies=3)


def test_envelope_copies_make_a_message_lost_whole_rarely():
    """A message whose envelope fragment is lost cannot be parsed: with a second copy that needs
    both lost (~per^2 instead of ~per per envelope fragment), at 1-2 more datagrams of 63."""
    from v2vlc_core.channel.link import PacketStream
    from v2vlc_core.channel.spec import ChannelSpec

    msg, envelope = message(73_856, 2), (128, 60)
    lost_whole = {}
    for copies in (1, 2):
        stream = PacketStream(ChannelSpec(mode="packet", per=0.1, envelope_copies=copies), np.random.default_rng(5))
        bad = 0
        for i in range(400):
            tx = stream.transmit(msg, i, envelope)
            bad += any(s < envelope[0] or e > len(msg) - envelope[1] for s, e in tx.missing)
            assert tx.n_fragments == 63 and tx.wire_bytes == sum(len(b) for b in fragment(msg, i, 1200, envelope, copies))
        lost_whole[copies] = bad / 400
    assert 0.14 < lost_whole[1] < 0.26 and lost_whole[2] < 0.05


@pytest.mark.parametrize("size", [0, 1, 1174, 1175, 10_000])
def test_round_trip_shuffled_with_duplicates(size):
    msg = message(size)
    frags = fragment(msg, 42, mtu=1200)
    assert all(len(f) <= 1200 for f in frags)
    assert len(frags) == max(1, math.ceil(size / (1200 - HEADER_SIZE)))
    order = np.random.default_rng(1).permutation(len(frags))
    r = Reassembler()
    for i in order:
        assert r.add(frags[i])
    assert not r.add(frags[0])  # duplicate ignored
    assert r.duplicates == 1 and r.missing_ranges(42) == []
    out = r.pop(42)
    assert out.payload == msg and out.missing == [] and out.complete
    assert r.pop(42) is None and r.pending() == []


def test_missing_fragments_exact_ranges_mark_and_drop():
    msg = message(1000, 3)
    frags = fragment(msg, 7, mtu=HEADER_SIZE + 100)  # 10 fragments of 100 bytes
    keep = [i for i in range(10) if i not in (0, 3, 4, 9)]
    for policy in ("mark", "drop"):
        r = Reassembler(policy)
        for i in reversed(keep):
            r.add(frags[i])
        assert r.missing_ranges(7) == [(0, 100), (300, 500), (900, 1000)]
        out = r.pop(7)
        if policy == "drop":
            assert out is None and r.dropped == 1
            continue
        assert out.missing == [(0, 100), (300, 500), (900, 1000)]
        assert out.n_fragments == 10 and out.n_received == 6
        buf = np.frombuffer(out.payload, np.uint8)
        ref = np.frombuffer(msg, np.uint8)
        lost = np.zeros(1000, bool)
        for s, e in out.missing:
            lost[s:e] = True
        assert np.all(buf[lost] == 0) and np.array_equal(buf[~lost], ref[~lost])


def test_malformed_fragments_rejected_with_reasons():
    frags = fragment(message(300), 9, mtu=HEADER_SIZE + 100)
    r = Reassembler()
    bad_crc = bytearray(frags[0])
    bad_crc[-1] ^= 0xFF
    bad_magic = b"XX" + frags[0][2:]
    bad_ver = frags[0][:2] + b"\x09" + frags[0][3:]
    other = fragment(message(500), 9, mtu=HEADER_SIZE + 100)[0]  # same id, different length
    samples = [b"short", bytes(bad_crc), bad_magic, bad_ver, frags[1][:-1]]
    for s in samples:
        assert not r.add(s)
    assert r.add(frags[1])
    assert not r.add(other)
    assert dict(r.rejected) == {"short": 1, "bad_crc": 1, "bad_magic": 1, "bad_version": 1,
                                "bad_length": 1, "inconsistent": 1}
    with pytest.raises(PacketError) as ei:
        parse_fragment(bytes(bad_crc))
    assert ei.value.reason == "bad_crc"
    small = Reassembler(max_message_bytes=100)
    assert not small.add(frags[0]) and small.rejected["too_large"] == 1


def test_fragment_errors():
    with pytest.raises(PacketError):
        fragment(b"x", 1, mtu=HEADER_SIZE)
    with pytest.raises(PacketError):
        fragment(b"x" * 70_000, 1, mtu=HEADER_SIZE + 1)
    with pytest.raises(PacketError):
        fragment(b"x", -1)
    with pytest.raises(PacketError):
        Reassembler("keep")


def test_loss_then_reassembly_integration():
    msg = message(50_000, 4)
    frags = fragment(msg, 1)
    lost = GilbertElliottLoss(0.1, 0.3, 0.99, 0.1, rng=np.random.default_rng(0)).lost(len(frags))
    r = Reassembler()
    for f, gone in zip(frags, lost):
        if not gone:
            r.add(f)
    out = r.pop(1)
    chunk = 1200 - HEADER_SIZE
    missing_bytes = sum(e - s for s, e in out.missing)
    expected = sum(min(chunk, len(msg) - i * chunk) for i in np.nonzero(lost)[0])
    assert missing_bytes == expected and out.n_received == int((~lost).sum())


def test_token_bucket():
    tb = TokenBucket(rate_bps=8000, burst_bytes=500)  # 1000 bytes/s
    assert tb.send(400, 0.0) == 0.0  # within the burst
    assert tb.send(300, 0.0) == pytest.approx(0.2)  # 100 tokens left, 200 short -> 0.2 s
    assert tb.tokens_at(0.2) == 0.0
    assert tb.send(100, 0.1) == pytest.approx(0.3)  # FIFO: waits for the previous message
    assert tb.tokens_at(10.0) == 500.0  # refills up to the burst size
    assert tb.send(2500, 10.0) == pytest.approx(12.0)  # larger than the bucket: streams at rate
    with pytest.raises(V2VLCError):
        TokenBucket(0, 10)
    # steady state: long run throughput equals the rate
    tb = TokenBucket(rate_bps=6e6, burst_bytes=10_000)
    t = 0.0
    for _ in range(100):
        t = tb.send(75_000, t)
    assert t == pytest.approx((100 * 75_000 - 10_000) / 750_000)


def test_delay():
    assert Delay(0.01).sample() == 0.01
    d = Delay(0.01, 0.004, np.random.default_rng(0)).sample(10_000)
    assert d.min() >= 0.01 and d.max() < 0.014 and abs(d.mean() - 0.012) < 1e-4
    with pytest.raises(V2VLCError):
        Delay(0.0, 0.1, None)


@pytest.mark.parametrize("kind", ["bernoulli", "bursty"])
@pytest.mark.parametrize("loss", [0.1, 0.4])
def test_fragment_loss_spec_has_the_named_mean_rate_and_burst(kind, loss):
    """The offline loss curves' channel (bench packet, the study): mean fragment loss = the rate
    named; bursty: the bad state loses all and lasts `burst` fragments on average, the good none."""
    from v2vlc_core.channel.spec import ChannelSpec, fragment_loss_spec, override_text, parse_override

    ch = fragment_loss_spec(kind, loss, burst=6.0)
    assert ch.mode == "packet" and ch.mtu == 1200
    if kind == "bernoulli":
        assert (ch.loss_model, ch.per) == ("bernoulli", loss)
    else:
        m = GilbertElliottLoss(ch.ge_p, ch.ge_r, ch.ge_k, ch.ge_h, rng=np.random.default_rng(0))
        assert m.mean_loss() == pytest.approx(loss) and m.mean_burst_length() == pytest.approx(6.0)
    # its --channel text reads back to the same channel (the study records it as the eval's command)
    assert ChannelSpec.from_values(parse_override(override_text(ch))) == ch


def test_fragment_loss_spec_refuses_bad_input():
    from v2vlc_core.channel.spec import fragment_loss_spec

    assert fragment_loss_spec("bursty", 0.0) == fragment_loss_spec("bernoulli", 0.0)  # nothing to burst
    for args in (("nope", 0.1), ("bernoulli", 1.0), ("bursty", 0.2, 0.5)):
        with pytest.raises(V2VLCError):
            fragment_loss_spec(*args)
