"""The V2V link's logic without ROS or Zenoh: its parameters, the key and attachment scheme, and
the receive pipeline (validation, the channel, the delivery queue, per-stream counters).

The node (``ros2_ws/.../zenoh_link.py``) declares the parameters of :class:`LinkConfig`, bridges
Zenoh and its ROS domain, and hands every received sample to a :class:`ReceiveWorker`. The CDR
<-> message step is the node's (:class:`MessageOps`), so this module never imports a message type.

Keys: ``<key_prefix>/<vehicle_id>/<topic>`` (topic without its leading slash), e.g.
``v2v/1/cav_1/feature``. Attachment: ``{"v": 1, "type": "pkg/msg/Type", "seq": n, "t": <send
time, ns>, "src": "1"}`` (JSON). Anything bad in a received sample is rejected and counted by
reason, never raised.
"""

from __future__ import annotations

import collections
import fnmatch
import heapq
import json
import math
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from v2vlc_core.channel.link import LinkScheduler, PacketStream, Transmission, corrupt_feature, stream_rng
from v2vlc_core.channel.spec import FEATURE_MODES, IDEAL, PACKET, ChannelConfigError, ChannelSpec
from v2vlc_core.graph.params import LinkParams, declaration
from v2vlc_core.link.udp import parse_endpoint
from v2vlc_core.msg_types import FEATURE_MAP
from v2vlc_core.runtime.hops import HopLog
from v2vlc_core.scenes.bag import cdr_header_stamp_ns

DTYPE_SIZES = {"float32": 4, "float16": 2, "uint8": 1}
LATENCY_WINDOW = 200   # per-stream latencies kept for the percentiles
MAX_COUNTED_SENDERS = 64   # overflow counted per sender id for at most this many ids
MAX_ATTACHMENT = 1024      # longest attachment parsed (bytes)


def topic_to_key(prefix: str, sender: str, topic: str) -> str:
    """``v2v`` + ``1`` + ``/cav_1/feature`` -> ``v2v/1/cav_1/feature``."""
    return f"{prefix}/{sender}/{topic.strip('/')}"


def key_to_sender_topic(prefix: str, key: str) -> tuple[str, str]:
    """Inverse of :func:`topic_to_key`; ValueError on a key outside the scheme."""
    parts = key.split("/")
    pre = prefix.split("/")
    if len(parts) < len(pre) + 2 or parts[: len(pre)] != pre:
        raise ValueError(f"key {key!r} is not {prefix}/<sender>/<topic>")
    return parts[len(pre)], "/" + "/".join(parts[len(pre) + 1:])


def parse_topic_spec(spec: str) -> tuple[str, str | None]:
    """``"/t=pkg/msg/T"`` -> (``"/t"``, ``"pkg/msg/T"``); ``"/t"`` -> (``"/t"``, None)."""
    topic, _, type_name = spec.partition("=")
    topic = "/" + topic.strip().strip("/")
    if topic == "/":
        raise ValueError(f"empty topic in {spec!r}")
    return topic, (type_name.strip() or None)


def make_attachment(type_name: str, seq: int, t_ns: int, sender: str) -> bytes:
    """The attachment of one sent sample."""
    return json.dumps({"v": 1, "type": type_name, "seq": seq, "t": t_ns, "src": sender}).encode()


def parse_attachment(raw: bytes, type_name: str) -> tuple[int, int]:
    """``(seq, send time ns)`` of a received attachment; ValueError when it is not one for ``type_name``
    (longer than :data:`MAX_ATTACHMENT` bytes, not JSON, too deeply nested, fields of the wrong type)."""
    try:
        if len(raw) > MAX_ATTACHMENT:   # ours are ~100 bytes; a long one is not parsed at all
            raise ValueError(len(raw))
        att = json.loads(raw.decode()) if raw else None
        if not isinstance(att, dict) or att.get("type") != type_name or not isinstance(att.get("seq"), int):
            raise ValueError(att)
        return att["seq"], int(att.get("t", 0))
    except (ValueError, UnicodeDecodeError, TypeError, RecursionError, OverflowError) as exc:   # "[[[..", "t": 1e400
        raise ValueError(f"bad attachment {raw[:80]!r}") from exc


