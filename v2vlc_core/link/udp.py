"""Best-effort V2V datagrams: the radio path of the link when vehicles are hosts.

Each message of a channel topic (the FeatureMap) is cut into ``channel.packet`` fragments - the
one fragmentation and reassembly code, shared with the link's simulated packet channel - and
each fragment travels as its own UDP datagram, no retransmission, as a broadcast radio does
(802.11p / C-V2X sidelink). ``docs/NETWORK.md`` has the measurement that chose plain UDP over
Zenoh's UDP transport.

Datagram layout (little-endian): ``"VL"``, version u8, key length u8, seq u64, send time u64 (ns,
sender's wall clock), the key (``<prefix>/<sender>/<topic>`` as the Zenoh keys, UTF-8), then one
fragment (its own header and crc32; the fragments of the message's envelope sent twice with
``copies=2``, ``channel.packet.fragment``). The receiver (:class:`Collector`) hands a message out
once all its fragments are in, once the final datagram its sender sent of it (``FLAG_LAST``) or
the sender's next message arrives, once no datagram of it came for ``gap_s`` (a sender sends a
message's datagrams back to back: the rest was lost), or ``deadline_s`` after its first fragment -
with the missing byte ranges (:class:`~v2vlc_core.channel.link.Transmission`), and bounds what it
holds: streams, messages per stream, message size, bytes held together.
"""

from __future__ import annotations

import socket
import struct
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

from ..channel.link import Transmission
from ..channel.packet import PacketError, Reassembler, fragment, parse_fragment

PREFIX = struct.Struct("<2sBBQQ")
MAGIC, VERSION = b"VL", 1
MAX_KEY_BYTES = 255


@dataclass
class Received:
    """A message out of the :class:`Collector`: its key, seq, send time and what arrived."""

    key: str
    seq: int
    t_send_ns: int
    tx: Transmission


def datagrams(key: str, seq: int, t_send_ns: int, payload: bytes, mtu: int, envelope: tuple[int, int] = (0, 0),
              copies: int = 1) -> list[bytes]:
    """The datagrams of one message in send order, each at most ``mtu`` bytes (``envelope`` and
    ``copies``: ``channel.packet.fragment``)."""
    k = key.encode()
    if len(k) > MAX_KEY_BYTES:
        raise PacketError(f"udp: key of {len(k)} bytes (max {MAX_KEY_BYTES})", "bad_key")
    head = PREFIX.pack(MAGIC, VERSION, len(k), int(seq), int(t_send_ns)) + k
    return [head + f for f in fragment(payload, int(seq) & 0xFFFFFFFF, mtu - len(head), envelope, copies)]


def parse_datagram(buf: bytes) -> tuple[str, int, int, bytes]:
    """``(key, seq, send time ns, fragment bytes)``; PacketError (with a reason) when malformed."""
    if len(buf) < PREFIX.size:
        raise PacketError("udp: datagram shorter than its prefix", "short")
    magic, version, klen, seq, t_send = PREFIX.unpack_from(buf, 0)
    if magic != MAGIC or version != VERSION:
        raise PacketError("udp: not a v2vlc datagram", "bad_magic")
    end = PREFIX.size + klen
    if len(buf) < end:
        raise PacketError("udp: datagram shorter than its key", "short")
    try:
        key = bytes(buf[PREFIX.size:end]).decode()
    except UnicodeDecodeError:
        raise PacketError("udp: key is not UTF-8", "bad_key") from None
    return key, seq, t_send, bytes(buf[end:])


class _Pending:
    def __init__(self, seq: int, t_send: int, first: float, mtu_hint: int, size: int):
        self.seq, self.t_send, self.first, self.mtu_hint, self.size = seq, t_send, first, mtu_hint, size
        self.latest = first   # when its latest datagram came
        self.wire = 0


