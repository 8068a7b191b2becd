"""bag_replay: play a scene MCAP into every vehicle's own ROS 2 domain, from one process.

One rclpy ``Context`` per vehicle domain (``rclpy.init(context=..., domain_id=D)``), each with its own
node and publishers, so vehicle ``k``'s topics (``/cav_<k>/...``: lidar/points, pose, ground_truth)
appear only in domain ``domains[i]`` of ``vehicles[i] == k``. The CDR bytes of the bag are published as
they are (raw publish, no re-serialisation). The plan is ``v2vlc_core.runtime.replay``: frames (the
bag's distinct ``log_time`` values; pose, ground truth, then the point clouds inside one), streamed
from the file one at a time (memory independent of the bag's length), vehicles and domains, pacing,
and the re-stamped passes of ``loop``. A bag that cannot be read (truncated, corrupt) is one
error line and exit code 2.

Start barrier: before the first frame, every publisher whose topic ends with one of ``barrier_topics``
waits until it has at least ``expect_subscribers`` matched subscriptions (and, when pacing, the pace
topic until it has a publisher), up to ``barrier_timeout`` s (then: exit code 3 if ``barrier_strict``,
else a warning and go). Rate: ``rate > 0`` plays at ``rate`` x the recorded rate; ``rate == 0`` plays as fast as the graph
consumes: after each frame it waits (up to ``pace_timeout`` s) for a message on ``pace_topic`` (of type
``pace_type``, in domain ``pace_domain``) whose header stamp equals the frame's stamp; ``v2vlc up``
paces on the ego's /diagnostics, its last output of a frame.

Parameters: ``bag`` (path), ``vehicles`` (ids, default all ``cav_<id>`` in the bag), ``domains`` (one
per vehicle; default ``ROS_DOMAIN_ID`` for all), ``rate`` (1.0), ``pace_topic`` (""), ``pace_type``
("v2vlc_msgs/msg/Detection3DArray"), ``pace_domain`` (-1 = the first vehicle's), ``pace_timeout`` (5.0),
``barrier_topics`` (["lidar/points"]), ``expect_subscribers`` (1), ``barrier_timeout`` (30.0),
``barrier_strict`` (false), ``barrier_counts`` (``"topic=n"`` entries: that topic needs n subscribers),
``timings_out`` (JSON file: per frame the scan stamp and the wall time it was published, for end-to-end
latency), ``frames`` (0 = all), ``start_frame`` (0), ``loop`` (1: play the frames that many times),
``sync_dir`` / ``sync_count`` (replays of vehicles in separate network namespaces: each says ready
there after its barrier, all play frame 0 together), ``linger`` (1.0 s before exit, so reliable readers
get the last samples). Prints ``BAG_REPLAY_DONE <json>`` at the end. Start::

    .venv/bin/python -m v2vlc_core.rosenv run bag_replay --ros-args -p bag:=scene.mcap \\
        -p "vehicles:=['0','1']" -p "domains:=[40,41]" -p rate:=0.0 -p pace_topic:=/cav_0/detections
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections import defaultdict

import rclpy
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from v2vlc_core.errors import V2VLCError
from v2vlc_core.graph.params import ReplayParams
from v2vlc_core.runtime import replay
from v2vlc_core.scenes.bag import cdr_header_stamp_ns
from v2vlc_ros.convert import get_message_class
from v2vlc_ros.node_util import QOS, declare_params


class Replay:
    def __init__(self, args) -> None:
        self.args = args
        self.ctx0 = Context()
        rclpy.init(args=args, context=self.ctx0)
        self.ctrl = Node("bag_replay", context=self.ctx0)
        p = declare_params(self.ctrl, ReplayParams)
        self.bag, vehicles, domains = p.bag, list(p.vehicles), list(p.domains)
        self.rate, self.pace_topic, self.pace_type, pace_domain = p.rate, p.pace_topic, p.pace_type, p.pace_domain
        self.pace_timeout, self.barrier_topics, self.expect = p.pace_timeout, list(p.barrier_topics), p.expect_subscribers
        self.barrier_timeout, self.barrier_strict = p.barrier_timeout, p.barrier_strict
        self.max_frames, self.start_frame, self.linger, self.loop = p.frames, p.start_frame, p.linger, p.loop
        self.sync_dir, self.sync_count = p.sync_dir, p.sync_count
        # per-topic subscriber counts for the barrier: "topic=count" (overrides expect_subscribers)
        self.barrier_counts = replay.parse_counts(list(p.barrier_counts))
        self.timings_out = p.timings_out
        try:
            self.stream, self.domain_of = replay.plan(self.bag, vehicles, domains,
                                                      int(os.environ.get("ROS_DOMAIN_ID", "0")))
        except ValueError as exc:
            raise SystemExit(f"bag_replay: {exc}") from None
        self.nodes, self.contexts = {}, [self.ctx0]   # one context + node per distinct domain
        for d in sorted(set(self.domain_of.values())):
            self._node(d)
        self.pubs = {t: self.nodes[self.domain_of[v]].create_publisher(get_message_class(n), t, QOS)
                     for t, (n, v) in replay.topics_of(self.stream.topics, self.domain_of).items()}
        self.pace_stamps, self.pace_exec = set(), None
        if self.pace_topic:
            node = self._node(pace_domain if pace_domain >= 0 else next(iter(self.domain_of.values())))
            # a raw subscription keeps pacing cheap (only the header stamp is read)
            self.pace_sub = node.create_subscription(
                get_message_class(self.pace_type), self.pace_topic, self._on_pace, QOS, raw=True)
            self.pace_exec = SingleThreadedExecutor(context=node.context)
            self.pace_exec.add_node(node)
        self.log = self.ctrl.get_logger()

    def _node(self, domain: int) -> Node:
        """The node of ``domain`` (its own context, created on first use)."""
        if domain not in self.nodes:
            ctx = Context()
            rclpy.init(args=self.args, context=ctx, domain_id=domain)
            self.contexts.append(ctx)
            self.nodes[domain] = Node(f"bag_replay_d{domain}", context=ctx)
        return self.nodes[domain]

    def _on_pace(self, data: bytes) -> None:
        self.pace_stamps.add(cdr_header_stamp_ns(data))   # None (no header) never matches a frame

    def _spin(self, seconds: float) -> None:
        if self.pace_exec is not None:
            self.pace_exec.spin_once(timeout_sec=seconds)
        else:
            time.sleep(seconds)

    def barrier(self) -> bool:
        """Wait for the expected subscribers (and the pace publisher); True when all matched."""
        end = time.monotonic() + self.barrier_timeout
        while True:
            short = replay.barrier_short({t: p.get_subscription_count() for t, p in self.pubs.items()},
                                         self.barrier_topics, self.barrier_counts, self.expect)
            if self.pace_topic and self.pace_sub.get_publisher_count() < 1:
                short.append(self.pace_topic + " (publisher)")
            if not short:
                self.log.info("start barrier passed")
                return True
            if time.monotonic() > end:
                self.log.warning(f"start barrier timed out after {self.barrier_timeout} s: waiting for {short}")
                return False
            self._spin(0.05)

    def _publish(self, items, counts: dict) -> int | None:
        """One frame's messages; returns its scan stamp (ns) when it has a point cloud."""
        stamp = None
        for topic, _, data in items:
            if (pub := self.pubs.get(topic)) is None:
                continue
            pub.publish(data)
            counts[topic] += 1
            if topic.endswith("lidar/points") and stamp is None:
                stamp = cdr_header_stamp_ns(data)
        return stamp

    def _await_pace(self, i: int, stamp: int) -> bool:
        """Wait for the pace topic's message of ``stamp``; False (logged) after the timeout."""
        end = time.monotonic() + self.pace_timeout
        while stamp not in self.pace_stamps and time.monotonic() < end:
            self._spin(0.01)
        ok = stamp in self.pace_stamps
        if not ok:
            self.log.warning(f"frame {i}: no {self.pace_topic} for stamp {stamp} within {self.pace_timeout} s; going on")
        self.pace_stamps = {s for s in self.pace_stamps if s > stamp}   # bounded over a long run
        return ok

    def play(self) -> dict:
        frames = self.stream.frames(self.start_frame, self.max_frames, self.loop)
        counts, paced_ok, n = defaultdict(int), 0, 0
        if self.sync_dir:   # in step with the other vehicles' replays
            start = replay.sync_start(self.sync_dir, self.ctrl.get_name(), self.sync_count, self.barrier_timeout)
            if (late_s := replay.wait_until_wall(start, time.time_ns(), time.sleep)) > 0:
                self.log.warning(f"started {late_s:.2f} s after the common start: out of step")
        t_wall0 = time.monotonic()
        t_log0 = None
        sent = []   # per frame: scan stamp (ns) and the wall time its first message went out
        for i, (log_time, items) in enumerate(frames):
            t_log0 = log_time if t_log0 is None else t_log0
            n += 1
            time.sleep(replay.rate_wait(t_wall0, t_log0, log_time, self.rate, time.monotonic()))
            t_pub = time.time_ns()
            stamp = self._publish(items, counts)
            if stamp is not None:
                sent.append({"stamp_ns": stamp, "t_pub_ns": t_pub, "t_done_ns": time.time_ns()})
            if self.rate == 0 and self.pace_topic and stamp is not None:
                paced_ok += self._await_pace(i, stamp)
        if self.timings_out:
            with open(self.timings_out, "w") as f:
                json.dump(sent, f)
        time.sleep(self.linger)
        return {"frames": n, "messages": dict(counts), "paced": paced_ok,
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
    rep, rc = None, 0
    try:
        rep = Replay(args if args is not None else sys.argv)
        if not rep.barrier() and rep.barrier_strict:
            rc = 3
        else:
            print("BAG_REPLAY_DONE " + json.dumps(rep.play(), sort_keys=True), flush=True)
    except (KeyboardInterrupt, ExternalShutdownException):
        rc = 130
    except V2VLCError as exc:   # the bag cannot be read: one line, not a traceback
        print(f"bag_replay: error: {exc}", file=sys.stderr, flush=True)
        rc = 2
    finally:
        if rep is not None:
            rep.close()
    return rc


if __name__ == "__main__":
    sys.exit(main())
