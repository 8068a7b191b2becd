"""recorder: write topics of one ROS 2 domain to an MCAP file that rosbag2 and Foxglove accept.

Raw subscriptions (the CDR bytes as they arrived, no re-serialisation); profile ``ros2``, schema
encoding ``ros2msg`` (the .msg text with its dependencies, from ``v2vlc_core.scenes.bag``),
message encoding ``cdr``, channel metadata ``offered_qos_profiles`` and ``topic_type_hash``, and
a ``rosbag2`` metadata record. log_time = receive time (wall clock, ns); publish_time = the
message's header stamp when it starts with a std_msgs/Header.

Parameters: ``out`` (the .mcap path), ``topics`` (``"/topic=pkg/msg/Type"`` entries),
``status_out`` (JSON status file: ``ready`` once every topic has a publisher, message counts).
Prints ``RECORDER_STATS <json>`` at shutdown; the file is finished on every exit path.

Start::

    .venv/bin/python -m v2vlc_core.rosenv run recorder --ros-args -p out:=ego.mcap \\
        -p "topics:=['/cav_0/detections=v2vlc_msgs/msg/Detection3DArray']"
"""

from __future__ import annotations

import os
import sys
import time
from collections import defaultdict

from rclpy.node import Node

from v2vlc_core.graph.params import RecorderParams
from v2vlc_core.link.pipeline import parse_topic_spec
from v2vlc_core.runtime.status import StatusFile
from v2vlc_core.scenes.bag import cdr_header_stamp_ns, rosbag2_metadata
from v2vlc_ros.convert import get_message_class
from v2vlc_ros.node_util import QOS, declare_params, run_node


class Recorder(Node):
    def __init__(self) -> None:
        super().__init__("recorder")
        from mcap.writer import CompressionType, Writer

        from v2vlc_core.scenes.bag import QOS_YAML, msg_definition, type_hash

        p = declare_params(self, RecorderParams)
        self.out, specs = p.out, list(p.topics)
        self.status = StatusFile(p.status_out)
        if not self.out or not specs:
            raise ValueError("recorder: parameters out and topics are required")
        self.file = open(self.out, "wb")
        self.writer = Writer(self.file, compression=CompressionType.ZSTD)
        self.writer.start(profile="ros2", library="v2vlc recorder")
        self.counts: dict[str, int] = defaultdict(int)
        self.topics: dict[str, str] = {}
        self.hashes: dict[str, str] = {}
        schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.subs = []
        for spec in specs:
            topic, type_name = parse_topic_spec(spec)
            if type_name is None:
                raise ValueError(f"recorder: topic entry {spec!r} needs '=pkg/msg/Type'")
            if type_name not in schemas:
                text = msg_definition(type_name)
                schemas[type_name] = self.writer.register_schema(type_name, "ros2msg", text.encode())
                self.hashes[type_name] = type_hash(type_name, {type_name: text}) or ""
            meta = {"offered_qos_profiles": QOS_YAML}
            if self.hashes[type_name]:
                meta["topic_type_hash"] = self.hashes[type_name]
            self.channels[topic] = self.writer.register_channel(topic, "cdr", schemas[type_name], meta)
            self.topics[topic] = type_name
            self.subs.append(self.create_subscription(
                get_message_class(type_name), topic, lambda data, t=topic: self._on(t, data), QOS, raw=True))
        self.t_first = None
        self.t_last = None
        self.timer = self.create_timer(0.2, lambda: self.status.write(self.stats()))
        self.finished = False

    def _on(self, topic: str, data: bytes) -> None:
        now = time.time_ns()
        self.t_first = self.t_first or now
        self.t_last = now
        self.writer.add_message(self.channels[topic], log_time=now, publish_time=cdr_header_stamp_ns(data) or now,
                                sequence=self.counts[topic], data=bytes(data))
        self.counts[topic] += 1

    def stats(self) -> dict:
        return {"out": self.out, "ready": all(s.get_publisher_count() > 0 for s in self.subs),
                "messages": dict(self.counts)}

    def finish(self) -> None:
        """Write the rosbag2 metadata record and the summary; idempotent."""
        if self.finished:
            return
        self.finished = True
        start = self.t_first or time.time_ns()
        dur = (self.t_last or start) - start
        meta = rosbag2_metadata(os.path.basename(self.out), self.topics, self.counts, self.hashes, start, dur,
                                sum(self.counts.values()), qos="")
        self.writer.add_metadata("rosbag2", {"serialized_metadata": meta})
        self.writer.finish()
        self.file.close()


def _on_exit(node) -> None:
    node.finish()
    node.status.final("RECORDER_STATS", {"out": node.out, "messages": dict(node.counts)})


def main(args=None) -> int:
    return run_node("recorder", Recorder, args, on_exit=_on_exit)

if __name__ == "__main__":
    sys.exit(main())