class Collector:
    """Reassembles the messages of every stream (one key) from datagrams in any order.

    ``add(datagram, now)`` returns the messages it completed; ``expire(now)`` those whose
    ``deadline_s`` passed or that got no datagram for ``gap_s`` (with their missing ranges). At
    most ``max_streams`` keys and ``max_pending`` messages per key are held (the oldest goes out early; a new key takes the
    place of the longest-idle key with nothing pending, so junk keys cannot lock a sender out),
    messages of at most
    ``max_message_bytes`` and of at most ``max_held_bytes`` together (their declared lengths are
    allocated at their first fragment); what does not fit is counted in ``rejected`` by reason
    (``inconsistent``: a fragment whose message id is not its datagram's seq).
    """

    def __init__(self, deadline_s: float = 0.25, max_streams: int = 64, max_pending: int = 4,
                 max_message_bytes: int = 16 * 1024 * 1024, max_held_bytes: int = 64 * 1024 * 1024,
                 gap_s: float | None = None):
        self.deadline_s = float(deadline_s)
        self.gap_s = self.deadline_s if gap_s is None else float(gap_s)
        self.max_streams, self.max_pending = int(max_streams), int(max_pending)
        self.max_message_bytes, self.max_held_bytes = int(max_message_bytes), int(max_held_bytes)
        self.streams: dict[str, tuple[Reassembler, dict[int, _Pending]]] = {}
        self.handed_out: dict[str, int] = {}   # per key: the highest seq handed out
        self.last_seen: dict[str, float] = {}  # per key: when its last datagram came
        self.completed: dict[str, int] = {}   # per key: the latest seq handed out complete
        self.redundant = 0   # envelope copies that came after their message went out complete
        self.evicted = 0   # idle streams forgotten to make room for a new key
        self.held = 0   # declared bytes of the pending messages
        self.rejected: Counter = Counter()

    def add(self, buf: bytes, now: float) -> list[Received]:
        """Offer one datagram."""
        try:
            key, seq, t_send, frag = parse_datagram(buf)
            f = parse_fragment(frag)
        except PacketError as exc:
            self.rejected[exc.reason] += 1
            return []
        stream = self.streams.get(key)
        if stream is None:
            if len(self.streams) >= self.max_streams and not self._evict_idle():
                self.rejected["too_many_streams"] += 1
                return []
            stream = self.streams[key] = (Reassembler("mark", self.max_message_bytes), {})
        self.last_seen[key] = now
        reasm, pending = stream
        mid = seq & 0xFFFFFFFF
        if f.message_id != mid:   # the reassembler keys on the fragment's id, the pending list on seq
            self.rejected["inconsistent"] += 1
            return []
        if mid not in pending and seq <= self.handed_out.get(key, -1):
            if seq == self.completed.get(key):   # an envelope copy of a message that went out whole
                self.redundant += 1
            else:
                self.rejected["late"] += 1   # its message already went out (incomplete)
            return []
        if mid not in pending and f.total_length <= self.max_message_bytes \
                and self.held + f.total_length > self.max_held_bytes:
            self.rejected["over_budget"] += 1
            return []
        reason = reasm.store(f)
        if reason == "duplicate" and mid in pending:   # an envelope copy: expected, and may end it
            p = pending[mid]
            p.wire, p.latest = p.wire + len(buf), now
            return [self._pop(key, mid)] if f.last else []
        if reason is not None:
            self.rejected[reason] += 1
            return []
        p = pending.get(mid)
        out = []
        if p is None:
            # a sender sends its messages one after the other: a newer one has begun, so every
            # older one of the stream is over (what is still missing of it was lost)
            out += [self._pop(key, m) for m in sorted(pending, key=lambda m: pending[m].seq) if pending[m].seq < seq]
            p = pending[mid] = _Pending(seq, t_send, now, len(buf), f.total_length)
            self.held += f.total_length
            while len(pending) > self.max_pending:   # a flood of new ids: the oldest goes out now
                out.append(self._pop(key, min(pending, key=lambda m: pending[m].first)))
        p.wire, p.latest = p.wire + len(buf), now
        # complete, or the final datagram sent of it is in (one path keeps a sender's datagrams
        # in order: what is still missing was lost, and a straggler would be counted late); the
        # copies that come after it went out complete are counted in ``redundant``
        if reasm.missing_ranges(mid) == [] or f.last:
            out.append(self._pop(key, mid))
        return out

    def _evict_idle(self) -> bool:
        """Forget the longest-idle stream with no message pending; False when every stream has one."""
        idle = [k for k, (_, pending) in self.streams.items() if not pending]
        if not idle:
            return False
        key = min(idle, key=lambda k: self.last_seen.get(k, 0.0))
        del self.streams[key]
        self.handed_out.pop(key, None)
        self.completed.pop(key, None)
        self.last_seen.pop(key, None)
        self.evicted += 1
        return True

    def expire(self, now: float) -> list[Received]:
        """The messages whose deadline has passed, or whose datagrams stopped ``gap_s`` ago, incomplete."""
        due = [(key, mid) for key, (_, pending) in self.streams.items()
               for mid, p in pending.items() if now - p.first >= self.deadline_s or now - p.latest >= self.gap_s]
        return [self._pop(key, mid) for key, mid in due]

    def _pop(self, key: str, mid: int) -> Received:
        reasm, pending = self.streams[key]
        p = pending.pop(mid)
        got = reasm.pop(mid)
        self.held -= p.size
        self.handed_out[key] = max(self.handed_out.get(key, -1), p.seq)
        lost = got.n_fragments - got.n_received
        if not lost:
            self.completed[key] = p.seq
        return Received(key, p.seq, p.t_send, Transmission(len(got.payload), got.n_fragments, lost,
                                                           p.wire + lost * p.mtu_hint, got.payload,
                                                           list(got.missing)))


