"""v2v_link: one vehicle's V2V radio - a bridge between its own ROS 2 domain and Zenoh.

Send side: every topic in ``forward`` is subscribed raw (serialized CDR bytes, no
deserialisation) and put on the Zenoh key ``<key_prefix>/<vehicle_id>/<topic>`` (topic without
its leading slash), e.g. ``v2v/1/cav_1/feature``. The attachment is a small JSON object
``{"v": 1, "type": "v2vlc_msgs/msg/FeatureMap", "seq": n, "t": <send time, ns>, "src": "1"}``.
Features are big (9 MB at paper scale): publishers use reliability RELIABLE and congestion
control BLOCK, so a large sample is never silently dropped on loopback.

Receive side: for every pattern in ``receive`` (``"<topic>=<pkg/msg/Type>"``, a topic chunk may
be ``*``) a Zenoh subscriber on ``<key_prefix>/*/<topic>`` hands samples to a bounded queue
(the Zenoh callback never blocks and never calls Zenoh). A worker thread validates each
sample (key, attachment, type, CDR deserialisation, FeatureMap sender/size checks; anything
bad is *rejected and counted*, never raised), applies the channel model (``link_channel``:
ideal | lossy | ch_lossy | packet, delay, bandwidth) to message types in ``channel_types``,
and republishes into the local domain under the same topic name. Own samples are never
received back (``allowed_origin=REMOTE``).

Reproducible draws: a message's Lossy / Ch-Lossy draws come from ``link_channel.message_rng``
(seed, sender, stamp) and each (sender, topic) stream's packet losses from ``stream_rng`` (seed,
sender, topic): the channel does not depend on which CAV's message happens to arrive first.

Counters (sent / received / rejected by reason / lost / partial / delivered / bytes /
fragments / latency) go out as ``diagnostic_msgs/DiagnosticArray`` on ``/diagnostics`` every
``diag_period`` s, are logged, written to ``stats_out`` (JSON) and printed as one line
``V2V_LINK_STATS <json>`` at shutdown. The Zenoh session is closed on every exit path.

Start (here, without the ros2 CLI)::

    .venv/bin/python -m v2vlc_core.rosenv run v2v_link --ros-args -r __node:=v2v_link_1 \\
        -p vehicle_id:=1 -p "forward:=['/cav_1/feature']" \\
        -p "receive:=['/cav_0/pose=v2vlc_msgs/msg/VehicleMeta']" \\
        -p "listen:=['tcp/127.0.0.1:7451']" -p "connect:=['tcp/127.0.0.1:7450']"

and with a full ROS 2 install: ``ros2 run v2vlc_ros v2v_link --ros-args ...`` (same parameters).
"""

from __future__ import annotations

import fnmatch
import heapq
import importlib
import json
import math
import queue
import sys
import threading
import time
from collections import defaultdict

import numpy as np
import zenoh
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message

from v2vlc_ros.convert import decode_feature, encode_feature
from v2vlc_ros.link_channel import (
    ChannelConfig,
    ChannelConfigError,
    LinkScheduler,
    PacketStream,
    message_rng,
    parse_value_range,
    stream_rng,
)
from v2vlc_ros.node_util import StatusFile, run_node

FEATURE_TYPE = "v2vlc_msgs/msg/FeatureMap"
QOS = QoSProfile(depth=5, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE)
DTYPE_SIZES = {"float32": 4, "float16": 2, "uint8": 1}


def get_message_class(type_name: str):
    """``"pkg/msg/Name"`` -> the generated Python class (ValueError when unknown)."""
    parts = type_name.split("/")
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"message type must look like pkg/msg/Name, got {type_name!r}")
    try:
        return getattr(importlib.import_module(f"{parts[0]}.{parts[1]}"), parts[2])
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"unknown message type {type_name!r}: {exc}") from exc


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


def data_offset(msg) -> int:
    """Byte offset of ``msg.data[0]`` inside ``serialize_message(msg)`` (FeatureMap).

    The offset does not depend on the data's length or content (everything before it is the
    same), so two tiny serialisations that differ only in that first byte find it.
    """
    cls = type(msg)
    a, b = cls(), cls()
    for name in msg.get_fields_and_field_types():
        if name != "data":
            setattr(a, name, getattr(msg, name))
            setattr(b, name, getattr(msg, name))
    a.data, b.data = b"\x00", b"\x01"
    sa, sb = serialize_message(a), serialize_message(b)
    return next(i for i in range(len(sa)) if sa[i] != sb[i])


