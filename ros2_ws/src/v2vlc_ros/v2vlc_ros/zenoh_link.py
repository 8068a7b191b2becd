"""v2v_link: one vehicle's V2V radio - a bridge between its own ROS 2 domain and Zenoh.

Three parts: the parameters (``v2vlc_core.link.pipeline.LinkConfig``, the channel's from
``v2vlc_core.channel.spec``), the Zenoh bridge (``link_bridge``: session, forwarding,
subscribers, republishing) and the receive pipeline (``v2vlc_core.link.pipeline``: validation of
key, attachment, type, CDR and FeatureMap sender/size - anything bad is *rejected and counted*,
never raised - then the channel ``ideal | lossy | ch_lossy | packet``, delay and bandwidth on
message types in ``channel_types``, then delivery at the channel's time). This node wires them
and holds the CDR <-> message step.

Reproducible draws: a message's Lossy / Ch-Lossy draws come from ``channel.link.message_rng``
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

import json
import sys
import time
from dataclasses import fields

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.serialization import deserialize_message, serialize_message

from v2vlc_core.channel.spec import DEFAULTS, FEATURE_MODES, ChannelConfigError, param_name
from v2vlc_core.graph.params import LinkParams
from v2vlc_core.link.pipeline import (
    LinkConfig,
    MessageOps,
    ReceivePipeline,
    ReceiveWorker,
    SendCounters,
    diagnostic_summary,
    link_stats,
    message_envelope,
)
from v2vlc_core.link.udp import UdpReceiver, UdpSender
from v2vlc_core.runtime.hops import HopLog
from v2vlc_core.runtime.status import StatusFile
from v2vlc_ros.convert import decode_feature, encode_feature, get_message_class
from v2vlc_ros.link_bridge import ZenohBridge
from v2vlc_ros.node_util import declare_params, run_node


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


def declare_link_params(node: Node) -> LinkConfig:
    """Declare the link's parameters (``graph.params.LinkParams``; the channel's from the channel
    schema) and check them."""
    p = declare_params(node, LinkParams)
    channel = {k: node.declare_parameter(param_name(k), v).value for k, v in DEFAULTS.items()}
    values = {f.name: getattr(p, f.name) for f in fields(p) if f.name not in ("vehicle_id", "channel")}
    return LinkConfig.from_values(p.vehicle_id, values, channel)


class V2VLink(Node):
    """The link node (see the module docstring)."""

    def __init__(self) -> None:
        super().__init__("v2v_link")
        self.params = p = declare_link_params(self)
        if p.channel.mode in FEATURE_MODES:
            # torch (the core's corruption) before the first message, not on it (~1.6 s here), and
            # one thread: its default pool spins on the cores the vehicles' nodes need (measured:
            # the lossy link's p50 latency 7-22 ms with it, the first frame +1.6 s)
            import torch

            torch.set_num_threads(1)
        self.stats_file = StatusFile(p.stats_out)
        self.started = time.monotonic()
        self.closed = False
        # the received types, and the forwarded channel types (the sender parses its own messages
        # to find their envelope: link.pipeline.message_envelope)
        self.types = {tn: get_message_class(tn) for _, tn in p.receive}
        self.types.update({tn: get_message_class(tn) for tn in p.channel_types if tn not in self.types})
        ops = MessageOps(lambda payload, tn: deserialize_message(payload, self.types[tn]), serialize_message,
                         data_offset, decode_feature, encode_feature)
        self.hops = HopLog(p.hops_out)
        self.pipeline = ReceivePipeline(p, ops, hops=self.hops)
        self.send = SendCounters()
        self.worker = ReceiveWorker(self.pipeline, self._deliver, self._on_error, p.queue_size)
        self.udp_out = UdpSender(p.udp_send, p.channel.mtu, p.channel.envelope_copies) if p.udp_send else None
        send_datagrams = None if self.udp_out is None else (
            lambda key, seq, t_ns, data, type_name: self.udp_out.send(
                key, seq, t_ns, data, message_envelope(ops, data, type_name, on_unparsed=lambda: self.send.unparsed(key))))
        self.bridge = ZenohBridge(self, p, self.send, get_message_class, self.worker.offer,
                                  lambda: self.pipeline.reject("callback_error"), send_datagrams, self.hops)
        self.udp_in = (UdpReceiver(p.udp_listen, self._on_datagram_message, p.udp_deadline_s, gap_s=p.udp_gap_s)
                       if p.udp_listen else None)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.diag_timer = self.create_timer(p.diag_period, self._publish_diagnostics)
        self.worker.start()
        if self.udp_in is not None:
            self.udp_in.start()
        self.get_logger().info(
            f"v2v_link {p.vehicle_id}: zenoh {self.bridge.session.zid()} listen={list(p.listen)} "
            f"connect={list(p.connect)} forward={self.bridge.forwarded} "
            f"receive={[t for t, _ in p.receive]} channel={p.channel.mode}")

    def _on_datagram_message(self, received, t_recv_ns: int) -> None:
        item = self.pipeline.received_item(received, t_recv_ns)
        if item is not None:
            self.worker.offer(item)

    def _deliver(self, topic: str, data: bytes) -> None:
        self.bridge.publish(topic, data, self.pipeline.match(topic))

    def _on_error(self, exc: Exception) -> None:
        self.get_logger().error(f"rx processing failed: {exc!r}")

    def stats(self) -> dict:
        """All counters as a JSON-able dict."""
        udp = None
        if self.udp_in is not None or self.udp_out is not None:
            udp = {"datagrams_in": self.udp_in.datagrams if self.udp_in else 0,
                   "rejected": dict(self.udp_in.collector.rejected) if self.udp_in else {},
                   "redundant_copies": self.udp_in.collector.redundant if self.udp_in else 0,
                   "send_errors": self.udp_out.send_errors if self.udp_out else 0}
        return link_stats(self.params.vehicle_id, self.params.channel.mode,
                          0 if self.closed else self.bridge.peers(), time.monotonic() - self.started,
                          self.send, self.pipeline, udp)

    def _publish_diagnostics(self) -> None:
        s = self.stats()
        warn, message, values = diagnostic_summary(s)
        vid = self.params.vehicle_id
        st = DiagnosticStatus(name=f"v2v_link/{vid}", hardware_id=vid, message=message,
                              level=DiagnosticStatus.WARN if warn else DiagnosticStatus.OK)
        st.values = [KeyValue(key=k, value=v) for k, v in values]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(arr)
        self.get_logger().debug(json.dumps(s))
        self.stats_file.write(s)

    def close(self) -> None:
        """Stop the worker, undeclare Zenoh entities, close the session (idempotent)."""
        if self.closed:
            return
        self.closed = True
        self.worker.close()
        if self.udp_in is not None:
            self.udp_in.close()
        self.bridge.close()
        if self.udp_out is not None:
            self.udp_out.close()
        self.hops.close()
        self.stats_file.final("V2V_LINK_STATS", self.stats())


def main(args=None) -> int:
    return run_node("v2v_link", V2VLink, args, on_exit=lambda node: node.close(),
                    errors=(ChannelConfigError, ValueError))


if __name__ == "__main__":
    sys.exit(main())