def feature_check(msg) -> str | None:
    """Cheap consistency checks of a FeatureMap; returns a rejection reason or None."""
    shape = [int(s) for s in msg.shape]
    if msg.dtype not in DTYPE_SIZES:
        return "bad_dtype"
    if len(shape) != 3 or min(shape, default=0) <= 0:
        return "bad_shape"
    if msg.codec == "raw" and len(msg.data) != math.prod(shape) * DTYPE_SIZES[msg.dtype]:
        return "bad_size"
    return None


@dataclass(frozen=True)
class LinkConfig:
    """The link node's checked configuration, parsed from its parameters (``graph.params.LinkParams``;
    the channel's in ``channel``)."""

    vehicle_id: str
    key_prefix: str
    forward: tuple               # (topic, type name or None: looked up in the ROS graph)
    receive: tuple               # (topic pattern, type name); '*' a whole name chunk
    listen: tuple
    connect: tuple
    channel_types: frozenset
    channel: ChannelSpec
    diag_period: float
    stats_out: str
    queue_size: int
    udp_listen: str             # "ADDRESS:PORT": receive channel topics as datagrams here ("" = no)
    udp_send: tuple             # "ADDRESS:PORT"s: send forwarded channel topics as datagrams there
    udp_deadline_s: float       # a datagram message goes out this long after its first fragment
    udp_gap_s: float            # ... or this long after its latest one (the rest was lost)
    hops_out: str = ""          # the link's hop marks (runtime.hops), "" = none

    @classmethod
    def from_values(cls, vehicle_id, values: dict, channel: dict) -> LinkConfig:
        """Raw parameter values (names and defaults of ``graph.params.LinkParams``, the link's
        declared parameters; ``channel`` in ``spec.KEYS`` form) -> the checked configuration."""
        vid = "" if vehicle_id is None else str(vehicle_id)
        if not vid or "/" in vid or "*" in vid:
            raise ChannelConfigError(f"parameter vehicle_id must be a non-empty id without / or *, got {vid!r}")
        receive = []
        for spec in filter(None, values.get("receive", ())):
            topic, type_name = parse_topic_spec(spec)
            if type_name is None:
                raise ChannelConfigError(f"receive entry {spec!r} needs '=pkg/msg/Type'")
            if any("*" in c and c != "*" for c in topic.strip("/").split("/")):
                raise ChannelConfigError(f"receive topic {topic!r}: '*' must be a whole name chunk")
            receive.append((topic, type_name))
        v = {**declaration(LinkParams), **values}
        udp_send = tuple(e for e in v["udp_send"] if e)
        for e in (*udp_send, *([v["udp_listen"]] if v["udp_listen"] else [])):
            try:
                parse_endpoint(e)
            except ValueError as exc:
                raise ChannelConfigError(f"udp_listen / udp_send: {exc}") from None
        for name in ("udp_deadline_s", "udp_gap_s"):
            if not float(v[name]) > 0:
                raise ChannelConfigError(f"{name} must be > 0, got {v[name]}")
        return cls(vid, str(v["key_prefix"]).strip("/"),
                   tuple(parse_topic_spec(s) for s in v["forward"] if s), tuple(receive),
                   tuple(e for e in v["listen"] if e), tuple(e for e in v["connect"] if e),
                   frozenset(t for t in v["channel_types"] if t), ChannelSpec.from_values(channel),
                   float(v["diag_period"]), str(v["stats_out"]), int(v["queue_size"]),
                   str(v["udp_listen"]), udp_send, float(v["udp_deadline_s"]), float(v["udp_gap_s"]),
                   str(v["hops_out"]))


@dataclass
class MessageOps:
    """The CDR <-> message step the node supplies (the core never imports a message type)."""

    deserialize: Callable[[bytes, str], Any]     # (payload, type name) -> message
    serialize: Callable[[Any], bytes]
    data_offset: Callable[[Any], int]            # byte offset of msg.data[0] in serialize(msg)
    decode_feature: Callable[[Any], np.ndarray]  # FeatureMap -> (C, H, W)
    encode_feature: Callable[[Any, np.ndarray], None]


