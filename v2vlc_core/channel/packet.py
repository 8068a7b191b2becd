"""Packet-level V2V channel (numpy; beyond the paper): fragmentation, fragment loss
(Bernoulli / Gilbert-Elliott), reassembly with missing byte ranges, delay and a token-bucket
bandwidth cap. Used by the runtime's packet-drop channel; everything is pure or explicitly
stateful with explicit time and an explicit ``numpy.random.Generator``.

Fragment wire layout (little-endian, ``struct`` format ``"<2sBBIHHIIHI"``, 26 bytes), followed
by ``payload_len`` payload bytes:

====== ============ ===== =========================================================
offset field        type  meaning
====== ============ ===== =========================================================
0      magic        2s    ``b"VF"``
2      version      u8    1
3      flags        u8    bit 0 ``FLAG_LAST``: the final fragment sent of the message; others 0
4      message_id   u32   sender-chosen id of the message (e.g. a sequence number)
8      index        u16   fragment index, 0 .. count-1
10     count        u16   number of fragments of the message (>= 1)
12     offset       u32   byte offset of this fragment's payload in the message
16     total_length u32   length of the whole message in bytes
20     payload_len  u16   bytes of payload that follow the header
22     crc32        u32   zlib.crc32 of header bytes 0..21 and the payload
====== ============ ===== =========================================================

So one message is at most 65535 fragments and 4 GiB; a fragment is at most ``mtu`` bytes.

Envelope copies: the bytes of a message that a receiver cannot do without (a FeatureMap's fields
before and after its data: ids, shape, codec, pose, digests) are its envelope. With ``copies=2``
the fragments holding envelope bytes are sent twice - the tail's copies first, the head's last,
away from their originals so that one burst rarely takes both - so a message is lost whole only
when both copies of one envelope fragment are lost; a lost data fragment only erases its bytes.
"""

from __future__ import annotations

import math
import zlib
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from v2vlc_core.channel.wire import CRC as _CRC
from v2vlc_core.channel.wire import (  # noqa: F401
    DEFAULT_MTU,
    FLAG_LAST,
    HEADER_SIZE,
    MAGIC,
    MAX_FRAGMENTS,
    VERSION,
)
from v2vlc_core.channel.wire import HEAD as _HEAD
from v2vlc_core.errors import V2VLCError


class PacketError(V2VLCError):
    """A fragment or a packet-channel parameter is malformed; ``reason`` is a short tag."""

    def __init__(self, message: str, reason: str = "invalid"):
        super().__init__(message)
        self.reason = reason


# --------------------------------------------------------------------------- fragmentation

@dataclass(frozen=True)
class Fragment:
    """A parsed fragment."""

    message_id: int
    index: int
    count: int
    offset: int
    total_length: int
    payload: bytes
    flags: int = 0

    @property
    def last(self) -> bool:
        """The final fragment its sender sends of the message (:data:`FLAG_LAST`)."""
        return bool(self.flags & FLAG_LAST)


