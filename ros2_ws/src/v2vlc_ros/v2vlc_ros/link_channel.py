"""The V2V link's channel model, ROS-free: what happens to a message between two vehicles.

Applied on the receive side of the Zenoh link (``zenoh_link``): the whole serialized message
crosses Zenoh intact, and this model then decides, per message, which bytes were lost and when
the message would have arrived on a real radio. Modes:

* ``ideal``    - delivered unchanged (bit-exact CDR bytes).
* ``lossy`` / ``ch_lossy`` - the paper's feature corruption (``v2vlc_core.channel.corruption``)
  applied to the decoded tensor of a FeatureMap; done by the link, this module only holds the
  configuration.
* ``packet``   - the serialized message is cut into ``mtu``-byte fragments (sequence-numbered,
  so the receiver knows which byte ranges are missing); each fragment is lost per a Bernoulli
  (``per``) or Gilbert-Elliott (``ge_p, ge_r, ge_k, ge_h``) model whose state persists across
  the messages of one stream. :meth:`PacketChannel.transmit` returns the lost byte ranges.

Every mode also has a one-way ``delay_ms`` and an optional ``bandwidth_mbps`` cap
(:class:`LinkScheduler`: a serialising radio; fragment headers and lost fragments cost air
time too; a message that would wait longer than ``max_backlog_s`` is dropped).

Randomness only from an explicit ``numpy.random.Generator``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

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
    mtu: int = 1400                    # payload bytes per fragment
    fragment_overhead: int = 28        # header bytes per fragment (air time only)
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
        if self.mtu < 16:
            raise ChannelConfigError(f"mtu must be >= 16 bytes, got {self.mtu}")
        for name in ("delay_ms", "bandwidth_mbps", "max_backlog_s", "fragment_overhead"):
            if float(getattr(self, name)) < 0:
                raise ChannelConfigError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.value_range != "auto":
            parse_value_range(self.value_range)
        return self

    def mean_fragment_loss(self) -> float:
        """The configured long-run fragment loss rate."""
        if self.loss_model == "bernoulli":
            return float(self.per)
        s = self.ge_p + self.ge_r
        if s == 0:
            return 1.0 - self.ge_k
        return self.ge_p / s * (1.0 - self.ge_h) + self.ge_r / s * (1.0 - self.ge_k)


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


class BernoulliLoss:
    """Independent fragment loss with probability ``per``."""

    def __init__(self, per: float, rng: np.random.Generator):
        self.per = float(per)
        self.rng = rng

    def draw(self, n: int) -> np.ndarray:
        """Lost mask for the next ``n`` fragments."""
        return self.rng.random(n) < self.per


class GilbertElliottLoss:
    """Two-state Markov fragment loss; the state carries over between calls (one stream)."""

    def __init__(self, p: float, r: float, k: float, h: float, rng: np.random.Generator):
        self.p, self.r, self.k, self.h = float(p), float(r), float(k), float(h)
        self.rng = rng
        s = self.p + self.r
        # start in the stationary distribution so short runs are unbiased
        self.bad = bool(rng.random() < (self.p / s if s > 0 else 0.0))

    def draw(self, n: int) -> np.ndarray:
        u_loss = self.rng.random(n)
        u_move = self.rng.random(n)
        lost = np.empty(n, dtype=bool)
        bad = self.bad
        # a Python loop: n is at most a few thousand fragments per message
        for i in range(n):
            lost[i] = u_loss[i] >= (self.h if bad else self.k)
            bad = (u_move[i] >= self.r) if bad else (u_move[i] < self.p)
        self.bad = bad
        return lost


def lost_ranges_from_mask(lost: np.ndarray, mtu: int, nbytes: int) -> list[tuple[int, int]]:
    """Merged ``[start, end)`` byte ranges of the lost fragments of an ``nbytes`` message."""
    out: list[tuple[int, int]] = []
    idx = np.flatnonzero(lost)
    for i in idx:
        s, e = int(i) * mtu, min((int(i) + 1) * mtu, nbytes)
        if out and out[-1][1] == s:
            out[-1] = (out[-1][0], e)
        else:
            out.append((s, e))
    return out


@dataclass
class Transmission:
    """What the packet channel did to one message."""

    nbytes: int
    n_fragments: int
    n_lost: int
    lost_ranges: list[tuple[int, int]] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        return self.n_lost == 0


class PacketChannel:
    """Fragmentation + fragment loss for one stream (one sender's topic)."""

    def __init__(self, cfg: ChannelConfig, rng: np.random.Generator):
        self.cfg = cfg
        if cfg.loss_model == "bernoulli":
            self.model = BernoulliLoss(cfg.per, rng)
        else:
            self.model = GilbertElliottLoss(cfg.ge_p, cfg.ge_r, cfg.ge_k, cfg.ge_h, rng)

    def transmit(self, nbytes: int) -> Transmission:
        """Cut ``nbytes`` into fragments, draw their losses, return the lost byte ranges."""
        n = max(1, math.ceil(nbytes / self.cfg.mtu))
        lost = self.model.draw(n)
        return Transmission(nbytes, n, int(lost.sum()), lost_ranges_from_mask(lost, self.cfg.mtu, nbytes))


def ranges_inside(ranges, lo: int, hi: int) -> bool:
    """True when every ``[s, e)`` range lies within ``[lo, hi)``."""
    return all(lo <= s and e <= hi for s, e in ranges)


class LinkScheduler:
    """A serialising radio with a one-way delay: when does a message of n bytes arrive?"""

    def __init__(self, cfg: ChannelConfig):
        self.delay_s = cfg.delay_ms / 1000.0
        self.rate_bps = cfg.bandwidth_mbps * 1e6
        self.max_backlog_s = cfg.max_backlog_s
        self.busy_until = 0.0

    def schedule(self, now: float, wire_bytes: int) -> float | None:
        """Delivery time (same clock as ``now``) or None when the backlog limit drops it."""
        if self.rate_bps <= 0:
            return now + self.delay_s
        start = max(now, self.busy_until)
        if start - now > self.max_backlog_s:
            return None
        self.busy_until = start + wire_bytes * 8.0 / self.rate_bps
        return self.busy_until + self.delay_s


def wire_bytes(cfg: ChannelConfig, nbytes: int) -> int:
    """Bytes on air for a message of ``nbytes`` (fragment headers included in packet mode)."""
    if cfg.mode != "packet":
        return nbytes
    return nbytes + max(1, math.ceil(nbytes / cfg.mtu)) * cfg.fragment_overhead