def message_envelope(ops: MessageOps, payload: bytes, type_name: str, msg=None,
                     on_unparsed=None) -> tuple[int, int]:
    """(head, tail): the bytes of a serialized message before and after its feature data - what a
    receiver cannot parse it without (``packet.fragment`` sends them ``envelope_copies`` times).
    A FeatureMap's fields around ``data``; any other message (or one that does not parse) is all
    envelope. ``msg``: the payload already deserialized; ``on_unparsed()``: called for a
    FeatureMap that does not parse (the caller counts it)."""
    if type_name == FEATURE_MAP:
        try:
            msg = ops.deserialize(payload, type_name) if msg is None else msg
            off = ops.data_offset(msg)
        except Exception:  # noqa: BLE001 - a message that does not parse is sent as it is, and counted
            if on_unparsed is not None:
                on_unparsed()
            return len(payload), 0
        return off, len(payload) - off - len(msg.data)
    return len(payload), 0


class Stream:
    """Per (sender, topic) receive state: counters and the channel's loss/scheduling state."""

    def __init__(self, cfg: ChannelSpec, rng: np.random.Generator):
        self.counts: dict[str, int] = defaultdict(int)
        self.latency_ms: list[float] = []
        self.packet = PacketStream(cfg, rng) if cfg.mode == PACKET else None
        self.sched = LinkScheduler(cfg)
        self.last_seq: int | None = None


@dataclass
class Delivery:
    """A received message the channel let through: publish ``data`` on ``topic`` at ``deliver_at``."""

    deliver_at: float
    topic: str
    data: bytes
    stream: Stream
    t_send: int   # sender's wall clock (ns), 0 when unknown
    t_recv: int = 0   # when it came out of the transport here (wall clock ns), 0 when unknown