def envelope_indices(count: int, chunk: int, total: int, envelope: tuple[int, int]) -> tuple[list, list]:
    """(head, tail): the indices of the fragments (``chunk`` payload bytes each) that hold the
    first ``envelope[0]`` / the last ``envelope[1]`` bytes of a ``total``-byte message."""
    head_bytes, tail_bytes = (max(0, int(v)) for v in envelope)
    head = list(range(min(count, math.ceil(min(head_bytes, total) / chunk)))) if head_bytes else []
    tail = list(range(max(0, (total - tail_bytes) // chunk), count)) if tail_bytes else []
    if total == 0 and (head_bytes or tail_bytes):
        head = [0]
    return head, [i for i in tail if i not in head]


def fragment(message: bytes, message_id: int, mtu: int = DEFAULT_MTU, envelope: tuple[int, int] = (0, 0),
             copies: int = 1) -> list[bytes]:
    """Cut a serialized message into fragments of at most ``mtu`` bytes (header included), in
    send order; the last one carries :data:`FLAG_LAST`.

    With ``copies=2`` the fragments of the message's ``envelope`` (its first ``envelope[0]`` and
    last ``envelope[1]`` bytes, see the module doc) are sent a second time: the tail's copies
    before the message, the head's after it. An empty message gives one fragment with no
    payload. Raises :class:`PacketError` when ``mtu`` leaves no room for payload, the message
    needs more than 65535 fragments, or ``copies`` is not 1 or 2.
    """
    message = bytes(message)
    if not isinstance(mtu, (int, np.integer)) or mtu <= HEADER_SIZE:
        raise PacketError(f"packet: mtu must be an int > {HEADER_SIZE} (header size), got {mtu!r}", "bad_mtu")
    if not (0 <= int(message_id) <= 0xFFFFFFFF):
        raise PacketError(f"packet: message_id must fit in 32 bits, got {message_id}", "bad_id")
    chunk = min(int(mtu) - HEADER_SIZE, 0xFFFF)
    total = len(message)
    if total > 0xFFFFFFFF:
        raise PacketError(f"packet: a message of {total} bytes exceeds the 4 GiB limit", "too_large")
    count = max(1, math.ceil(total / chunk))
    if count > MAX_FRAGMENTS:
        raise PacketError(f"packet: {total} bytes at mtu {mtu} need {count} fragments (max {MAX_FRAGMENTS})",
                          "too_large")
    if copies not in (1, 2):
        raise PacketError(f"packet: copies must be 1 or 2, got {copies!r}", "bad_param")
    order = list(range(count))
    if copies == 2:
        head_idx, tail_idx = envelope_indices(count, chunk, total, envelope)
        order = tail_idx + order + head_idx
    out = []
    for n, i in enumerate(order):
        off = i * chunk
        body = message[off:off + chunk]
        flags = FLAG_LAST if n == len(order) - 1 else 0
        head = _HEAD.pack(MAGIC, VERSION, flags, int(message_id), i, count, off, total, len(body))
        out.append(head + _CRC.pack(zlib.crc32(body, zlib.crc32(head))) + body)
    return out


def parse_fragment(buf: bytes) -> Fragment:
    """Parse and validate one fragment; raises :class:`PacketError` with a ``reason`` tag
    (``short``, ``bad_magic``, ``bad_version``, ``bad_length``, ``bad_crc``, ``bad_index``,
    ``bad_range``)."""
    buf = bytes(buf)
    if len(buf) < HEADER_SIZE:
        raise PacketError(f"packet: fragment of {len(buf)} bytes is shorter than the header", "short")
    magic, version, flags, mid, index, count, off, total, plen = _HEAD.unpack_from(buf, 0)
    if magic != MAGIC:
        raise PacketError(f"packet: bad magic {magic!r}", "bad_magic")
    if version != VERSION:
        raise PacketError(f"packet: unsupported version {version}", "bad_version")
    if plen != len(buf) - HEADER_SIZE:
        raise PacketError(f"packet: header says {plen} payload bytes, fragment has {len(buf) - HEADER_SIZE}",
                          "bad_length")
    (crc,) = _CRC.unpack_from(buf, _HEAD.size)
    body = buf[HEADER_SIZE:]
    if zlib.crc32(body, zlib.crc32(buf[:_HEAD.size])) != crc:
        raise PacketError("packet: crc32 mismatch", "bad_crc")
    if count == 0 or index >= count:
        raise PacketError(f"packet: fragment index {index} of count {count}", "bad_index")
    if off + plen > total:
        raise PacketError(f"packet: bytes [{off}, {off + plen}) beyond message length {total}", "bad_range")
    return Fragment(mid, index, count, off, total, body, flags)


# --------------------------------------------------------------------------- reassembly

@dataclass
class ReassembledMessage:
    """A message out of the reassembler: ``payload`` has missing regions zero-filled and
    ``missing`` lists them as sorted, merged ``(start, end)`` byte ranges."""

    message_id: int
    payload: bytes
    missing: list[tuple[int, int]]
    n_fragments: int
    n_received: int

    @property
    def complete(self) -> bool:
        return not self.missing


@dataclass
class _Partial:
    count: int
    total: int
    buf: bytearray
    spans: dict = field(default_factory=dict)  # index -> (start, end)


class Reassembler:
    """Collects fragments (any order; duplicates ignored; malformed ones rejected and counted
    by reason in ``rejected``) and hands out messages with :meth:`pop`.

    policy ``"mark"``: an incomplete message is returned with its missing ranges;
    ``"drop"``: an incomplete message is discarded (``pop`` returns None).
    """

    def __init__(self, policy: str = "mark", max_message_bytes: int = 64 * 1024 * 1024):
        if policy not in ("mark", "drop"):
            raise PacketError(f"packet: reassembly policy must be 'mark' or 'drop', got {policy!r}", "bad_policy")
        self.policy = policy
        self.max_message_bytes = int(max_message_bytes)
        self.rejected: Counter = Counter()
        self.duplicates = 0
        self.accepted = 0
        self.dropped = 0
        self._msgs: dict[int, _Partial] = {}

    def add(self, buf: bytes) -> bool:
        """Offer one received fragment; True when it was stored."""
        try:
            f = parse_fragment(buf)
        except PacketError as exc:
            self.rejected[exc.reason] += 1
            return False
        return self.store(f) is None

    def store(self, f: Fragment) -> str | None:
        """Store an already parsed fragment; None when stored, else why not (``too_large``,
        ``inconsistent``, ``duplicate``; counted here too)."""
        m = self._msgs.get(f.message_id)
        if m is None:
            if f.total_length > self.max_message_bytes:
                self.rejected["too_large"] += 1
                return "too_large"
            m = _Partial(f.count, f.total_length, bytearray(f.total_length))
            self._msgs[f.message_id] = m
        elif m.count != f.count or m.total != f.total_length:
            self.rejected["inconsistent"] += 1
            return "inconsistent"
        if f.index in m.spans:
            self.duplicates += 1
            return "duplicate"
        m.buf[f.offset:f.offset + len(f.payload)] = f.payload
        m.spans[f.index] = (f.offset, f.offset + len(f.payload))
        self.accepted += 1
        return None

    def pending(self) -> list[int]:
        """Ids of messages with at least one fragment stored and not yet popped."""
        return list(self._msgs)

    def missing_ranges(self, message_id: int) -> list[tuple[int, int]] | None:
        """Missing ``[start, end)`` byte ranges so far, or None for an unknown id."""
        m = self._msgs.get(message_id)
        return None if m is None else _complement(sorted(m.spans.values()), m.total)

    def pop(self, message_id: int) -> ReassembledMessage | None:
        """Remove a message and return it (per policy), or None when unknown / dropped.

        A message none of whose fragments arrived is unknown here: the caller treats it as lost.
        """
        m = self._msgs.pop(message_id, None)
        if m is None:
            return None
        missing = _complement(sorted(m.spans.values()), m.total)
        if missing and self.policy == "drop":
            self.dropped += 1
            return None
        return ReassembledMessage(message_id, bytes(m.buf), missing, m.count, len(m.spans))


def _complement(spans: list[tuple[int, int]], total: int) -> list[tuple[int, int]]:
    """[0, total) minus the union of sorted spans, as merged ranges."""
    out, cur = [], 0
    for s, e in spans:
        if s > cur:
            out.append((cur, s))
        cur = max(cur, e)
    if cur < total:
        out.append((cur, total))
    return out


# --------------------------------------------------------------------------- loss models

def _check_prob(v, name: str) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError) as exc:
        raise PacketError(f"packet: {name} must be a probability, got {v!r}", "bad_param") from exc
    if not (0.0 <= f <= 1.0):
        raise PacketError(f"packet: {name} must be in [0, 1], got {f}", "bad_param")
    return f


def _check_rng(rng) -> np.random.Generator:
    if not isinstance(rng, np.random.Generator):
        raise PacketError(f"packet: an explicit numpy.random.Generator is required, got {type(rng).__name__}",
                          "bad_param")
    return rng


class BernoulliLoss:
    """Independent fragment loss with probability ``per`` (packet error rate)."""

    def __init__(self, per: float, rng: np.random.Generator):
        self.per = _check_prob(per, "per")
        self.rng = _check_rng(rng)

    def lost(self, n: int) -> np.ndarray:
        """(n,) bool: True where the fragment is lost."""
        return self.rng.random(int(n)) < self.per

    def mean_loss(self) -> float:
        return self.per

    def mean_burst_length(self) -> float:
        """Mean length of a run of consecutive losses: 1 / (1 - per) (0 when per = 0)."""
        if self.per == 0.0:
            return 0.0
        return math.inf if self.per == 1.0 else 1.0 / (1.0 - self.per)


class GilbertElliottLoss:
    """Two-state Markov (good/bad) fragment loss, state kept across :meth:`lost` calls.

    Each fragment sees the current state: lost with probability ``1 - k_good`` in good and
    ``1 - h_bad`` in bad; then the state moves good->bad with ``p_gb``, bad->good with ``r_bg``.
    The initial state is drawn from the stationary distribution unless ``start_bad`` is given.
    The classic Gilbert model is ``k_good = 1, h_bad = 0`` (mean burst length 1 / r_bg).
    """

    def __init__(self, p_gb: float, r_bg: float, k_good: float = 1.0, h_bad: float = 0.0,
                 rng: np.random.Generator | None = None, start_bad: bool | None = None):
        self.p = _check_prob(p_gb, "p_gb")
        self.r = _check_prob(r_bg, "r_bg")
        self.k = _check_prob(k_good, "k_good")
        self.h = _check_prob(h_bad, "h_bad")
        self.rng = _check_rng(rng)
        if start_bad is None:
            start_bad = bool(self.rng.random() < self.stationary_bad())
        self._bad = bool(start_bad)
        self._left = self._sojourn(self._bad)  # steps left in the current state (may be inf)

    def stationary_bad(self) -> float:
        """Stationary probability of the bad state, p / (p + r) (0 if both are 0)."""
        s = self.p + self.r
        return 0.0 if s == 0 else self.p / s

    def _sojourn(self, bad: bool):
        q = self.r if bad else self.p
        return math.inf if q == 0.0 else int(self.rng.geometric(q))

    def states(self, n: int) -> np.ndarray:
        """Advance the chain n steps: (n,) bool, True where the channel is in the bad state."""
        n = int(n)
        out = np.empty(n, dtype=bool)
        pos = 0
        while pos < n:
            take = int(min(self._left, n - pos))
            out[pos:pos + take] = self._bad
            pos += take
            self._left -= take
            if pos >= n:
                break
            # current sojourn is over: draw a batch of alternating sojourns at once
            self._bad = not self._bad
            q1, q2 = (self.r, self.p) if self._bad else (self.p, self.r)
            if q1 == 0.0 or q2 == 0.0:
                self._left = self._sojourn(self._bad)
                continue
            rem = n - pos
            m = int(rem / (1.0 / q1 + 1.0 / q2)) + 8
            lens = np.empty(2 * m, dtype=np.int64)
            lens[0::2] = self.rng.geometric(q1, m)
            lens[1::2] = self.rng.geometric(q2, m)
            st = np.zeros(2 * m, dtype=bool)
            st[0::2] = self._bad
            st[1::2] = not self._bad
            cum = np.cumsum(lens)
            if cum[-1] < rem:
                out[pos:pos + cum[-1]] = np.repeat(st, lens)
                pos += int(cum[-1])
                self._bad, self._left = bool(st[-1]), 0
                continue
            k = int(np.searchsorted(cum, rem))
            out[pos:] = np.repeat(st[:k + 1], lens[:k + 1])[:rem]
            self._bad, self._left = bool(st[k]), int(cum[k] - rem)
            pos = n
        return out

    def lost(self, n: int) -> np.ndarray:
        """(n,) bool: True where the fragment is lost."""
        bad = self.states(n)
        loss_p = np.where(bad, 1.0 - self.h, 1.0 - self.k)
        return self.rng.random(bad.shape[0]) < loss_p

    def _matrices(self):
        pi = np.array([1.0 - self.stationary_bad(), self.stationary_bad()])
        e = np.array([1.0 - self.k, 1.0 - self.h])
        t = np.array([[1.0 - self.p, self.p], [self.r, 1.0 - self.r]])
        return pi, e, t

    def mean_loss(self) -> float:
        """Stationary loss rate p/(p+r) (1-h) + r/(p+r) (1-k)."""
        pi, e, _ = self._matrices()
        return float(pi @ e)

    def mean_burst_length(self) -> float:
        """Exact mean length of a run of consecutive losses in the stationary chain:
        P(loss) / P(no loss, then loss). Equals 1 / r_bg for the Gilbert model (k=1, h=0)."""
        pi, e, t = self._matrices()
        p_loss = float(pi @ e)
        p_start = float((pi * (1.0 - e)) @ (t @ e))
        if p_loss == 0.0:
            return 0.0
        return math.inf if p_start == 0.0 else p_loss / p_start


# --------------------------------------------------------------------------- delay, bandwidth

class TokenBucket:
    """Bandwidth cap: tokens (bytes) refill at ``rate_bps / 8`` per second up to ``burst_bytes``.

    :meth:`send` returns when the last byte of an n-byte message has passed the shaper: at
    once if the bucket holds n tokens, otherwise after the shortfall has been earned at the
    line rate (a message larger than the bucket streams at the rate). Messages are FIFO: one
    offered before the previous finished starts when it finished. Time is explicit (seconds).
    """

    def __init__(self, rate_bps: float, burst_bytes: float, t0: float = 0.0):
        if not (float(rate_bps) > 0 and math.isfinite(float(rate_bps))):
            raise PacketError(f"packet: rate_bps must be a positive finite number, got {rate_bps!r}", "bad_param")
        if not (float(burst_bytes) >= 0):
            raise PacketError(f"packet: burst_bytes must be >= 0, got {burst_bytes!r}", "bad_param")
        self.rate = float(rate_bps) / 8.0  # bytes per second
        self.burst = float(burst_bytes)
        self._tokens = self.burst
        self._t = float(t0)

    def tokens_at(self, t: float) -> float:
        """Tokens available at time t (no state change)."""
        t = max(float(t), self._t)
        return min(self.burst, self._tokens + (t - self._t) * self.rate)

    def send(self, n_bytes: int, t: float) -> float:
        """Offer an n-byte message at time t; returns the time it has fully passed."""
        if n_bytes < 0:
            raise PacketError(f"packet: message size must be >= 0, got {n_bytes}", "bad_param")
        start = max(float(t), self._t)
        tokens = self.tokens_at(start)
        if n_bytes <= tokens:
            self._tokens, self._t = tokens - n_bytes, start
            return start
        done = start + (n_bytes - tokens) / self.rate
        self._tokens, self._t = 0.0, done
        return done


class Delay:
    """Propagation/processing delay: ``base_s`` plus uniform jitter in [0, ``jitter_s``)."""

    def __init__(self, base_s: float = 0.0, jitter_s: float = 0.0, rng: np.random.Generator | None = None):
        if base_s < 0 or jitter_s < 0:
            raise PacketError(f"packet: delay base/jitter must be >= 0, got {base_s}, {jitter_s}", "bad_param")
        if jitter_s > 0:
            _check_rng(rng)
        self.base_s, self.jitter_s, self.rng = float(base_s), float(jitter_s), rng

    def sample(self, n: int | None = None):
        """One delay (float) or an (n,) array of delays in seconds."""
        if self.jitter_s == 0:
            return self.base_s if n is None else np.full(int(n), self.base_s)
        j = self.rng.random() if n is None else self.rng.random(int(n))
        return self.base_s + self.jitter_s * j
