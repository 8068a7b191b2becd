"""bag_replay: play a scene MCAP into every vehicle's own ROS 2 domain, from one process.

One rclpy ``Context`` per vehicle domain (``rclpy.init(context=..., domain_id=D)``), each with its own
node, so vehicle ``k``'s topics (``/cav_<k>/...``: lidar/points, pose, ground_truth) appear only in
domain ``domains[i]`` of ``vehicles[i] == k``, published as the bag's CDR bytes (raw). Every domain
also gets ``/tf`` (per frame, first: ``world -> cav_<k>_base_link -> cav_<k>_lidar`` of its vehicles' poses) and,
latched, ``/tf_static``, from ``v2vlc_core.runtime.frames.ReplayTf``. The plan is
``v2vlc_core.runtime.replay``: frames (the bag's distinct ``log_time`` values; pose, ground truth,
then the clouds), streamed one at a time, vehicles and domains, pacing, the re-stamped passes of
``loop``. A bag that cannot be read (truncated, corrupt) is one error line and exit code 2.

Start barrier: before the first frame, every publisher whose topic ends with one of ``barrier_topics``
(or is named in ``barrier_counts``; ``/tf``: in its own, the ego's, domain) waits for its matched subscriptions (and, when
pacing, the pace topic for a publisher), up to ``barrier_timeout`` s (then exit code 3 if
``barrier_strict``, else a warning). ``rate > 0`` plays at ``rate`` x the recorded rate; ``rate == 0``
as fast as the graph consumes: after each frame it waits (up to ``pace_timeout`` s) for a message on
``pace_topic`` (in domain ``pace_domain``) whose header stamp is the frame's (``v2vlc up`` paces on the
ego's /diagnostics, its last output of a frame). ``timings_out``: per frame the scan stamp and the
wall time it went out; ``sync_dir`` / ``sync_count``: replays in separate network namespaces play
frame 0 together. Parameters and defaults: ``v2vlc_core.graph.params.ReplayParams``. Prints
``BAG_REPLAY_DONE <json>`` at the end. Start::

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
from v2vlc_core.msg_types import TF_MESSAGE
from v2vlc_core.runtime import replay
from v2vlc_core.runtime.frames import ReplayTf
from v2vlc_core.scenes.bag import cdr_header_stamp_ns
from v2vlc_core.topics import TF, TF_STATIC
from v2vlc_ros.convert import get_message_class
from v2vlc_ros.node_util import QOS, STATIC_QOS, declare_params


class Replay:
    def __init__(self, args) -> None:
        self.args = args
        self.ctx0 = Context()
        rclpy.init(args=args, context=self.ctx0)
        self.ctrl = Node("bag_replay", context=self.ctx0)
        self.p = p = declare_params(self.ctrl, ReplayParams)
        self.barrier_counts = replay.parse_counts(list(p.barrier_counts))   # "topic=count" entries
        try:
            self.own_domain = int(os.environ.get("ROS_DOMAIN_ID", "0"))   # the ego's: the recorder's
            self.stream, self.domain_of = replay.plan(p.bag, list(p.vehicles), list(p.domains), self.own_domain)
        except ValueError as exc:
            raise SystemExit(f"bag_replay: {exc}") from None
        self.nodes, self.contexts = {}, [self.ctx0]   # one context + node per distinct domain
        for d in sorted(set(self.domain_of.values())):
            self._node(d)
        self.pubs = {t: self.nodes[self.domain_of[v]].create_publisher(get_message_class(n), t, QOS)
                     for t, (n, v) in replay.topics_of(self.stream.topics, self.domain_of).items()}
        self.tf, tf_type = ReplayTf(self.domain_of), get_message_class(TF_MESSAGE)
        self.tf_pubs = {d: (node.create_publisher(tf_type, TF, QOS), node.create_publisher(tf_type, TF_STATIC, STATIC_QOS))
                        for d, node in self.nodes.items()}
        self.pace_stamps, self.pace_exec = set(), None
        if p.pace_topic:
            node = self._node(p.pace_domain if p.pace_domain >= 0 else next(iter(self.domain_of.values())))
            self.pace_sub = node.create_subscription(   # raw: only the header stamp is read
                get_message_class(p.pace_type), p.pace_topic, self._on_pace, QOS, raw=True)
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
        self.pace_exec.spin_once(timeout_sec=seconds) if self.pace_exec is not None else time.sleep(seconds)

    def barrier(self) -> bool:
        """Wait for the expected subscribers (and the pace publisher); True when all matched."""
        end = time.monotonic() + self.p.barrier_timeout
        while True:
            counts = {t: p.get_subscription_count() for t, p in self.pubs.items()}
            counts[TF] = self.tf_pubs[self.own_domain][0].get_subscription_count() if self.own_domain in self.tf_pubs else 0
            short = replay.barrier_short(counts, self.p.barrier_topics, self.barrier_counts, self.p.expect_subscribers)
            if self.p.pace_topic and self.pace_sub.get_publisher_count() < 1:
                short.append(self.p.pace_topic + " (publisher)")
            if not short:
                self.log.info("start barrier passed")
                return True
            if time.monotonic() > end:
                self.log.warning(f"start barrier timed out after {self.p.barrier_timeout} s: waiting for {short}")
                return False
            self._spin(0.05)

    def _publish(self, items, counts: dict) -> int | None:
        """One frame's /tf, then its messages; returns its scan stamp (ns) when it has a point cloud."""
        stamp = None
        for domain, data in self.tf.frame(items).items():
            self.tf_pubs[domain][0].publish(data)
            counts[TF] += 1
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
        end = time.monotonic() + self.p.pace_timeout
        while stamp not in self.pace_stamps and time.monotonic() < end:
            self._spin(0.01)
        ok = stamp in self.pace_stamps
        if not ok:
            self.log.warning(f"frame {i}: no {self.p.pace_topic} for stamp {stamp} within {self.p.pace_timeout} s; going on")
        self.pace_stamps = {s for s in self.pace_stamps if s > stamp}   # bounded over a long run
        return ok

    def play(self) -> dict:
        frames = self.stream.frames(self.p.start_frame, self.p.frames, self.p.loop)
        counts, paced_ok, n = defaultdict(int), 0, 0
        if self.p.sync_dir:   # in step with the other vehicles' replays
            start = replay.sync_start(self.p.sync_dir, self.ctrl.get_name(), self.p.sync_count, self.p.barrier_timeout)
            if (late_s := replay.wait_until_wall(start, time.time_ns(), time.sleep)) > 0:
                self.log.warning(f"started {late_s:.2f} s after the common start: out of step")
        t_wall0, t_log0 = time.monotonic(), None
        sent = []   # per frame: scan stamp (ns) and the wall time its first message went out
        for i, (log_time, items) in enumerate(frames):
            if t_log0 is None:   # the first frame: the fixed transforms once, stamped with it
                t_log0 = log_time
                for _, static in self.tf_pubs.values():
                    static.publish(self.tf.static(log_time))
                    counts[TF_STATIC] += 1
            n += 1
            time.sleep(replay.rate_wait(t_wall0, t_log0, log_time, self.p.rate, time.monotonic()))
            t_pub = time.time_ns()
            stamp = self._publish(items, counts)
            if stamp is not None:
                sent.append({"stamp_ns": stamp, "t_pub_ns": t_pub, "t_done_ns": time.time_ns()})
            if self.p.rate == 0 and self.p.pace_topic and stamp is not None:
                paced_ok += self._await_pace(i, stamp)
        if self.p.timings_out:
            with open(self.p.timings_out, "w") as f:
                json.dump(sent, f)
        time.sleep(self.p.linger)
        return {"frames": n, "messages": dict(counts), "paced": paced_ok,
                "wall_s": round(time.monotonic() - t_wall0, 3), "domains": self.domain_of}

    def close(self) -> None:
        if self.pace_exec is not None:
            self.pace_exec.shutdown()
        for node in [*self.nodes.values(), self.ctrl]:
            node.destroy_node()
        for ctx in self.contexts:
            if ctx.ok():
                rclpy.shutdown(context=ctx)


def main(args=None) -> int:
    rep, rc = None, 0
    try:
        rep = Replay(args if args is not None else sys.argv)
        if not rep.barrier() and rep.p.barrier_strict:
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