class ReceivePipeline:
    """Validation, the channel and the counters of the link's receive side (thread-safe counters)."""

    def __init__(self, params: LinkConfig, ops: MessageOps, clock: Callable[[], float] = time.monotonic,
                 wall_ns: Callable[[], int] = time.time_ns, hops: HopLog | None = None):
        self.cfg = params.channel
        self.hops = hops if hops is not None else HopLog("")
        self.prefix = params.key_prefix
        self.receive = list(params.receive)
        self.channel_types = params.channel_types
        self.ops = ops
        self.clock, self.wall_ns = clock, wall_ns
        self.lock = threading.Lock()
        self.streams: dict[tuple[str, str], Stream] = {}
        self.rejected: dict[str, int] = defaultdict(int)   # by reason, all senders
        self.overflow = 0
        self.overflow_by_sender: dict[str, int] = defaultdict(int)

    def match(self, topic: str) -> str | None:
        """The type name of the first receive pattern ``topic`` matches (None: not received)."""
        for pattern, type_name in self.receive:
            if fnmatch.fnmatchcase(topic, pattern) and topic.count("/") == pattern.count("/"):
                return type_name
        return None

    def reject(self, reason: str, stream: Stream | None = None) -> None:
        """Count a rejected sample (and on its stream, when known)."""
        with self.lock:
            self.rejected[reason] += 1
            if stream is not None:
                stream.counts[f"rejected_{reason}"] += 1

    def count_overflow(self, sender: str = "?") -> None:
        """A sample the inbox could not take (its sender's queue full, or too many senders);
        counted per sender for at most :data:`MAX_COUNTED_SENDERS` ids (the rest together)."""
        with self.lock:
            self.overflow += 1
            key = sender if sender in self.overflow_by_sender or len(self.overflow_by_sender) < MAX_COUNTED_SENDERS \
                else "other"
            self.overflow_by_sender[key] += 1

    def _count(self, stream: Stream, **inc: int) -> None:
        with self.lock:
            for k, v in inc.items():
                stream.counts[k] += v

    def _stream(self, sender: str, topic: str) -> Stream:
        key = (sender, topic)
        with self.lock:  # stats() iterates the streams from the diagnostics timer thread
            if key not in self.streams:
                # one child generator per stream, from the seed and the stream's own name (not
                # the arrival order of the streams, which varies from run to run)
                self.streams[key] = Stream(self.cfg, stream_rng(self.cfg.seed, sender, topic))
            return self.streams[key]

    def received_item(self, r, t_recv_ns: int) -> tuple | None:
        """The :meth:`process` arguments of a message that came over the best-effort datagram
        path (``link.udp.Received``: what arrived, with its missing ranges), or None when its
        topic is not received here (counted)."""
        route = self._route(r.key)
        if route is None:
            return None
        sender, _, type_name = route
        return (r.key, r.tx.payload, make_attachment(type_name, r.seq, r.t_send_ns, sender), t_recv_ns, r.tx)

    def _route(self, key: str) -> tuple[str, str, str] | None:
        """(sender, topic, type name) of a sample's key; None when it is not one received here (counted)."""
        try:
            sender, topic = key_to_sender_topic(self.prefix, key)
        except ValueError:
            self.reject("bad_key")
            return None
        type_name = self.match(topic)
        if type_name is None:
            self.reject("unknown_topic")
            return None
        return sender, topic, type_name

    def process(self, key: str, payload: bytes, att_raw: bytes, t_recv_ns: int = 0,
                tx: Transmission | None = None) -> Delivery | None:
        """One received sample -> a :class:`Delivery`, or None (rejected or lost; counted).
        ``tx``: what a real best-effort transport delivered (fragments, missing ranges); then the
        simulated packet channel is not applied on top."""
        route = self._route(key)
        if route is None:
            return None
        sender, topic, type_name = route
        stream = self._stream(sender, topic)
        self._count(stream, received=1, bytes_in=len(payload))
        if tx is not None:
            self._count(stream, fragments=tx.n_fragments, fragments_lost=tx.n_lost)
        checked = self._validate(stream, sender, type_name, payload, att_raw,
                                 partial=tx is not None and not tx.complete)
        if checked is None:
            return None
        msg, seq, t_send = checked
        data, wire = self._channel(stream, msg, type_name, payload, seq, tx)
        if data is None:
            self._count(stream, lost=1)
            return None
        deliver_at = stream.sched.schedule(self.clock(), wire)
        if deliver_at is None:
            self._count(stream, lost=1, lost_backlog=1)
            return None
        return Delivery(deliver_at, topic, data, stream, t_send, int(t_recv_ns))

    def _validate(self, stream: Stream, sender: str, type_name: str, payload: bytes, att_raw: bytes,
                  partial: bool = False):
        """(message, seq, send time) of a well-formed sample; None when rejected (or, for a
        ``partial`` message whose lost bytes make it unreadable, lost)."""
        try:
            seq, t_send = parse_attachment(att_raw, type_name)
        except ValueError:
            self.reject("bad_attachment", stream)
            return None
        try:
            msg = self.ops.deserialize(payload, type_name)
        except Exception:  # noqa: BLE001 - any deserialisation failure is a malformed message
            if partial:   # the lost bytes hit the message's header: nothing to deliver
                self._count(stream, lost=1, lost_header=1)
            else:
                self.reject("malformed", stream)
            return None
        if type_name == FEATURE_MAP:
            reason = "sender_mismatch" if msg.sender_id != sender else feature_check(msg)
            if reason:
                self.reject(reason, stream)
                return None
        if stream.last_seq is not None and seq <= stream.last_seq:
            self._count(stream, out_of_order=1)
        stream.last_seq = seq
        return msg, seq, t_send

    def _channel(self, stream: Stream, msg, type_name: str, payload: bytes, seq: int,
                 tx: Transmission | None = None):
        """(bytes the receiver gets or None: lost, air time in bytes) under the channel; ``tx``:
        a real transport's delivery, whose losses stand for the packet channel's."""
        if tx is not None:
            if tx.complete:
                return payload, tx.wire_bytes
            return self._partial(msg, tx, type_name, stream), tx.wire_bytes
        if type_name not in self.channel_types or self.cfg.mode == IDEAL:
            return payload, len(payload)
        if self.cfg.mode in FEATURE_MODES:
            st = msg.header.stamp
            self.ops.encode_feature(msg, corrupt_feature(self.ops.decode_feature(msg), self.cfg, msg.sender_id,
                                                         st.sec, st.nanosec))
            return self.ops.serialize(msg), len(payload)
        tx = stream.packet.transmit(payload, seq, message_envelope(
            self.ops, payload, type_name, msg, on_unparsed=lambda: self._count(stream, envelope_unparsed=1)))
        self._count(stream, fragments=tx.n_fragments, fragments_lost=tx.n_lost)
        if tx.complete:
            return payload, tx.wire_bytes
        return self._partial(msg, tx, type_name, stream), tx.wire_bytes

    def _partial(self, msg, tx, type_name: str, stream: Stream) -> bytes | None:
        """A message with lost fragments: deliver what the receiver reassembled, its missing
        ranges marked in ``missing_ranges`` (relative to ``data``), or None (dropped)."""
        if self.cfg.partial == "drop" or type_name != FEATURE_MAP or tx.payload is None:
            return None
        off = self.ops.data_offset(msg)
        end = off + len(msg.data)
        if not all(off <= s and e <= end for s, e in tx.missing):
            # header or trailer bytes lost: the message cannot be parsed by a real receiver
            self._count(stream, lost_header=1)
            return None
        # the reassembled bytes (missing regions zero), parsed with the intact header/trailer
        msg.data = tx.payload[off:end]
        msg.missing_ranges = [v for s, e in tx.missing for v in (s - off, e - off)]
        self._count(stream, partial=1)
        return self.ops.serialize(msg)

    def delivered(self, d: Delivery) -> None:
        """Count a published delivery and its latency (sender's send time to now); its hop marks
        (out of the transport, republished) when it is a channel topic."""
        now = self.wall_ns()
        lat = (now - d.t_send) / 1e6 if d.t_send else float("nan")
        if d.t_recv:
            stamp = cdr_header_stamp_ns(d.data)
            self.hops.mark("link_in", d.topic, stamp, d.t_recv)
            self.hops.mark("link_pub", d.topic, stamp, now)
        with self.lock:
            d.stream.counts["delivered"] += 1
            d.stream.latency_ms.append(lat)
            del d.stream.latency_ms[:-LATENCY_WINDOW]

    def rx_stats(self) -> dict:
        """Per stream (``"<sender><topic>"``) counters and latency percentiles, plus rejections."""
        with self.lock:
            rx = {}
            for (sender, topic), st in list(self.streams.items()):
                d = dict(st.counts)
                lat = [v for v in st.latency_ms if not math.isnan(v)]
                if lat:
                    d["latency_ms_p50"] = float(np.percentile(lat, 50))
                    d["latency_ms_max"] = float(max(lat))
                    d["latency_ms_last"] = float(lat[-1])
                rx[f"{sender}{topic}"] = d
            return {"rx": rx, "rejected": dict(self.rejected), "queue_overflow": self.overflow,
                    "queue_overflow_by_sender": dict(self.overflow_by_sender)}


