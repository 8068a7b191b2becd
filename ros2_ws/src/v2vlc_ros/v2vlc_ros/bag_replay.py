"""bag_replay: play a scene MCAP into every vehicle's own ROS 2 domain, from one process.

One rclpy ``Context`` per vehicle domain (``rclpy.init(context=..., domain_id=D)``), each with
its own node and publishers, so vehicle ``k``'s topics (``/cav_<k>/...``: lidar/points, pose,
ground_truth) appear only in domain ``domains[i]`` of ``vehicles[i] == k``. The CDR bytes of the
bag are published as they are (raw publish, no re-serialisation).

Frames are the bag's distinct ``log_time`` values (scene bags stamp every message of a scan
with the scan stamp). Inside a frame: pose, then ground truth, then the point clouds last (so
a CAV node has the ego's pose before the points it must project).

Start barrier: before the first frame, every publisher whose topic ends with one of
``barrier_topics`` waits until it has at least ``expect_subscribers`` matched subscriptions
(and, when pacing, the pace topic until it has a publisher), up to ``barrier_timeout`` s
(then: exit code 3 if ``barrier_strict``, else a warning and go).

Rate: ``rate > 0`` plays at ``rate`` x the recorded rate; ``rate == 0`` plays as fast as the
graph consumes: after each frame it waits (up to ``pace_timeout`` s) for a message on
``pace_topic`` (of type ``pace_type``, in domain ``pace_domain``) whose header stamp equals the
frame's stamp; ``v2vlc up`` paces on the ego's /diagnostics, its last output of a frame.

Parameters: ``bag`` (path), ``vehicles`` (ids, default all ``cav_<id>`` in the bag),
``domains`` (one per vehicle; default ``ROS_DOMAIN_ID`` for all), ``rate`` (1.0),
``pace_topic`` (""), ``pace_type`` ("v2vlc_msgs/msg/Detection3DArray"), ``pace_domain`` (-1 = the first vehicle's), ``pace_timeout`` (5.0),
``barrier_topics`` (["lidar/points"]), ``expect_subscribers`` (1), ``barrier_timeout`` (30.0),
``barrier_strict`` (false), ``barrier_counts`` (``"topic=n"`` entries: that topic needs n
subscribers), ``timings_out`` (JSON file: per frame the scan stamp and the wall time it was
published, for end-to-end latency), ``frames`` (0 = all), ``start_frame`` (0), ``linger`` (1.0 s before
exit, so reliable readers get the last samples). Prints ``BAG_REPLAY_DONE <json>`` at the end.

Start::

    .venv/bin/python -m v2vlc_core.rosenv run bag_replay --ros-args -p bag:=scene.mcap \\
        -p "vehicles:=['0','1']" -p "domains:=[40,41]" -p rate:=0.0 -p pace_topic:=/cav_0/detections
"""

from __future__ import annotations

import importlib
import json
import os
import struct
import sys
import time
from collections import defaultdict

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

QOS = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE)
ORDER = {"pose": 0, "ground_truth": 1}   # anything else in between; lidar/points last


def get_message_class(type_name: str):
    pkg, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def header_stamp(cdr: bytes) -> tuple[int, int] | None:
    """(sec, nanosec) of a CDR message whose first field is a std_msgs/Header (little endian)."""
    if len(cdr) < 12 or cdr[1] != 1:   # encapsulation CDR_LE = 00 01
        return None
    return struct.unpack_from("<iI", cdr, 4)


def vehicle_of(topic: str) -> str | None:
    first = topic.strip("/").split("/")[0]
    return first[4:] if first.startswith("cav_") else None


def load_frames(path: str):
    """[(log_time, [(topic, type_name, data), ...]), ...] in time order, plus the bag's metadata."""
    from mcap.reader import make_reader

    frames: dict[int, list] = defaultdict(list)
    with open(path, "rb") as f:
        reader = make_reader(f)
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            frames[message.log_time].append((channel.topic, schema.name, bytes(message.data)))

    def rank(item):
        kind = "/".join(item[0].strip("/").split("/")[1:])
        return (ORDER.get(kind, 5 if kind == "lidar/points" else 2), item[0])

    return [(t, sorted(frames[t], key=rank)) for t in sorted(frames)], meta


