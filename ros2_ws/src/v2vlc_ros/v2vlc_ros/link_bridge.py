"""The V2V link's Zenoh bridge: the session and its two ROS ends (used by ``zenoh_link``).

Send side: every topic in ``forward`` is subscribed raw (serialized CDR bytes, no
deserialisation) and put on ``<key_prefix>/<vehicle_id>/<topic>`` with the core's attachment;
a topic given without its type is looked up in the ROS graph until it appears. Features are big
(9 MB at paper scale): publishers use reliability RELIABLE and congestion control BLOCK, so a
large sample is never silently dropped on loopback.

Receive side: one Zenoh subscriber on ``<key_prefix>/*/<topic>`` per ``receive`` pattern hands
samples to the receive worker (the Zenoh callback never blocks and never calls Zenoh); delivered
messages are republished in the local domain under the same topic name. Own samples are never
received back (``allowed_origin=REMOTE``).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable

import zenoh
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from v2vlc_core.link.pipeline import LinkConfig, SendCounters, make_attachment, topic_to_key
from v2vlc_core.runtime.hops import HopLog
from v2vlc_core.scenes.bag import cdr_header_stamp_ns

QOS = QoSProfile(depth=5, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE)


def open_session(listen, connect) -> zenoh.Session:
    """A Zenoh peer on explicit endpoints, no multicast scouting."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


class ZenohBridge:
    """Session, forwarding (ROS -> Zenoh) and republishing (Zenoh -> ROS) of one link node.

    ``on_sample(item)`` gets ``(key, payload, attachment, t_recv_ns)`` of every received sample;
    ``on_bad_sample()`` is called when a sample cannot even be read; ``hops`` gets the send
    side's marks of every forwarded message (reached the link, handed to the transport)."""

    def __init__(self, node, params: LinkConfig, send: SendCounters, message_class: Callable[[str], type],
                 on_sample: Callable[[tuple], None], on_bad_sample: Callable[[], None], datagrams=None,
                 hops: HopLog | None = None):
        self.node, self.params, self.send = node, params, send
        self.hops = hops if hops is not None else HopLog("")
        # the radio path: ``datagrams(key, seq, t_ns, cdr, type_name)`` sends a forwarded topic's
        # message as best-effort datagrams (link.udp.UdpSender)
        self.datagrams = datagrams
        self.message_class = message_class
        self.on_sample, self.on_bad_sample = on_sample, on_bad_sample
        self.session = open_session(params.listen, params.connect)
        self.z_pubs: dict[str, zenoh.Publisher] = {}
        self.z_subs = []
        self.ros_subs = []
        self.ros_pubs: dict[str, object] = {}
        self.pending_forward: dict[str, str | None] = dict(params.forward)
        self.forwarded = list(self.pending_forward)
        self.setup_forward()
        if self.pending_forward:
            self.discover_timer = node.create_timer(0.2, self.setup_forward)
        for topic, type_name in params.receive:
            if "*" not in topic:
                self.ros_pubs[topic] = node.create_publisher(message_class(type_name), topic, QOS)
            key = f"{params.key_prefix}/*/{topic.strip('/')}"
            self.z_subs.append(self.session.declare_subscriber(
                key, self._on_sample, allowed_origin=zenoh.Locality.REMOTE))

    # ------------------------------------------------------------------ send side
    def setup_forward(self) -> None:
        """Forward every pending topic whose type is known (given, or now in the ROS graph)."""
        if not self.pending_forward:
            return
        graph = dict(self.node.get_topic_names_and_types())
        for topic, type_name in list(self.pending_forward.items()):
            if type_name is None:
                found = graph.get(topic)
                if not found:
                    continue  # not in the graph yet; the timer retries
                type_name = found[0]
            cls = self.message_class(type_name)
            key = topic_to_key(self.params.key_prefix, self.params.vehicle_id, topic)
            self.z_pubs[topic] = self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE)
            self.ros_subs.append(self.node.create_subscription(
                cls, topic, lambda data, t=topic, tn=type_name: self._forward(t, tn, data), QOS, raw=True))
            del self.pending_forward[topic]
            self.node.get_logger().info(f"forwarding {topic} [{type_name}] -> {key}")
        if not self.pending_forward and hasattr(self, "discover_timer"):
            self.discover_timer.cancel()

    def _forward(self, topic: str, type_name: str, data: bytes) -> None:
        seq, t_ns = self.send.next_seq(topic), time.time_ns()
        if self.datagrams is not None:   # on the radio every forwarded topic is datagrams
            key = topic_to_key(self.params.key_prefix, self.params.vehicle_id, topic)
            self.datagrams(key, seq, t_ns, data, type_name)
        else:
            self.z_pubs[topic].put(data, attachment=make_attachment(type_name, seq, t_ns, self.params.vehicle_id))
        self.send.count(topic, len(data))
        stamp = cdr_header_stamp_ns(data)
        self.hops.mark("link_rx", topic, stamp, t_ns)
        self.hops.mark("link_sent", topic, stamp)

    # ------------------------------------------------------------------ receive side
    def _on_sample(self, sample) -> None:
        # Zenoh thread: copy out and hand over, never block, never call Zenoh here.
        try:
            att = sample.attachment
            item = (str(sample.key_expr), sample.payload.to_bytes(), att.to_bytes() if att else b"",
                    time.time_ns())
        except Exception:  # noqa: BLE001 - a bad sample must never kill the Zenoh thread
            self.on_bad_sample()
            return
        self.on_sample(item)

    def publish(self, topic: str, data: bytes, type_name: str) -> None:
        """Republish a delivered message (serialized) in the local domain."""
        pub = self.ros_pubs.get(topic)
        if pub is None:   # a topic of a wildcard pattern, first seen now
            pub = self.ros_pubs[topic] = self.node.create_publisher(self.message_class(type_name), topic, QOS)
        pub.publish(data)

    def peers(self) -> int:
        """Connected Zenoh peers (the supervisor waits for them before replay starts)."""
        try:
            return len(list(self.session.info.peers_zid()))
        except Exception:  # noqa: BLE001 - a closed session
            return 0

    def close(self) -> None:
        """Undeclare the Zenoh entities and close the session."""
        for sub in self.z_subs:
            sub.undeclare()
        for pub in self.z_pubs.values():
            pub.undeclare()
        self.session.close()