class FairInbox:
    """Per-sender bounded queues served in turn (round robin), so a sender flooding the link fills
    and overflows its own queue only and the others' samples still get through. At most
    ``max_senders`` queues exist: a sample of one more sender id is dropped (the ids come from
    the unvalidated key, so they must not grow state). Thread-safe; ``put`` never blocks."""

    def __init__(self, per_sender: int, max_senders: int = 64):
        self.per_sender, self.max_senders = int(per_sender), int(max_senders)
        self.queues: dict[str, collections.deque] = {}
        self.turn: collections.deque = collections.deque()   # senders with samples, in serving order
        self.cond = threading.Condition()

    def put(self, sender: str, item) -> bool:
        """Queue ``item`` of ``sender``; False (dropped) when its queue is full or there are
        already ``max_senders`` other senders."""
        with self.cond:
            q = self.queues.get(sender)
            if q is None:
                if len(self.queues) >= self.max_senders:
                    return False
                q = self.queues[sender] = collections.deque()
            if len(q) >= self.per_sender:
                return False
            if not q:
                self.turn.append(sender)
            q.append(item)
            self.cond.notify()
            return True

    def get(self, timeout: float):
        """The next sample, the senders taking turns; None after ``timeout`` s without one."""
        with self.cond:
            if not self.turn and not self.cond.wait_for(lambda: self.turn, timeout):
                return None
            sender = self.turn.popleft()
            q = self.queues[sender]
            item = q.popleft()
            if q:
                self.turn.append(sender)
            else:
                del self.queues[sender]   # an idle sender holds no state
            return item