def parse_endpoint(text: str) -> tuple[str, int]:
    """``"10.77.0.1:7448"`` -> ``("10.77.0.1", 7448)``; ValueError when malformed."""
    host, sep, port = str(text).rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) < 65536:   # 0: any (bind)
        raise ValueError(f"UDP endpoint must be ADDRESS:PORT, got {text!r}")
    return host, int(port)


class UdpSender:
    """Sends each message's datagrams to every destination (best effort: a full socket buffer
    or an unreachable peer drops datagrams, counted in ``send_errors``)."""

    def __init__(self, destinations, mtu: int, copies: int = 1):
        self.destinations = [parse_endpoint(d) for d in destinations]
        self.mtu, self.copies = int(mtu), int(copies)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 << 20)
        self.send_errors = 0

    def send(self, key: str, seq: int, t_send_ns: int, payload: bytes, envelope: tuple[int, int] = (0, 0)) -> int:
        """Send one message (its ``envelope``'s fragments ``copies`` times); returns the bytes put
        on the wire."""
        wire = 0
        for d in datagrams(key, seq, t_send_ns, payload, self.mtu, envelope, self.copies):
            for dest in self.destinations:
                try:
                    self.sock.sendto(d, dest)
                    wire += len(d)
                except OSError:
                    self.send_errors += 1
        return wire

    def close(self) -> None:
        self.sock.close()


class UdpReceiver:
    """One thread reading datagrams on ``endpoint`` into a :class:`Collector`; every message it
    hands out goes to ``on_message(received, t_recv_ns)``."""

    def __init__(self, endpoint: str, on_message: Callable[[Received, int], None], deadline_s: float = 0.25,
                 poll_s: float = 0.005, gap_s: float | None = None):
        self.collector = Collector(deadline_s, gap_s=gap_s)
        self.on_message, self.poll_s = on_message, float(poll_s)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        self.sock.bind(parse_endpoint(endpoint))
        self.sock.settimeout(self.poll_s)
        self.stop = threading.Event()
        self.datagrams = 0
        self.thread = threading.Thread(target=self._run, name="v2v_link_udp", daemon=True)

    def start(self) -> None:
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            try:
                buf = self.sock.recv(65535)
            except TimeoutError:
                buf = None
            except OSError:
                if self.stop.is_set():
                    return
                continue
            now = time.monotonic()
            done = []
            if buf is not None:
                self.datagrams += 1
                done = self.collector.add(buf, now)
            done += self.collector.expire(now)
            for r in done:
                self.on_message(r, time.time_ns())

    def close(self, timeout: float = 2.0) -> None:
        """Stop the thread and close the socket."""
        self.stop.set()
        if self.thread.is_alive():
            self.thread.join(timeout=timeout)
        self.sock.close()
