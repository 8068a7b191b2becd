"""cav_node: one connected vehicle's feature extractor (a thin wrapper over v2vlc_core.runtime).

Inputs (in this vehicle's own ROS 2 domain):
  ``/cav_<id>/lidar/points``  sensor_msgs/PointCloud2 (x, y, z, intensity float32, sensor frame)
  ``/cav_<id>/pose``          v2vlc_msgs/VehicleMeta  (this vehicle's LiDAR pose per scan stamp)
  ``/cav_<ego>/pose``         v2vlc_msgs/VehicleMeta  (the EGO's pose, brought into this domain by
                              this vehicle's v2v_link from the ego's link: V2V metadata sharing)
For every scan stamp that has all three, ``CavProcessor.process`` projects the points into the
ego LiDAR frame, pillarises, encodes (backbone + shrink header) and the codec packs the tensor;
the result goes out as v2vlc_msgs/FeatureMap on ``/cav_<id>/feature`` (header stamp = scan
stamp, frame_id = ``cav_<ego>_lidar``, sender/ego ids, seq, the epoch - random per start -,
sender_pose, and with a key its chunk digests and signature), which the link
forwards to the ego. Scans wait (bounded, ``max_pending``) for their poses; the oldest are dropped.

Parameters: ``vehicle_id``, ``ego_id``, ``checkpoint``, ``codec`` (raw | fp16 | int8 | zlib+...),
``points_topic`` / ``pose_topic`` / ``ego_pose_topic`` / ``feature_topic`` (defaults above),
``max_pending`` (16), ``threads`` (torch threads, 1), ``private_key`` (this vehicle's key from
``v2vlc keys make``: every feature is signed, ``security.auth``; empty: unsigned), ``hops_out``
(per-frame hop marks, ``runtime.hops``: scan received, computing, published), ``standby_trigger``
(a warm spare: model loaded and warmed up, it joins the graph only once this file exists),
``status_out`` (JSON status/stats file,
rewritten while running; ``ready`` is true once the ego-pose input has a publisher (the link)
and the feature output a subscriber). Prints ``CAV_NODE_STATS <json>`` at shutdown.

Start::

    .venv/bin/python -m v2vlc_core.rosenv run cav_node --ros-args -p vehicle_id:=1 -p ego_id:=0 \\
        -p checkpoint:=v2vlc_core/checkpoints/cpu_rt_v2vam_lcrn__lossy.pt
"""

from __future__ import annotations

import sys
import time
from collections import OrderedDict, defaultdict

from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from v2vlc_msgs.msg import FeatureMap, VehicleMeta

from v2vlc_core.graph.params import CavParams
from v2vlc_core.runtime.hops import HopLog
from v2vlc_core.runtime.status import StatusFile, percentiles, wait_for_file
from v2vlc_core.scenes.bag import decode_cloud
from v2vlc_core.topics import FEATURE, POINTS, POSE, lidar_frame, vehicle_topic
from v2vlc_ros.convert import feature_msg, stamp_ns
from v2vlc_ros.node_util import QOS, declare_params, run_node


