"""What the V2V link's channel does to one message between two vehicles (numpy, no ROS).

The maths lives in ``packet`` (fragmentation, Bernoulli / Gilbert-Elliott fragment loss,
reassembly with missing ranges, token bucket, delay) and ``corruption`` (the paper's Lossy /
Ch-Lossy); the parameters in ``spec.ChannelSpec``. This module combines them per stream:

* :class:`PacketStream` (mode ``packet``): the serialized message is cut into ``mtu``-byte
  fragments (the core's 26-byte header included in ``mtu``); each fragment is lost per a
  Bernoulli (``per``) or Gilbert-Elliott (``ge_p, ge_r, ge_k, ge_h``) model whose state persists
  across the messages of one stream; the surviving fragments go through the core's
  ``Reassembler``, which gives the received bytes (missing regions zero) and the missing ranges.
* :class:`LinkScheduler` (every mode): a one-way ``delay_ms`` and an optional ``bandwidth_mbps``
  cap (a serialising radio = ``TokenBucket`` with no burst, plus ``Delay``; fragment headers and
  lost fragments cost air time too; a message that would wait longer than ``max_backlog_s`` is
  dropped).

Randomness only from an explicit ``numpy.random.Generator``; :func:`message_rng` and
:func:`stream_rng` derive them from the seed and the message's or stream's identity, so a run's
channel draws do not depend on the order in which the CAVs' messages arrive.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field

import numpy as np

from v2vlc_core.channel.packet import (
    BernoulliLoss,
    Delay,
    GilbertElliottLoss,
    Reassembler,
    TokenBucket,
    fragment,
    parse_fragment,
)
from v2vlc_core.channel.spec import DRAW_P, LOSSY, ChannelSpec


def loss_model(cfg: ChannelSpec, rng: np.random.Generator):
    """The core fragment-loss model ``cfg.loss_model`` names (its own state, on ``rng``)."""
    if cfg.loss_model == "bernoulli":
        return BernoulliLoss(cfg.per, rng)
    return GilbertElliottLoss(cfg.ge_p, cfg.ge_r, cfg.ge_k, cfg.ge_h, rng)


@dataclass
class Transmission:
    """What the packet channel did to one message: ``payload`` is what the receiver holds
    (missing regions zero-filled; None when no fragment arrived), ``missing`` the lost
    ``[start, end)`` byte ranges, ``wire_bytes`` the air time in bytes (headers and lost
    fragments included)."""

    nbytes: int
    n_fragments: int
    n_lost: int
    wire_bytes: int
    payload: bytes | None
    missing: list[tuple[int, int]] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        """True when no fragment was lost."""
        return self.n_lost == 0


class PacketStream:
    """Fragmentation + fragment loss + reassembly for one stream (one sender's topic)."""

    def __init__(self, cfg: ChannelSpec, rng: np.random.Generator):
        self.mtu = int(cfg.mtu)
        self.copies = int(cfg.envelope_copies)
        self.model = loss_model(cfg, rng)
        # always "mark": the link decides itself whether a partial message is delivered
        self.reassembler = Reassembler(policy="mark")

    def transmit(self, payload: bytes, message_id: int, envelope: tuple[int, int] = (0, 0)) -> Transmission:
        """Send one serialized message through fragmentation (its ``envelope``'s fragments sent
        ``envelope_copies`` times: ``packet.fragment``), loss and reassembly. Every datagram sent
        draws a loss and costs air time; ``n_lost`` counts the fragments that never arrived."""
        mid = int(message_id) & 0xFFFFFFFF
        frags = fragment(payload, mid, self.mtu, envelope, self.copies)
        lost = self.model.lost(len(frags))
        for buf, gone in zip(frags, lost):
            if not gone:
                self.reassembler.add(buf)
        got = self.reassembler.pop(mid)
        n = len(payload)
        wire = sum(len(b) for b in frags)
        if got is None:   # not one fragment arrived: the receiver never heard of the message
            count = parse_fragment(frags[0]).count
            return Transmission(n, count, count, wire, None, [(0, n)] if n else [])
        return Transmission(n, got.n_fragments, got.n_fragments - got.n_received, wire, got.payload,
                            list(got.missing))


class LinkScheduler:
    """A serialising radio with a one-way delay: when does a message of n bytes arrive?

    The core's :class:`TokenBucket` with an empty bucket (no burst: every byte waits for the
    line rate) and :class:`Delay`; messages queue FIFO behind each other."""

    def __init__(self, cfg: ChannelSpec):
        self.delay = Delay(cfg.delay_ms / 1000.0)
        self.bucket = TokenBucket(cfg.bandwidth_mbps * 1e6, 0.0) if cfg.bandwidth_mbps > 0 else None
        self.max_backlog_s = cfg.max_backlog_s
        self.busy_until = -math.inf   # when the radio finished the previous message

    def schedule(self, now: float, wire_bytes: int) -> float | None:
        """Delivery time (same clock as ``now``) or None when the backlog limit drops it."""
        if self.bucket is None:
            return now + self.delay.sample()
        if self.busy_until - now > self.max_backlog_s:
            return None   # dropped before it reaches the shaper: the queue state is unchanged
        self.busy_until = self.bucket.send(int(wire_bytes), now)
        return self.busy_until + self.delay.sample()


def _key(text: str) -> int:
    return zlib.crc32(text.encode())


def message_rng(seed: int, sender: str, stamp_sec: int, stamp_nanosec: int) -> np.random.Generator:
    """The generator of one message's Lossy / Ch-Lossy draws (its p and its corruption)."""
    return np.random.default_rng([int(seed), _key(str(sender)), int(stamp_sec), int(stamp_nanosec)])


def stream_rng(seed: int, sender: str, topic: str) -> np.random.Generator:
    """The generator of one (sender, topic) stream's packet losses (its state spans the stream)."""
    return np.random.default_rng([int(seed), _key(f"{sender}\0{topic}")])


def corrupt_feature(arr: np.ndarray, cfg: ChannelSpec, sender: str, stamp_sec: int,
                    stamp_nanosec: int) -> np.ndarray:
    """Lossy / Ch-Lossy (``cfg.mode``) on one received feature, drawn from :func:`message_rng`.

    p is ``cfg.p``, or drawn ~ U[0, 1] from the message's generator when it is ``DRAW_P``."""
    import torch  # only the lossy modes need torch

    from v2vlc_core.channel import corruption

    x = torch.from_numpy(np.ascontiguousarray(arr, dtype=np.float32))
    rng = message_rng(cfg.seed, sender, stamp_sec, stamp_nanosec)
    p = float(rng.random()) if cfg.p is DRAW_P else cfg.p
    gen = torch.Generator().manual_seed(int(rng.integers(2**62)))
    fn = corruption.lossy if cfg.mode == LOSSY else corruption.ch_lossy
    return fn(x, p, cfg.value_range, gen).numpy()
