"""recorder: write topics of one ROS 2 domain to an MCAP file that rosbag2, rosbags and Foxglove read.

Raw subscriptions (the CDR bytes as they arrived, no re-serialisation); profile ``ros2``, schema
encoding ``ros2msg`` (the .msg text with its dependencies, from ``v2vlc_core.scenes.bag``),
message encoding ``cdr``, channel metadata ``offered_qos_profiles`` (the QoS the topic's
publishers offer, asked when its first message arrives) and ``topic_type_hash``, and a
``rosbag2`` metadata record.

Time base: the scene's. log_time = publish_time = the message's stamp (``runtime.frames.
StampReader``: its header, or the first element's header for a MarkerArray), so a recorded bag
and its scene bag line up; a message stamped off the replay's clock (the links' wall-clock
diagnostics) or not at all is logged at the clock's time (``runtime.frames.SceneClock``); one
that arrives before the first replayed message is held and logged at the first frame's stamp. ``/tf``
and ``/tf_static`` (latched) of the domain are always recorded, as the replay publishes them (the
``world -> cav_<id>_base_link -> cav_<id>_lidar`` transforms of every scan), so every frame id in the bag resolves to world.

Parameters: ``out`` (the .mcap path), ``topics`` (``"/topic=pkg/msg/Type"`` entries),
``status_out`` (JSON status file: ``ready`` once every topic the replay does not publish
has a publisher - the replay starts after, behind its start barrier; message counts).
Prints ``RECORDER_STATS <json>`` at shutdown; the file is finished on every exit path.

Start::

    .venv/bin/python -m v2vlc_core.rosenv run recorder --ros-args -p out:=ego.mcap \\
        -p "topics:=['/cav_0/detections=v2vlc_msgs/msg/Detection3DArray']"
"""

from __future__ import annotations

import os
import sys
from collections import defaultdict

from rclpy.node import Node

from v2vlc_core.graph.params import RecorderParams
from v2vlc_core.link.pipeline import parse_topic_spec
from v2vlc_core.msg_types import TF_MESSAGE
from v2vlc_core.runtime.frames import Cdr, SceneClock, StampReader
from v2vlc_core.runtime.status import StatusFile
from v2vlc_core.scenes.bag import qos_yaml, rosbag2_metadata, type_hash
from v2vlc_core.topics import TF, TF_STATIC, is_replayed_topic
from v2vlc_ros.convert import get_message_class
from v2vlc_ros.node_util import QOS, STATIC_QOS, declare_params, run_node


def _qos_dict(q) -> dict:
    """An rclpy QoSProfile -> the dict of ``scenes.bag.qos_yaml``."""
    return {"history": q.history.name.lower(), "depth": q.depth, "reliability": q.reliability.name.lower(),
            "durability": q.durability.name.lower(), "liveliness": q.liveliness.name.lower(),
            "deadline": q.deadline.nanoseconds, "lifespan": q.lifespan.nanoseconds,
            "liveliness_lease_duration": q.liveliness_lease_duration.nanoseconds}


class Recorder(Node):
    def __init__(self) -> None:
        super().__init__("recorder")
        from mcap.writer import CompressionType, Writer

        p = declare_params(self, RecorderParams)
        self.out, specs = p.out, list(p.topics)
        self.status = StatusFile(p.status_out)
        if not self.out or not specs:
            raise ValueError("recorder: parameters out and topics are required")
        self.file = open(self.out, "wb")
        # LZ4 chunks: a live recorder beside the vehicle's nodes. zstd (level 3) took 13 ms of CPU
        # per 867 kB scan here (ratio 0.72), LZ4 2.6 ms (0.86)
        self.writer = Writer(self.file, compression=CompressionType.LZ4)
        self.writer.start(profile="ros2", library="v2vlc recorder")
        self.cdr = Cdr()
        self.stamp_of, self.clock = StampReader(self.cdr), SceneClock()
        self.counts: dict[str, int] = defaultdict(int)
        self.topics: dict[str, str] = {}
        self.hashes: dict[str, str] = {}
        self.qos: dict[str, str] = {}
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.subs = []
        for spec in [*specs, f"{TF}={TF_MESSAGE}", f"{TF_STATIC}={TF_MESSAGE}"]:
            topic, type_name = parse_topic_spec(spec)
            if type_name is None:
                raise ValueError(f"recorder: topic entry {spec!r} needs '=pkg/msg/Type'")
            if topic in self.topics:   # /tf listed in ``topics`` too
                continue
            self.topics[topic] = type_name
            self.subs.append(self.create_subscription(get_message_class(type_name), topic,
                                                      lambda data, t=topic: self._on(t, data),
                                                      STATIC_QOS if topic == TF_STATIC else QOS, raw=True))
        self.t_first = self.t_last = None
        self.held: list = []   # messages before the replay's first frame
        self.timer = self.create_timer(0.2, lambda: self.status.write(self.stats()))
        self.finished = False

    def _channel(self, topic: str) -> int:
        """The MCAP channel of ``topic``, registered on first use with its publishers' QoS."""
        if topic not in self.channels:
            type_name = self.topics[topic]
            if type_name not in self.schemas:
                text = self.cdr.definition(type_name)
                self.schemas[type_name] = self.writer.register_schema(type_name, "ros2msg", text.encode())
                self.hashes[type_name] = type_hash(type_name, {type_name: text}) or ""
            try:
                qos = qos_yaml([_qos_dict(i.qos_profile) for i in self.get_publishers_info_by_topic(topic)])
            except Exception:   # noqa: BLE001 - at shutdown the graph may be gone: no QoS known
                qos = ""
            self.qos[topic] = qos
            meta = {"offered_qos_profiles": qos}
            if self.hashes[type_name]:
                meta["topic_type_hash"] = self.hashes[type_name]
            self.channels[topic] = self.writer.register_channel(topic, "cdr", self.schemas[type_name], meta)
        return self.channels[topic]

    def _write(self, topic: str, data: bytes, stamp: int) -> None:
        self.writer.add_message(self._channel(topic), log_time=stamp, publish_time=stamp,
                                sequence=self.counts[topic], data=data)
        self.counts[topic] += 1
        self.t_first = stamp if self.t_first is None else min(self.t_first, stamp)
        self.t_last = stamp if self.t_last is None else max(self.t_last, stamp)

    def _on(self, topic: str, data: bytes) -> None:
        data, type_name = bytes(data), self.topics[topic]
        stamp = self.clock.log_time(topic, self.stamp_of(type_name, data))
        if stamp is None:
            self.held.append((topic, data))
            return
        for held in self.held:
            self._write(*held, self.clock.now)
        self.held.clear()
        self._write(topic, data, stamp)

    def stats(self) -> dict:
        ready = all(s.get_publisher_count() > 0 for s in self.subs if not is_replayed_topic(s.topic_name))
        return {"out": self.out, "ready": ready, "messages": dict(self.counts)}

    def finish(self) -> None:
        """Write the rosbag2 metadata record and the summary; idempotent."""
        if self.finished:
            return
        self.finished = True
        for topic in self.topics:   # topics without a message are listed too
            self._channel(topic)
        start = self.t_first or 0
        dur = (self.t_last or start) - start
        meta = rosbag2_metadata(os.path.basename(self.out), self.topics, self.counts, self.hashes, start, dur,
                                sum(self.counts.values()), qos=self.qos)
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