class Stream:
    """Per (sender, topic) receive state: counters and the channel's loss/scheduling state."""

    def __init__(self, cfg: ChannelConfig, rng: np.random.Generator):
        self.counts: dict[str, int] = defaultdict(int)
        self.latency_ms: list[float] = []
        self.packet = PacketStream(cfg, rng) if cfg.mode == "packet" else None
        self.sched = LinkScheduler(cfg)
        self.last_seq: int | None = None


class V2VLink(Node):
    """The bridge node (see the module docstring)."""

    def __init__(self) -> None:
        super().__init__("v2v_link")
        dp = self.declare_parameter
        # ids may come as integers from the command line (vehicle_id:=1): accept any type
        vid = dp("vehicle_id", "", ParameterDescriptor(dynamic_typing=True)).value
        self.vehicle_id = "" if vid is None else str(vid)
        if not self.vehicle_id or "/" in self.vehicle_id or "*" in self.vehicle_id:
            raise ChannelConfigError(f"parameter vehicle_id must be a non-empty id without / or *, "
                                     f"got {self.vehicle_id!r}")
        self.prefix = str(dp("key_prefix", "v2v").value).strip("/")
        forward = list(dp("forward", [""]).value)
        receive = list(dp("receive", [""]).value)
        listen = [e for e in dp("listen", [""]).value if e]
        connect = [e for e in dp("connect", [""]).value if e]
        self.channel_types = {t for t in dp("channel_types", [FEATURE_TYPE]).value if t}
        self.cfg = ChannelConfig(
            mode=dp("channel", "ideal").value, p=float(dp("p", 0.0).value),
            value_range=str(dp("value_range", "auto").value),
            loss_model=dp("loss_model", "bernoulli").value, per=float(dp("per", 0.0).value),
            ge_p=float(dp("ge_p", 0.0).value), ge_r=float(dp("ge_r", 1.0).value),
            ge_k=float(dp("ge_k", 1.0).value), ge_h=float(dp("ge_h", 0.0).value),
            mtu=int(dp("mtu", ChannelConfig.mtu).value),
            partial=dp("partial", "deliver").value, delay_ms=float(dp("delay_ms", 0.0).value),
            bandwidth_mbps=float(dp("bandwidth_mbps", 0.0).value),
            max_backlog_s=float(dp("max_backlog_s", 2.0).value), seed=int(dp("seed", 0).value),
        ).validate()
        if self.cfg.mode in ("lossy", "ch_lossy"):
            # torch (the core's corruption) before the first message, not on it (~1.6 s here), and
            # one thread: its default pool spins on the cores the vehicles' nodes need (measured:
            # the lossy link's p50 latency 7-22 ms with it, the first frame +1.6 s)
            import torch

            torch.set_num_threads(1)
        self.diag_period = float(dp("diag_period", 1.0).value)
        self.stats_file = StatusFile(str(dp("stats_out", "").value))
        queue_size = int(dp("queue_size", 16).value)

        self.lock = threading.Lock()
        self.streams: dict[tuple[str, str], Stream] = {}
        self.rejected: dict[str, int] = defaultdict(int)   # by reason, all senders
        self.sent: dict[str, int] = defaultdict(int)
        self.bytes_out: dict[str, int] = defaultdict(int)
        self.overflow = 0
        self.started = time.monotonic()

        # ---- Zenoh session: peer on explicit endpoints, no multicast scouting
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("listen/endpoints", json.dumps(listen))
        conf.insert_json5("connect/endpoints", json.dumps(connect))
        conf.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(conf)
        self.z_pubs: dict[str, zenoh.Publisher] = {}
        self.z_subs = []
        self.inbox: queue.Queue = queue.Queue(maxsize=queue_size)
        self.stop = threading.Event()

        # ---- send side
        self.pending_forward: dict[str, str | None] = {}
        self.ros_subs = []
        for spec in forward:
            if spec:
                topic, type_name = parse_topic_spec(spec)
                self.pending_forward[topic] = type_name
        self._setup_forward()
        if self.pending_forward:
            self.discover_timer = self.create_timer(0.2, self._setup_forward)

        # ---- receive side
        self.receive: list[tuple[str, str]] = []
        self.ros_pubs: dict[str, object] = {}
        self.types: dict[str, object] = {}
        for spec in receive:
            if not spec:
                continue
            topic, type_name = parse_topic_spec(spec)
            if type_name is None:
                raise ChannelConfigError(f"receive entry {spec!r} needs '=pkg/msg/Type'")
            self.types[type_name] = get_message_class(type_name)
            chunks = topic.strip("/").split("/")
            if any("*" in c and c != "*" for c in chunks):
                raise ChannelConfigError(f"receive topic {topic!r}: '*' must be a whole name chunk")
            self.receive.append((topic, type_name))
            if "*" not in topic:
                self.ros_pubs[topic] = self.create_publisher(self.types[type_name], topic, QOS)
            key = f"{self.prefix}/*/{topic.strip('/')}"
            self.z_subs.append(self.session.declare_subscriber(
                key, self._on_sample, allowed_origin=zenoh.Locality.REMOTE))
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.diag_timer = self.create_timer(self.diag_period, self._publish_diagnostics)
        self.worker = threading.Thread(target=self._work, name="v2v_link_rx", daemon=True)
        self.worker.start()
        self.get_logger().info(
            f"v2v_link {self.vehicle_id}: zenoh {self.session.zid()} listen={listen} connect={connect} "
            f"forward={list(self.pending_forward) or [t for t in self.z_pubs]} "
            f"receive={[t for t, _ in self.receive]} channel={self.cfg.mode}")

    # ------------------------------------------------------------------ send side
    def _setup_forward(self) -> None:
        if not self.pending_forward:
            return
        graph = dict(self.get_topic_names_and_types())
        for topic, type_name in list(self.pending_forward.items()):
            if type_name is None:
                found = graph.get(topic)
                if not found:
                    continue  # not in the graph yet; the timer retries
                type_name = found[0]
            cls = get_message_class(type_name)
            key = topic_to_key(self.prefix, self.vehicle_id, topic)
            self.z_pubs[topic] = self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE)
            self.ros_subs.append(self.create_subscription(
                cls, topic, lambda data, t=topic, tn=type_name: self._forward(t, tn, data), QOS, raw=True))
            del self.pending_forward[topic]
            self.get_logger().info(f"forwarding {topic} [{type_name}] -> {key}")
        if not self.pending_forward and hasattr(self, "discover_timer"):
            self.discover_timer.cancel()

    def _forward(self, topic: str, type_name: str, data: bytes) -> None:
        seq = self.sent[topic]
        att = json.dumps({"v": 1, "type": type_name, "seq": seq, "t": time.time_ns(), "src": self.vehicle_id})
        self.z_pubs[topic].put(data, attachment=att.encode())
        with self.lock:
            self.sent[topic] += 1
            self.bytes_out[topic] += len(data)

    # ------------------------------------------------------------------ receive side
    def _on_sample(self, sample) -> None:
        # Zenoh thread: copy out and hand over, never block, never call Zenoh here.
        try:
            att = sample.attachment
            item = (str(sample.key_expr), sample.payload.to_bytes(), att.to_bytes() if att else b"",
                    time.time_ns())
            self.inbox.put_nowait(item)
        except queue.Full:
            with self.lock:
                self.overflow += 1
        except Exception:  # noqa: BLE001 - a bad sample must never kill the Zenoh thread
            with self.lock:
                self.rejected["callback_error"] += 1

    def _stream(self, sender: str, topic: str) -> Stream:
        key = (sender, topic)
        with self.lock:  # stats() iterates the streams from the diagnostics timer thread
            if key not in self.streams:
                # one child generator per stream, from the seed and the stream's own name (not
                # the arrival order of the streams, which varies from run to run)
                self.streams[key] = Stream(self.cfg, stream_rng(self.cfg.seed, sender, topic))
            return self.streams[key]

    def _match(self, topic: str) -> str | None:
        for pattern, type_name in self.receive:
            if fnmatch.fnmatchcase(topic, pattern) and topic.count("/") == pattern.count("/"):
                return type_name
        return None

    def _reject(self, reason: str, stream: Stream | None = None) -> None:
        with self.lock:
            self.rejected[reason] += 1
            if stream is not None:
                stream.counts[f"rejected_{reason}"] += 1

    def _work(self) -> None:
        due: list = []   # heap of (deliver_time, n, topic, bytes)
        n = 0
        while not self.stop.is_set():
            timeout = 0.05
            if due:
                timeout = min(timeout, max(0.0, due[0][0] - time.monotonic()))
            try:
                item = self.inbox.get(timeout=timeout)
            except queue.Empty:
                item = None
            if item is not None:
                try:
                    out = self._process(*item)
                except Exception as exc:  # noqa: BLE001 - count, log, keep the link alive
                    self._reject("internal_error")
                    self.get_logger().error(f"rx processing failed: {exc!r}")
                    out = None
                if out is not None:
                    n += 1
                    heapq.heappush(due, (out[0], n, out[1], out[2], out[3], out[4]))
            now = time.monotonic()
            while due and due[0][0] <= now:
                _, _, topic, data, stream, t_send = heapq.heappop(due)
                self._deliver(topic, data, stream, t_send)

    def _process(self, key: str, payload: bytes, att_raw: bytes, t_recv_ns: int):
        try:
            sender, topic = key_to_sender_topic(self.prefix, key)
        except ValueError:
            self._reject("bad_key")
            return None
        type_name = self._match(topic)
        if type_name is None:
            self._reject("unknown_topic")
            return None
        stream = self._stream(sender, topic)
        with self.lock:
            stream.counts["received"] += 1
            stream.counts["bytes_in"] += len(payload)
        try:
            att = json.loads(att_raw.decode()) if att_raw else None
            if not isinstance(att, dict) or att.get("type") != type_name or not isinstance(att.get("seq"), int):
                raise ValueError(att)
            t_send = int(att.get("t", 0))
        except (ValueError, UnicodeDecodeError, TypeError):
            self._reject("bad_attachment", stream)
            return None
        cls = self.types[type_name]
        try:
            msg = deserialize_message(payload, cls)
        except Exception:  # noqa: BLE001 - any deserialisation failure is a malformed message
            self._reject("malformed", stream)
            return None
        if type_name == FEATURE_TYPE:
            if msg.sender_id != sender:
                self._reject("sender_mismatch", stream)
                return None
            reason = feature_check(msg)
            if reason:
                self._reject(reason, stream)
                return None
        if stream.last_seq is not None and att["seq"] <= stream.last_seq:
            with self.lock:
                stream.counts["out_of_order"] += 1
        stream.last_seq = att["seq"]

        data = payload
        wire = len(payload)
        apply = type_name in self.channel_types and self.cfg.mode != "ideal"
        if apply and self.cfg.mode == "packet":
            tx = stream.packet.transmit(payload, att["seq"])
            wire = tx.wire_bytes
            with self.lock:
                stream.counts["fragments"] += tx.n_fragments
                stream.counts["fragments_lost"] += tx.n_lost
            if not tx.complete:
                data = self._partial(msg, tx, type_name, stream)
        elif apply:
            data = self._corrupt(msg)
        if data is None:
            with self.lock:
                stream.counts["lost"] += 1
            return None
        deliver_at = stream.sched.schedule(time.monotonic(), wire)
        if deliver_at is None:
            with self.lock:
                stream.counts["lost"] += 1
                stream.counts["lost_backlog"] += 1
            return None
        return deliver_at, topic, data, stream, t_send

    def _partial(self, msg, tx, type_name: str, stream: Stream) -> bytes | None:
        """A message with lost fragments: deliver what the receiver reassembled, its missing
        ranges marked in ``missing_ranges`` (relative to ``data``), or None (dropped)."""
        if self.cfg.partial == "drop" or type_name != FEATURE_TYPE or tx.payload is None:
            return None
        off = data_offset(msg)
        end = off + len(msg.data)
        if not all(off <= s and e <= end for s, e in tx.missing):
            # header or trailer bytes lost: the message cannot be parsed by a real receiver
            with self.lock:
                stream.counts["lost_header"] += 1
            return None
        # the reassembled bytes (missing regions zero), parsed with the intact header/trailer
        msg.data = tx.payload[off:end]
        msg.missing_ranges = [v for s, e in tx.missing for v in (s - off, e - off)]
        with self.lock:
            stream.counts["partial"] += 1
        return serialize_message(msg)

    def _corrupt(self, msg) -> bytes:
        """lossy / ch_lossy: the paper's corruption on the decoded tensor, re-encoded."""
        import torch

        from v2vlc_core.channel import corruption

        arr = decode_feature(msg)
        x = torch.from_numpy(np.ascontiguousarray(arr, dtype=np.float32))
        st = msg.header.stamp
        rng = message_rng(self.cfg.seed, msg.sender_id, st.sec, st.nanosec)
        p = float(rng.random()) if self.cfg.p < 0 else self.cfg.p
        gen = torch.Generator().manual_seed(int(rng.integers(2**62)))
        fn = corruption.lossy if self.cfg.mode == "lossy" else corruption.ch_lossy
        y = fn(x, p, parse_value_range(self.cfg.value_range), gen).numpy()
        encode_feature(msg, y)
        return serialize_message(msg)

    def _deliver(self, topic: str, data: bytes, stream: Stream, t_send: int) -> None:
        pub = self.ros_pubs.get(topic)
        if pub is None:
            type_name = self._match(topic)
            pub = self.ros_pubs[topic] = self.create_publisher(self.types[type_name], topic, QOS)
        pub.publish(data)
        lat = (time.time_ns() - t_send) / 1e6 if t_send else float("nan")
        with self.lock:
            stream.counts["delivered"] += 1
            stream.latency_ms.append(lat)
            del stream.latency_ms[:-200]

    # ------------------------------------------------------------------ diagnostics
    def stats(self) -> dict:
        """All counters as a JSON-able dict."""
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
            try:  # connected Zenoh peers: the supervisor waits for them before replay starts
                peers = len(list(self.session.info.peers_zid())) if not self.stop.is_set() else 0
            except Exception:  # noqa: BLE001 - a closed session
                peers = 0
            return {"vehicle_id": self.vehicle_id, "channel": self.cfg.mode, "peers": peers,
                    "uptime_s": round(time.monotonic() - self.started, 3),
                    "sent": dict(self.sent), "bytes_out": dict(self.bytes_out), "rx": rx,
                    "rejected": dict(self.rejected), "queue_overflow": self.overflow}

    def _publish_diagnostics(self) -> None:
        s = self.stats()
        st = DiagnosticStatus(name=f"v2v_link/{self.vehicle_id}", hardware_id=self.vehicle_id,
                              level=DiagnosticStatus.OK, message=f"channel {self.cfg.mode}")
        if s["rejected"] or s["queue_overflow"]:
            st.level = DiagnosticStatus.WARN
            st.message += f"; rejected {sum(s['rejected'].values())}, overflow {s['queue_overflow']}"
        vals = [KeyValue(key=f"sent{t}", value=str(v)) for t, v in s["sent"].items()]
        for name, d in s["rx"].items():
            vals += [KeyValue(key=f"rx/{name}/{k}", value=f"{v:.3f}" if isinstance(v, float) else str(v))
                     for k, v in sorted(d.items())]
        vals += [KeyValue(key=f"rejected/{k}", value=str(v)) for k, v in s["rejected"].items()]
        st.values = vals
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(arr)
        self.get_logger().debug(json.dumps(s))
        self.stats_file.write(s)

    def close(self) -> None:
        """Stop the worker, undeclare Zenoh entities, close the session (idempotent)."""
        if self.stop.is_set():
            return
        self.stop.set()
        self.worker.join(timeout=2.0)
        for sub in self.z_subs:
            sub.undeclare()
        for pub in self.z_pubs.values():
            pub.undeclare()
        self.session.close()
        self.stats_file.final("V2V_LINK_STATS", self.stats())


def main(args=None) -> int:
    return run_node("v2v_link", V2VLink, args, on_exit=lambda node: node.close(),
                    errors=(ChannelConfigError, ValueError))

if __name__ == "__main__":
    sys.exit(main())