class CavNode(Node):
    """See the module docstring."""

    def __init__(self) -> None:
        super().__init__("cav_node")
        p = declare_params(self, CavParams)
        self.vid, self.ego = p.vehicle_id, p.ego_id
        if not self.vid or not self.ego or not p.checkpoint:
            raise ValueError("cav_node: parameters vehicle_id, ego_id and checkpoint are required")
        if self.vid == self.ego:
            raise ValueError(f"cav_node: vehicle_id {self.vid!r} is the ego; run ego_node for it")
        dp = self.declare_parameter   # topic names default from the vehicle ids
        points_topic = str(dp("points_topic", vehicle_topic(self.vid, POINTS)).value)
        pose_topic = str(dp("pose_topic", vehicle_topic(self.vid, POSE)).value)
        ego_pose_topic = str(dp("ego_pose_topic", vehicle_topic(self.ego, POSE)).value)
        feature_topic = str(dp("feature_topic", vehicle_topic(self.vid, FEATURE)).value)
        self.max_pending = p.max_pending
        self.status = StatusFile(p.status_out)
        self.hops = HopLog(p.hops_out)

        import torch

        from v2vlc_core.checkpoint import load_model
        from v2vlc_core.runtime import CavProcessor
        from v2vlc_core.security import Signer, new_epoch

        torch.set_num_threads(max(1, p.threads))
        model, cfg, _ = load_model(p.checkpoint)
        self.signer = Signer.from_file(p.private_key) if p.private_key else None
        self.epoch = new_epoch()   # this start's session: the ego does not take our seq 0 for a replay
        self.proc = CavProcessor(model, cfg, codec=p.codec)
        warm = self.proc.warm_up()   # before `ready`: the first real scan must not pay for it
        self.frame_id = lidar_frame(self.ego)
        if p.standby_trigger:   # a warm spare: everything slow is done; join when the supervisor says
            self.get_logger().info(f"cav_node {self.vid}: standby (warmed up in {warm:.2f} s), "
                                   f"waiting for {p.standby_trigger}")
            waited = wait_for_file(p.standby_trigger)
            self.epoch = new_epoch()   # a new session from the moment it joins
            self.get_logger().info(f"cav_node {self.vid}: taking over after {waited:.2f} s in standby")

        self.scans: OrderedDict[int, object] = OrderedDict()
        self.own_pose: OrderedDict[int, object] = OrderedDict()
        self.ego_pose: OrderedDict[int, object] = OrderedDict()
        self.seq = 0
        self.counts: dict[str, int] = defaultdict(int)
        self.timings: dict[str, list] = defaultdict(list)
        self.bytes_out = 0

        self.pub = self.create_publisher(FeatureMap, feature_topic, QOS)
        self.subs = [
            self.create_subscription(PointCloud2, points_topic, self._on_scan, QOS),
            self.create_subscription(VehicleMeta, pose_topic, lambda m: self._on_pose(m, self.own_pose), QOS),
            self.create_subscription(VehicleMeta, ego_pose_topic, lambda m: self._on_pose(m, self.ego_pose), QOS),
        ]
        self.topics = {"points": points_topic, "pose": pose_topic, "ego_pose": ego_pose_topic,
                       "feature": feature_topic}
        self.timer = self.create_timer(0.2, self._write_status)
        self.get_logger().info(f"cav_node {self.vid} -> ego {self.ego}: {self.topics}, codec {p.codec}, "
                               f"feature {self.proc.shape}, epoch {self.epoch}, "
                               f"{'signed' if self.signer else 'UNSIGNED'}, warmed up in {warm:.2f} s")

    # -------------------------------------------------------------------- inputs
    def _bound(self, d: OrderedDict, what: str) -> None:
        while len(d) > self.max_pending:
            d.popitem(last=False)
            self.counts[f"dropped_{what}"] += 1

    def _on_scan(self, msg) -> None:
        s = stamp_ns(msg.header)
        self.counts["scans"] += 1
        self.scans[s] = (msg, time.time_ns())
        self._bound(self.scans, "scan")
        self._try(s)

    def _on_pose(self, msg, store: OrderedDict) -> None:
        s = stamp_ns(msg.header)
        store[s] = msg
        self._bound(store, "pose")
        self._try(s)

    # -------------------------------------------------------------------- compute
    def _try(self, s: int) -> None:
        if s not in self.scans or s not in self.own_pose or s not in self.ego_pose:
            return
        msg, t_rx = self.scans.pop(s)
        own, ego = self.own_pose[s], self.ego_pose[s]
        feature_topic = self.topics["feature"]
        self.hops.mark("scan_rx", feature_topic, s, t_rx)
        self.hops.mark("compute_start", feature_topic, s)
        t0 = time.perf_counter()
        try:
            pts = decode_cloud(msg, f"scan {s}")
            payload = self.proc.process(pts, list(own.lidar_pose), list(ego.lidar_pose))
        except Exception as exc:  # noqa: BLE001 - one bad scan must not stop the vehicle
            self.counts["errors"] += 1
            self.get_logger().error(f"scan {s}: {exc!r}")
            return
        t1 = time.perf_counter()
        out = feature_msg(payload, msg.header, self.frame_id, self.vid, self.ego, self.seq, own.pose,
                          epoch=self.epoch, signer=self.signer)
        t_sign = time.perf_counter()
        self.pub.publish(out)
        t2 = time.perf_counter()
        self.hops.mark("feature_pub", feature_topic, s)
        self.timings["message_ms"].append((t_sign - t1) * 1e3)   # the message, with its signature if signed
        self.seq += 1
        self.counts["published"] += 1
        self.bytes_out += len(payload.data)
        for k, v in payload.timings.items():
            self.timings[k].append(v)
        self.timings["publish_ms"].append((t2 - t1) * 1e3)
        self.timings["node_ms"].append((t2 - t0) * 1e3)
        self.timings["wait_ms"].append((time.time_ns() - t_rx) / 1e6 - (t2 - t0) * 1e3)
        for d in (self.own_pose, self.ego_pose):
            for old in [k for k in d if k <= s]:
                del d[old]

    # -------------------------------------------------------------------- status
    def ready(self) -> bool:
        """The V2V side is wired: the link publishes the ego pose here and takes our features
        (the scan/own-pose publishers are the replay's, checked by its own start barrier)."""
        return self.subs[2].get_publisher_count() > 0 and self.pub.get_subscription_count() > 0

    def stats(self) -> dict:
        return {"vehicle_id": self.vid, "ego_id": self.ego, "ready": self.ready(), "epoch": self.epoch,
                "signed": self.signer is not None, **self.counts,
                "bytes_out": self.bytes_out,
                "bytes_per_frame": self.bytes_out / max(1, self.counts["published"]),
                "timings_ms": {k: percentiles(v) for k, v in self.timings.items()}}

    def _write_status(self) -> None:
        self.status.write(self.stats())


def _on_exit(node) -> None:
    node.hops.close()
    node.status.final("CAV_NODE_STATS", node.stats())


def main(args=None) -> int:
    return run_node("cav_node", CavNode, args, on_exit=_on_exit)

if __name__ == "__main__":
    sys.exit(main())