class ReceiveWorker:
    """A fair bounded inbox (:class:`FairInbox`) and one thread: each sample through the
    pipeline, then held until its channel delivery time and handed to ``deliver(topic, data)``
    (the node publishes it)."""

    def __init__(self, pipeline: ReceivePipeline, deliver: Callable[[str, bytes], None],
                 on_error: Callable[[Exception], None], queue_size: int = 16):
        self.pipeline, self.deliver, self.on_error = pipeline, deliver, on_error
        self.inbox = FairInbox(queue_size)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._work, name="v2v_link_rx", daemon=True)

    def start(self) -> None:
        """Start the worker thread."""
        self.thread.start()

    def offer(self, item: tuple) -> None:
        """``(key, payload, attachment, t_recv_ns[, tx])`` from the transport's thread; never blocks.
        Queued under the key's sender; a full queue drops it, counted per sender."""
        try:
            sender = key_to_sender_topic(self.pipeline.prefix, item[0])[0]
        except ValueError:
            sender = "?"   # a malformed key: its own queue, rejected when processed
        if not self.inbox.put(sender, item):
            self.pipeline.count_overflow(sender)

    def close(self, timeout: float = 2.0) -> None:
        """Stop and join the thread."""
        self.stop.set()
        if self.thread.is_alive():
            self.thread.join(timeout=timeout)

    def _work(self) -> None:
        due: list = []   # heap of (deliver_at, n, Delivery)
        n = 0
        clock = self.pipeline.clock
        while not self.stop.is_set():
            timeout = 0.05
            if due:
                timeout = min(timeout, max(0.0, due[0][0] - clock()))
            item = self.inbox.get(timeout)
            if item is not None:
                try:
                    d = self.pipeline.process(*item)
                except Exception as exc:  # noqa: BLE001 - count, log, keep the link alive
                    self.pipeline.reject("internal_error")
                    self.on_error(exc)
                    d = None
                if d is not None:
                    n += 1
                    heapq.heappush(due, (d.deliver_at, n, d))
            now = clock()
            while due and due[0][0] <= now:
                d = heapq.heappop(due)[2]
                self.deliver(d.topic, d.data)
                self.pipeline.delivered(d)


class SendCounters:
    """Messages and bytes sent per forwarded topic; the count so far is the next sample's seq."""

    def __init__(self):
        self.lock = threading.Lock()
        self.sent: dict[str, int] = defaultdict(int)
        self.bytes_out: dict[str, int] = defaultdict(int)
        self.envelope_unparsed: dict[str, int] = defaultdict(int)   # features sent as all envelope

    def next_seq(self, topic: str) -> int:
        """The sequence number of the next sample on ``topic``."""
        return self.sent[topic]

    def count(self, topic: str, nbytes: int) -> None:
        """One sample of ``nbytes`` sent on ``topic``."""
        with self.lock:
            self.sent[topic] += 1
            self.bytes_out[topic] += nbytes

    def unparsed(self, topic: str) -> None:
        """A feature on ``topic`` whose envelope could not be found (it is sent as all envelope)."""
        with self.lock:
            self.envelope_unparsed[topic] += 1

    def snapshot(self) -> dict:
        """``{"sent": ..., "bytes_out": ...}`` copies, and ``envelope_unparsed`` once there is one."""
        with self.lock:
            out = {"sent": dict(self.sent), "bytes_out": dict(self.bytes_out)}
            if self.envelope_unparsed:
                out["envelope_unparsed"] = dict(self.envelope_unparsed)
            return out


def link_stats(vehicle_id: str, mode: str, peers: int, uptime_s: float, send: SendCounters,
               pipeline: ReceivePipeline, udp: dict | None = None) -> dict:
    """All counters as a JSON-able dict (the status file, ``V2V_LINK_STATS`` and diagnostics);
    ``udp``: the datagram path's counters when the link has one."""
    rx = pipeline.rx_stats()
    out = {"vehicle_id": vehicle_id, "channel": mode, "peers": peers, "uptime_s": round(uptime_s, 3),
           **send.snapshot(), "rx": rx["rx"], "rejected": rx["rejected"], "queue_overflow": rx["queue_overflow"],
           "queue_overflow_by_sender": rx["queue_overflow_by_sender"]}
    if udp is not None:
        out["udp"] = udp
    return out


def diagnostic_summary(stats: dict) -> tuple[bool, str, list[tuple[str, str]]]:
    """``(warn, message, [(key, value)])`` of the diagnostics status for :func:`link_stats`' dict."""
    warn = bool(stats["rejected"] or stats["queue_overflow"])
    message = f"channel {stats['channel']}"
    if warn:
        message += f"; rejected {sum(stats['rejected'].values())}, overflow {stats['queue_overflow']}"
    vals = [(f"sent{t}", str(v)) for t, v in stats["sent"].items()]
    for name, d in stats["rx"].items():
        vals += [(f"rx/{name}/{k}", f"{v:.3f}" if isinstance(v, float) else str(v)) for k, v in sorted(d.items())]
    vals += [(f"rejected/{k}", str(v)) for k, v in stats["rejected"].items()]
    return warn, message, vals
