"""The V2V link's channel configuration and glue, ROS-free: what happens to a message between
two vehicles. The maths lives in ``v2vlc_core.channel`` (``packet``: fragmentation, Bernoulli /
Gilbert-Elliott fragment loss, reassembly with missing ranges, token bucket, delay;
``corruption``: the paper's Lossy / Ch-Lossy); this module only configures and combines it.

Applied on the receive side of the Zenoh link (``zenoh_link``): the whole serialized message
crosses Zenoh intact, and this model then decides, per message, which bytes were lost and when
the message would have arrived on a real radio. Modes:

* ``ideal``    - delivered unchanged (bit-exact CDR bytes; no fragmentation at all).
* ``lossy`` / ``ch_lossy`` - the paper's feature corruption applied to the decoded tensor of a
  FeatureMap; done by the link, this module only holds the configuration.
* ``packet``   - :class:`PacketStream`: the serialized message is cut into ``mtu``-byte
  fragments (``packet.fragment``: the core's 26-byte header included in ``mtu``); each fragment
  is lost per a Bernoulli (``per``) or Gilbert-Elliott (``ge_p, ge_r, ge_k, ge_h``) model whose
  state persists across the messages of one stream; the surviving fragments go through the
  core's ``Reassembler``, which gives the received bytes (missing regions zero) and the missing
  byte ranges.

Every mode also has a one-way ``delay_ms`` and an optional ``bandwidth_mbps`` cap
(:class:`LinkScheduler`: a serialising radio = the core's ``TokenBucket`` with no burst, plus
``Delay``; fragment headers and lost fragments cost air time too; a message that would wait
longer than ``max_backlog_s`` is dropped).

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
    DEFAULT_MTU,
    HEADER_SIZE,
    BernoulliLoss,
    Delay,
    GilbertElliottLoss,
    Reassembler,
    TokenBucket,
    fragment,
)

MODES = ("ideal", "lossy", "ch_lossy", "packet")
LOSS_MODELS = ("bernoulli", "gilbert_elliott")


class ChannelConfigError(ValueError):
    """A channel parameter is out of range or unknown (the message names it)."""


@dataclass
class ChannelConfig:
    """All channel parameters of one link receive side (see the module docstring)."""

    mode: str = "ideal"
    # lossy / ch_lossy: fixed p in [0, 1]; a negative p draws p ~ U[0, 1] per message.
    p: float = 0.0
    value_range: str = "auto"          # "auto" or "lo,hi"
    # packet
    loss_model: str = "bernoulli"
    per: float = 0.0                   # Bernoulli fragment loss probability
    ge_p: float = 0.0                  # P(good -> bad) per fragment
    ge_r: float = 1.0                  # P(bad -> good) per fragment
    ge_k: float = 1.0                  # P(fragment survives | good)
    ge_h: float = 0.0                  # P(fragment survives | bad)
    mtu: int = DEFAULT_MTU             # bytes per fragment, the core's header included
    partial: str = "deliver"           # "deliver" (missing_ranges marked) | "drop"
    # timing
    delay_ms: float = 0.0
    bandwidth_mbps: float = 0.0        # 0 = unlimited
    max_backlog_s: float = 2.0
    seed: int = 0

    def validate(self) -> ChannelConfig:
        """Raise :class:`ChannelConfigError` naming the first bad parameter; return self."""
        if self.mode not in MODES:
            raise ChannelConfigError(f"channel mode must be one of {MODES}, got {self.mode!r}")
        if self.loss_model not in LOSS_MODELS:
            raise ChannelConfigError(f"loss_model must be one of {LOSS_MODELS}, got {self.loss_model!r}")
        if self.partial not in ("deliver", "drop"):
            raise ChannelConfigError(f"partial must be 'deliver' or 'drop', got {self.partial!r}")
        for name in ("per", "ge_p", "ge_r", "ge_k", "ge_h"):
            v = float(getattr(self, name))
            if not 0.0 <= v <= 1.0:
                raise ChannelConfigError(f"{name} must be in [0, 1], got {v}")
        if self.p > 1.0:
            raise ChannelConfigError(f"p must be <= 1 (negative = U[0,1] per message), got {self.p}")
        if self.mtu <= HEADER_SIZE:
            raise ChannelConfigError(f"mtu must be > {HEADER_SIZE} bytes (the fragment header), got {self.mtu}")
        for name in ("delay_ms", "bandwidth_mbps", "max_backlog_s"):
            if float(getattr(self, name)) < 0:
                raise ChannelConfigError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.value_range != "auto":
            parse_value_range(self.value_range)
        return self

    def loss_model_for(self, rng: np.random.Generator):
        """The core fragment-loss model this configuration names (its own state, on ``rng``)."""
        if self.loss_model == "bernoulli":
            return BernoulliLoss(self.per, rng)
        return GilbertElliottLoss(self.ge_p, self.ge_r, self.ge_k, self.ge_h, rng)


def parse_value_range(text: str):
    """``"auto"`` or ``"lo,hi"`` -> ``"auto"`` or ``(lo, hi)``."""
    if text == "auto":
        return "auto"
    try:
        lo, hi = (float(v) for v in str(text).split(","))
    except ValueError as exc:
        raise ChannelConfigError(f"value_range must be 'auto' or 'lo,hi', got {text!r}") from exc
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
        raise ChannelConfigError(f"value_range needs finite lo <= hi, got {text!r}")
    return (lo, hi)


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
        return self.n_lost == 0


class PacketStream:
    """Fragmentation + fragment loss + reassembly for one stream (one sender's topic)."""

    def __init__(self, cfg: ChannelConfig, rng: np.random.Generator):
        self.mtu = int(cfg.mtu)
        self.model = cfg.loss_model_for(rng)
        # always "mark": the link decides itself whether a partial message is delivered
        self.reassembler = Reassembler(policy="mark")

    def transmit(self, payload: bytes, message_id: int) -> Transmission:
        """Send one serialized message through fragmentation, loss and reassembly."""
        mid = int(message_id) & 0xFFFFFFFF
        frags = fragment(payload, mid, self.mtu)
        lost = self.model.lost(len(frags))
        for buf, gone in zip(frags, lost):
            if not gone:
                self.reassembler.add(buf)
        got = self.reassembler.pop(mid)
        n = len(payload)
        wire = sum(len(b) for b in frags)
        if got is None:   # not one fragment arrived: the receiver never heard of the message
            return Transmission(n, len(frags), len(frags), wire, None, [(0, n)] if n else [])
        return Transmission(n, len(frags), int(lost.sum()), wire, got.payload, list(got.missing))


class LinkScheduler:
    """A serialising radio with a one-way delay: when does a message of n bytes arrive?

    The core's :class:`TokenBucket` with an empty bucket (no burst: every byte waits for the
    line rate) and :class:`Delay`; messages queue FIFO behind each other."""

    def __init__(self, cfg: ChannelConfig):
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
