"""live_view: serve topics of one ROS 2 domain live over the Foxglove WebSocket protocol
(``v2vlc up --foxglove [PORT]``; open ``ws://127.0.0.1:PORT`` in Foxglove).

Raw subscriptions; every message is handed as CDR bytes to ``v2vlc_core.viz.live.LiveView``
(foxglove-sdk), which serves it on a channel of its topic with its ros2msg schema, on the scene's
time base, and builds ``/tf`` from the messages that carry a pose:
the ego's VehicleMeta (``world -> cav_<id>_base_link -> cav_<id>_lidar``), and the CAVs' FeatureMaps
of ``tf_topics`` (their ``sender_pose``, ``world -> cav_<id>_lidar``: only the LiDAR pose crosses
the V2V link; the features themselves are not served).

Parameters (``v2vlc_core.graph.params.FoxgloveParams``): ``port`` (8765; 0: any), ``host``,
``topics`` and ``tf_topics`` (``"/topic=pkg/msg/Type"``), ``wait_subscribed`` (``ready`` only once
a client subscribed to every channel), ``status_out`` (JSON status file: ``ready``, ``port``,
message counts). Prints ``LIVE_VIEW_STATS <json>`` at shutdown.

Start::

    .venv/bin/python -m v2vlc_core.rosenv run live_view --ros-args -p port:=8765 \\
        -p "topics:=['/cav_0/lidar/points=sensor_msgs/msg/PointCloud2']"
"""

from __future__ import annotations

import sys
from collections import defaultdict

from rclpy.node import Node

from v2vlc_core.graph.params import FoxgloveParams
from v2vlc_core.link.pipeline import parse_topic_spec
from v2vlc_core.runtime.status import StatusFile
from v2vlc_core.topics import is_sensor_topic
from v2vlc_core.viz.live import LiveView
from v2vlc_ros.convert import get_message_class
from v2vlc_ros.node_util import QOS, declare_params, run_node


def _specs(entries) -> dict:
    out = {}
    for spec in entries:
        topic, type_name = parse_topic_spec(spec)
        if type_name is None:
            raise ValueError(f"live_view: topic entry {spec!r} needs '=pkg/msg/Type'")
        out[topic] = type_name
    return out


class LiveViewNode(Node):
    """See the module docstring."""

    def __init__(self) -> None:
        super().__init__("live_view")
        p = declare_params(self, FoxgloveParams)
        served, tf_only = _specs(p.topics), _specs(p.tf_topics)
        if not served:
            raise ValueError("live_view: parameter topics is required")
        self.status, self.wait_subscribed = StatusFile(p.status_out), p.wait_subscribed
        self.view = LiveView(served, host=p.host, port=p.port, tf_types=tuple(tf_only.values()))
        self.counts: dict[str, int] = defaultdict(int)
        self.subs = [self.create_subscription(get_message_class(t), topic,
                                              lambda data, tp=topic, ty=t: self._on(tp, ty, data), QOS, raw=True)
                     for topic, t in {**served, **tf_only}.items()]
        self.timer = self.create_timer(0.2, lambda: self.status.write(self.stats()))
        self.get_logger().info(f"live_view: Foxglove WebSocket on ws://{p.host}:{self.view.port}, "
                               f"{len(served)} topics")

    def _on(self, topic: str, type_name: str, data: bytes) -> None:
        self.view.log(topic, type_name, data)
        self.counts[topic] += 1

    def stats(self) -> dict:
        # the replay's sensor topics get their publisher after `ready` (as in the recorder)
        ready = all(s.get_publisher_count() > 0 for s in self.subs if not is_sensor_topic(s.topic_name))
        if self.wait_subscribed:
            ready = ready and self.view.fully_subscribed()
        return {"ready": ready, "port": self.view.port, "messages": dict(self.counts)}


def _on_exit(node) -> None:
    try:
        node.status.final("LIVE_VIEW_STATS", node.stats())
    finally:
        node.view.close()


def main(args=None) -> int:
    return run_node("live_view", LiveViewNode, args, on_exit=_on_exit)


if __name__ == "__main__":
    sys.exit(main())