class Replay:
    def __init__(self, args) -> None:
        self.ctx0 = Context()
        rclpy.init(args=args, context=self.ctx0)
        self.ctrl = Node("bag_replay", context=self.ctx0)
        dyn = ParameterDescriptor(dynamic_typing=True)
        dp = self.ctrl.declare_parameter
        self.bag = str(dp("bag", "").value)
        vehicles = [str(v) for v in (dp("vehicles", [""], dyn).value or []) if str(v)]
        domains = [int(d) for d in (dp("domains", [-1]).value or []) if int(d) >= 0]
        self.rate = float(dp("rate", 1.0).value)
        self.pace_topic = str(dp("pace_topic", "").value)
        self.pace_type = str(dp("pace_type", "v2vlc_msgs/msg/Detection3DArray").value)
        pace_domain = int(dp("pace_domain", -1).value)
        self.pace_timeout = float(dp("pace_timeout", 5.0).value)
        self.barrier_topics = [t for t in dp("barrier_topics", ["lidar/points"]).value if t]
        self.expect = int(dp("expect_subscribers", 1).value)
        self.barrier_timeout = float(dp("barrier_timeout", 30.0).value)
        self.barrier_strict = bool(dp("barrier_strict", False).value)
        self.max_frames = int(dp("frames", 0).value)
        self.start_frame = int(dp("start_frame", 0).value)
        self.linger = float(dp("linger", 1.0).value)
        # per-topic subscriber counts for the barrier: "topic=count" (overrides expect_subscribers)
        self.barrier_counts = {}
        for spec in dp("barrier_counts", [""]).value:
            if spec:
                t, _, n = spec.rpartition("=")
                self.barrier_counts[t] = int(n)
        self.timings_out = str(dp("timings_out", "").value)
        if not self.bag or not os.path.isfile(self.bag):
            raise SystemExit(f"bag_replay: parameter bag must name an MCAP file, got {self.bag!r}")
        self.frames, self.meta = load_frames(self.bag)
        in_bag = sorted({v for _, items in self.frames for t, _, _ in items if (v := vehicle_of(t))})
        self.vehicles = vehicles or in_bag
        unknown = [v for v in self.vehicles if v not in in_bag]
        if unknown:
            raise SystemExit(f"bag_replay: vehicles {unknown} not in {self.bag} (has {in_bag})")
        env_domain = int(os.environ.get("ROS_DOMAIN_ID", "0"))
        if not domains:
            domains = [env_domain] * len(self.vehicles)
        if len(domains) != len(self.vehicles):
            raise SystemExit(f"bag_replay: {len(domains)} domains for {len(self.vehicles)} vehicles")
        self.domain_of = dict(zip(self.vehicles, domains))
        # one context + node per distinct domain
        self.nodes: dict[int, Node] = {}
        self.contexts: list[Context] = [self.ctx0]
        for d in sorted(set(domains)):
            ctx = Context()
            rclpy.init(args=args, context=ctx, domain_id=d)
            self.contexts.append(ctx)
            self.nodes[d] = Node(f"bag_replay_d{d}", context=ctx)
        self.pubs: dict[str, object] = {}
        for _, items in self.frames:
            for topic, type_name, _ in items:
                v = vehicle_of(topic)
                if v in self.domain_of and topic not in self.pubs:
                    node = self.nodes[self.domain_of[v]]
                    self.pubs[topic] = node.create_publisher(get_message_class(type_name), topic, QOS)
        self.pace_stamps: set[tuple[int, int]] = set()
        self.pace_exec = None
        if self.pace_topic:
            d = pace_domain if pace_domain >= 0 else domains[0]
            if d not in self.nodes:
                ctx = Context()
                rclpy.init(args=args, context=ctx, domain_id=d)
                self.contexts.append(ctx)
                self.nodes[d] = Node(f"bag_replay_d{d}", context=ctx)
            node = self.nodes[d]
            # a raw subscription keeps pacing cheap (only the header stamp is read)
            self.pace_sub = node.create_subscription(
                get_message_class(self.pace_type), self.pace_topic, lambda data: self._on_pace(data), QOS,
                raw=True)
            self.pace_exec = SingleThreadedExecutor(context=node.context)
            self.pace_exec.add_node(node)
        self.log = self.ctrl.get_logger()

    def _on_pace(self, data: bytes) -> None:
        st = header_stamp(data)
        if st is not None:
            self.pace_stamps.add(tuple(st))

    def _spin(self, seconds: float) -> None:
        if self.pace_exec is not None:
            self.pace_exec.spin_once(timeout_sec=seconds)
        else:
            time.sleep(seconds)

    def barrier(self) -> bool:
        """Wait for the expected subscribers (and the pace publisher); True when all matched."""
        waiting = [(t, p) for t, p in self.pubs.items()
                   if any(t.endswith(b) for b in self.barrier_topics) or t in self.barrier_counts]
        end = time.monotonic() + self.barrier_timeout
        while True:
            short = [t for t, p in waiting if p.get_subscription_count() < self.barrier_counts.get(t, self.expect)]
            if self.pace_topic and self.pace_sub.get_publisher_count() < 1:
                short.append(self.pace_topic + " (publisher)")
            if not short:
                self.log.info(f"start barrier passed: {len(waiting)} topic(s) matched")
                return True
            if time.monotonic() > end:
                self.log.warning(f"start barrier timed out after {self.barrier_timeout} s: waiting for {short}")
                return False
            self._spin(0.05)

    def play(self) -> dict:
        frames = self.frames[self.start_frame:]
        if self.max_frames > 0:
            frames = frames[: self.max_frames]
        counts: dict[str, int] = defaultdict(int)
        paced_ok = 0
        t_wall0 = time.monotonic()
        t_log0 = frames[0][0] if frames else 0
        sent = []   # per frame: scan stamp (ns) and the wall time its first message went out
        for i, (log_time, items) in enumerate(frames):
            if self.rate > 0:
                wait = t_wall0 + (log_time - t_log0) / 1e9 / self.rate - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
            stamp = None
            t_pub = time.time_ns()
            for topic, _, data in items:
                pub = self.pubs.get(topic)
                if pub is None:
                    continue
                pub.publish(data)
                counts[topic] += 1
                if topic.endswith("lidar/points") and stamp is None:
                    stamp = header_stamp(data)
            if stamp is not None:
                sent.append({"stamp_ns": stamp[0] * 1_000_000_000 + stamp[1], "t_pub_ns": t_pub,
                             "t_done_ns": time.time_ns()})
            if self.rate == 0 and self.pace_topic and stamp is not None:
                end = time.monotonic() + self.pace_timeout
                while tuple(stamp) not in self.pace_stamps and time.monotonic() < end:
                    self._spin(0.01)
                if tuple(stamp) in self.pace_stamps:
                    paced_ok += 1
                else:
                    self.log.warning(f"frame {i}: no {self.pace_topic} for stamp {stamp} within "
                                     f"{self.pace_timeout} s; going on")
        if self.timings_out:
            with open(self.timings_out, "w") as f:
                json.dump(sent, f)
        time.sleep(self.linger)
        return {"frames": len(frames), "messages": dict(counts), "paced": paced_ok,
                "wall_s": round(time.monotonic() - t_wall0, 3), "domains": self.domain_of}

    def close(self) -> None:
        if self.pace_exec is not None:
            self.pace_exec.shutdown()
        for node in self.nodes.values():
            node.destroy_node()
        self.ctrl.destroy_node()
        for ctx in self.contexts:
            if ctx.ok():
                rclpy.shutdown(context=ctx)


def main(args=None) -> int:
    rep = None
    rc = 0
    try:
        rep = Replay(args if args is not None else sys.argv)
        ok = rep.barrier()
        if not ok and rep.barrier_strict:
            rc = 3
        else:
            summary = rep.play()
            print("BAG_REPLAY_DONE " + json.dumps(summary, sort_keys=True), flush=True)
    except (KeyboardInterrupt, ExternalShutdownException):
        rc = 130
    finally:
        if rep is not None:
            rep.close()
    return rc


if __name__ == "__main__":
    sys.exit(main())
