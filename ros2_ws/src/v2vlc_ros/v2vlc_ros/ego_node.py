"""ego_node: the ego vehicle's cooperative detector (a thin wrapper over v2vlc_core.runtime).

Inputs (in the ego's own ROS 2 domain):
  ``/cav_<ego>/lidar/points`` sensor_msgs/PointCloud2 - its own scan -> its own feature (never lossy)
  ``/cav_<ego>/pose``         v2vlc_msgs/VehicleMeta - its own LiDAR pose per stamp (the ego's link
                              also forwards this topic to every CAV: V2V metadata sharing)
  ``/cav_<k>/feature``        v2vlc_msgs/FeatureMap, one topic per expected CAV k, republished into
                              this domain by the ego's v2v_link after the channel model
Every feature message is validated (``runtime.FeatureValidator``: unknown sender, wrong ego,
stale/future stamp, duplicate seq, dtype, shape, size, codec, NaN/Inf - rejected and counted,
never raised) and gathered per scan stamp (``runtime.FrameGatherer``) until all expected CAVs
delivered or ``deadline_s`` after the ego's own scan (``strict``: wait for all, give up after
``give_up_s``). CAVs whose ``sender_pose`` is farther than the config's ``comm_range`` from the
ego are not fused (the offline rule; at most ``max_cav`` agents, in the offline stacking order).
Fusion runs step by step as inputs arrive (``EgoProcessor.set_ego`` / ``add_cav``: V2VAM's
intra-vehicle attention on the own feature, LCRN repair + inter-vehicle attention per CAV
feature, in ``fusion_workers`` threads); when the frame is ready ``EgoProcessor.finish`` sums,
pools, runs the head and decodes (+ NMS), and for EVERY scan publishes:

  ``/cav_<ego>/detections``   v2vlc_msgs/Detection3DArray (scene-file ego LiDAR frame; fused and
                              missing vehicle ids)
  ``/cav_<ego>/markers``      visualization_msgs/MarkerArray (LINE_LIST box outlines, converted
                              to ROS right-handed coordinates - y mirrored - for Foxglove/RViz)
  ``/diagnostics``            diagnostic_msgs/DiagnosticArray (per-stage latency, CAVs fused, bytes
                              received, messages rejected by reason, gatherer counters)

Parameters: ``vehicle_id`` (the ego id), ``cav_ids`` (expected CAV ids), ``checkpoint``,
``deadline_s`` (0.1), ``strict`` (false), ``give_up_s`` (10.0; <= 0: never), ``max_age_s`` (2.0),
``max_future_s`` (0.5), ``threads`` (1, torch threads per step), ``fusion_workers`` (2: threads
running the early fusion steps side by side; 0 = in the executor thread), ``results_out`` (JSON
lines, one per frame: boxes at full precision, scores, ids, timings - the supervisor's source),
``ego_only_control`` (true: after publishing, also run the same model on the ego alone and write
those boxes to ``results_out`` - the supervisor's cooperation gain; never delays the detections),
``status_out`` (JSON status file;
``ready`` once every CAV feature topic has a publisher - the link). Prints ``EGO_NODE_STATS <json>`` at shutdown.

Start::

    .venv/bin/python -m v2vlc_core.rosenv run ego_node --ros-args -p vehicle_id:=0 \\
        -p "cav_ids:=['1','2']" -p checkpoint:=v2vlc_core/checkpoints/cpu_rt_v2vam_lcrn__lossy.pt
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections import OrderedDict, defaultdict

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from v2vlc_msgs.msg import Detection3D, Detection3DArray, FeatureMap, VehicleMeta
from visualization_msgs.msg import Marker, MarkerArray

from v2vlc_core.scenes.cooperative import cavs_in_range
from v2vlc_ros.node_util import (
    DYN,
    QOS,
    StatusFile,
    cloud_to_numpy,
    percentiles,
    run_node,
    set_stamp,
    stamp_ns,
    str_list,
)


def box_outline_points(box) -> list[tuple[float, float, float]]:
    """LINE_LIST vertex pairs of a box's 12 edges, in ROS right-handed coordinates (y mirrored)."""
    x, y, z, ln, w, h, yaw = (float(v) for v in box[:7])
    c, s = math.cos(yaw), math.sin(yaw)
    corners = []
    for dz in (-h / 2, h / 2):
        for dx, dy in ((ln / 2, w / 2), (ln / 2, -w / 2), (-ln / 2, -w / 2), (-ln / 2, w / 2)):
            corners.append((x + c * dx - s * dy, -(y + s * dx + c * dy), z + dz))
    edges = [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7)]
    return [corners[i] for e in edges for i in e]


class EgoNode(Node):
    """See the module docstring."""

    def __init__(self) -> None:
        super().__init__("ego_node")
        dp = self.declare_parameter
        self.vid = str(dp("vehicle_id", "", DYN).value or "")
        self.cav_ids = str_list(dp("cav_ids", [""], DYN).value)
        ckpt = str(dp("checkpoint", "").value)
        if not self.vid or not ckpt:
            raise ValueError("ego_node: parameters vehicle_id and checkpoint are required")
        if self.vid in self.cav_ids:
            raise ValueError(f"ego_node: cav_ids {self.cav_ids} contain the ego {self.vid!r}")
        deadline = float(dp("deadline_s", 0.1).value)
        strict = bool(dp("strict", False).value)
        give_up = float(dp("give_up_s", 10.0).value)
        max_age = float(dp("max_age_s", 2.0).value)
        max_future = float(dp("max_future_s", 0.5).value)
        threads = int(dp("threads", 1).value)
        workers = int(dp("fusion_workers", 2).value)
        points_topic = str(dp("points_topic", f"/cav_{self.vid}/lidar/points").value)
        pose_topic = str(dp("pose_topic", f"/cav_{self.vid}/pose").value)
        det_topic = str(dp("detections_topic", f"/cav_{self.vid}/detections").value)
        marker_topic = str(dp("markers_topic", f"/cav_{self.vid}/markers").value)
        results_out = str(dp("results_out", "").value)
        self.ego_only_control = bool(dp("ego_only_control", True).value)
        self.status = StatusFile(str(dp("status_out", "").value))

        import torch

        from v2vlc_core.checkpoint import load_model
        from v2vlc_core.runtime import EgoProcessor, FeatureValidator, FrameGatherer

        torch.set_num_threads(max(1, threads))
        model, cfg, _ = load_model(ckpt)
        self.cfg = cfg
        self.comm_range = float(cfg.data.comm_range)
        self.max_cav = int(cfg.data.max_cav)
        self.gather = FrameGatherer(self.cav_ids, deadline_s=deadline, strict=strict,
                                    give_up_s=give_up if give_up > 0 else None)
        self.ego = EgoProcessor(model, cfg, cav_order=self.gather.expected, workers=max(0, workers))
        self.validator = FeatureValidator(cfg.feature_shape, self.cav_ids, self.vid, max_age_s=max_age,
                                          max_future_s=max_future)
        warm = self.ego.warm_up(len(self.cav_ids))   # before `ready`: not on the first real frame
        self.frame_id = f"cav_{self.vid}_lidar"
        self.results = open(results_out, "w") if results_out else None

        self.scans: OrderedDict[int, tuple] = OrderedDict()
        self.poses: OrderedDict[int, list] = OrderedDict()
        self.latest_stamp: int | None = None
        self.sender_xy: dict[tuple[str, int], tuple[float, float]] = {}
        self.meta: dict[tuple[str, int], dict] = {}
        self.counts: dict[str, int] = defaultdict(int)
        self.timings: dict[str, list] = defaultdict(list)
        self.bytes_in: dict[str, int] = defaultdict(int)
        self.frames = 0
        # frames whose fusion has begun (runtime.FrameFusion), by stamp; bounded like the gatherer
        self.fusing: OrderedDict[int, object] = OrderedDict()
        self.fusing_max = 16

        self.det_pub = self.create_publisher(Detection3DArray, det_topic, QOS)
        self.marker_pub = self.create_publisher(MarkerArray, marker_topic, QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.subs = [self.create_subscription(PointCloud2, points_topic, self._on_scan, QOS),
                     self.create_subscription(VehicleMeta, pose_topic, self._on_pose, QOS)]
        self.feature_subs = [self.create_subscription(FeatureMap, f"/cav_{c}/feature",
                                                      self._on_feature, QOS) for c in self.cav_ids]
        self.timer = self.create_timer(0.005, self._poll)
        self.status_timer = self.create_timer(0.2, lambda: self.status.write(self.stats()))
        self.get_logger().info(f"ego_node {self.vid}: expects {self.gather.expected}, deadline {deadline} s, "
                               f"strict {strict}, feature {tuple(cfg.feature_shape)}, out {det_topic}, "
                               f"warmed up in {warm:.2f} s")

    # ------------------------------------------------------------------ own scan
    def _on_pose(self, msg) -> None:
        s = stamp_ns(msg.header)
        self.poses[s] = list(msg.lidar_pose)
        while len(self.poses) > 64:
            self.poses.popitem(last=False)
        self._own(s)

    def _on_scan(self, msg) -> None:
        s = stamp_ns(msg.header)
        self.counts["scans"] += 1
        self.scans[s] = (msg, time.time_ns(), time.monotonic())
        while len(self.scans) > 16:
            self.scans.popitem(last=False)
            self.counts["scans_without_pose"] += 1
        self._own(s)

    def _own(self, s: int) -> None:
        """Own feature as soon as the scan and its pose are both here."""
        if s not in self.scans or s not in self.poses:
            return
        msg, t_rx_ns, t_rx = self.scans.pop(s)
        info: dict = {}
        try:
            pts = cloud_to_numpy(msg)
            feat = self.ego.own_feature(pts, self.poses[s], timings=info)
        except Exception as exc:  # noqa: BLE001 - a bad own scan: count, log, go on
            self.counts["errors"] += 1
            self.get_logger().error(f"own scan {s}: {exc!r}")
            return
        self.latest_stamp = s if self.latest_stamp is None else max(self.latest_stamp, s)
        if self.gather.add_ego(s, now_s=time.monotonic(),
                               item={"feature": feat, "pose": self.poses[s], "t_rx_ns": t_rx_ns, "t_rx": t_rx,
                                     "own": {k: v for k, v in info.items() if k.endswith("_ms")}}):
            self._prepare(s, lambda fz: self.ego.set_ego(fz, feat))
        self._poll()

    def _prepare(self, s: int, step) -> None:
        """Run one step of frame ``s``'s fusion now (A_intra of the ego feature, LCRN + A_inter
        of a CAV feature), so that only the sum, F, head and decode wait for the last CAV. A
        cache: ``_emit`` redoes whatever is missing from the gathered inputs."""
        fz = self.fusing.get(s)
        if fz is None:
            fz = self.fusing[s] = self.ego.new_frame()
            while len(self.fusing) > self.fusing_max:
                self.fusing.popitem(last=False)
        try:
            step(fz)
        except Exception as exc:  # noqa: BLE001 - _emit starts over from the gathered inputs
            self.fusing.pop(s, None)
            self.get_logger().error(f"frame {s}: early fusion step: {exc!r}")

    # ------------------------------------------------------------------ CAV features
    def _on_feature(self, msg) -> None:
        t0 = time.perf_counter()
        t_rx_ns = time.time_ns()
        fields = {"sender_id": msg.sender_id, "ego_id": msg.ego_id, "stamp_ns": stamp_ns(msg.header),
                  "seq": msg.seq, "dtype": msg.dtype, "shape": list(msg.shape), "codec": msg.codec,
                  "codec_params": msg.codec_params, "data": bytes(msg.data),
                  "missing_ranges": list(msg.missing_ranges), "frame_id": msg.header.frame_id}
        self.counts["features_received"] += 1
        self.bytes_in[str(msg.sender_id)] += len(msg.data)
        # judged against the newest own scan stamp (replay time), or the stamp itself before any
        ref = self.latest_stamp if self.latest_stamp is not None else fields["stamp_ns"]
        try:
            out = self.validator.validate(fields, ref)
        except Exception as exc:  # noqa: BLE001 - belt and braces: never crash on input
            self.counts["validate_errors"] += 1
            self.get_logger().error(f"validate: {exc!r}")
            return
        dt = (time.perf_counter() - t0) * 1e3
        if out is None:
            self.get_logger().warning(f"rejected feature from {msg.sender_id!r}: {self.validator.last_error}",
                                      throttle_duration_sec=1.0)
            return
        feat, mask = out
        sender, s = str(msg.sender_id), fields["stamp_ns"]
        p = msg.sender_pose.position
        self.sender_xy[(sender, s)] = (float(p.x), -float(p.y))   # back to the CARLA frame (y mirrored)
        self.meta[(sender, s)] = {"validate_ms": dt, "bytes": len(msg.data), "t_rx_ns": t_rx_ns,
                                  "missing_bytes": sum(b - a for a, b in zip(msg.missing_ranges[0::2],
                                                                              msg.missing_ranges[1::2]))}
        res = self.gather.add_cav(s, sender, feat, mask, now_s=time.monotonic())
        if res != "ok":
            self.counts[f"gather_{res}"] += 1
        else:
            self._prepare(s, lambda fz: self.ego.add_cav(fz, sender, feat, mask))
        self._poll()

    # ------------------------------------------------------------------ fusion + output
    def _poll(self) -> None:
        for fr in self.gather.pop_ready(now_s=time.monotonic()):
            try:
                self._emit(fr)
            except Exception as exc:  # noqa: BLE001 - keep producing results for later scans
                self.counts["errors"] += 1
                self.get_logger().error(f"frame {fr.stamp_ns}: {exc!r}")

    def _in_range(self, fr) -> tuple[list, list]:
        far = (math.inf, math.inf)   # a CAV whose pose never arrived is never in range
        poses = [(i, self.sender_xy.get((cid, fr.stamp_ns), far)) for i, (cid, _, _) in enumerate(fr.cavs)]
        kept = set(cavs_in_range(fr.ego["pose"], poses, self.max_cav, self.comm_range)[0])
        return ([c for i, c in enumerate(fr.cavs) if i in kept],
                [c[0] for i, c in enumerate(fr.cavs) if i not in kept])

    def _emit(self, fr) -> None:
        t0 = time.perf_counter()
        t_ready_ns = time.time_ns()
        cavs, out_of_range = self._in_range(fr)
        fz = self.fusing.pop(fr.stamp_ns, None) or self.ego.new_frame()
        if fz.ego is None:
            self.ego.set_ego(fz, fr.ego["feature"])
        for cid, feat, mask in cavs:
            if cid not in fz.cavs:
                self.ego.add_cav(fz, cid, feat, mask)
        det = self.ego.finish(fz, [c for c, _, _ in cavs])
        t1 = time.perf_counter()
        arr = Detection3DArray()
        set_stamp(arr.header, fr.stamp_ns)
        arr.header.frame_id = self.frame_id
        arr.ego_id = self.vid
        arr.fused_vehicle_ids = [self.vid, *det.fused_ids]
        arr.missing_vehicle_ids = list(fr.missing_ids)
        for b, sc in zip(det.boxes, det.scores):
            d = Detection3D()
            d.center.x, d.center.y, d.center.z = float(b[0]), float(b[1]), float(b[2])
            d.size.x, d.size.y, d.size.z = float(b[3]), float(b[4]), float(b[5])
            d.yaw, d.score, d.class_name, d.object_id = float(b[6]), float(sc), "vehicle", -1
            arr.detections.append(d)
        self.det_pub.publish(arr)
        t_pub_ns = time.time_ns()
        t2 = time.perf_counter()
        self.marker_pub.publish(self._markers(arr, det.boxes))
        self.frames += 1
        own = fr.ego["own"]
        cav_meta = {c: self.meta.pop((c, fr.stamp_ns), {}) for c, _, _ in fr.cavs}
        for c, _, _ in fr.cavs:
            self.sender_xy.pop((c, fr.stamp_ns), None)
        timings = {**own, "wait_ms": fr.wait_s * 1e3, **det.timings, "detect_ms": (t1 - t0) * 1e3,
                   "publish_ms": (t2 - t1) * 1e3,
                   "scan_to_publish_ms": (t_pub_ns - fr.ego["t_rx_ns"]) / 1e6,
                   "validate_ms": sum(m.get("validate_ms", 0.0) for m in cav_meta.values())}
        for k, v in timings.items():
            self.timings[k].append(v)
        self.counts[f"frames_{fr.reason}"] += 1
        self.counts["cavs_fused"] += len(det.fused_ids)
        control = {}
        if self.results is not None and self.ego_only_control:   # after publishing: off the critical path
            eb, es = self.ego.ego_only(fz)
            control = {"ego_only_boxes": [[float(v) for v in b] for b in eb],
                       "ego_only_scores": [float(v) for v in es]}
        if self.results is not None:
            self.results.write(json.dumps({
                "stamp_ns": fr.stamp_ns, "ego_id": self.vid, "fused_ids": arr.fused_vehicle_ids,
                "missing_ids": list(fr.missing_ids), "out_of_range_ids": out_of_range, "reason": fr.reason,
                "pred_boxes": [[float(v) for v in b] for b in det.boxes],
                "pred_scores": [float(v) for v in det.scores], "t_pub_ns": t_pub_ns,
                "t_scan_rx_ns": fr.ego["t_rx_ns"], "t_ready_ns": t_ready_ns, "timings_ms": timings,
                "cavs": cav_meta, **control}) + "\n")
            self.results.flush()
        self._diagnostics(arr, timings, cav_meta)

    def _markers(self, arr, boxes) -> MarkerArray:
        ma = MarkerArray()
        clear = Marker(action=Marker.DELETEALL)
        clear.header = arr.header
        ma.markers.append(clear)
        for i, b in enumerate(boxes):
            m = Marker(ns="detections", id=i, type=Marker.LINE_LIST, action=Marker.ADD)
            m.header = arr.header
            m.pose.orientation.w = 1.0
            m.scale.x = 0.1
            m.color.r, m.color.g, m.color.b, m.color.a = 0.1, 0.9, 0.2, 1.0
            m.points = [Point(x=p[0], y=p[1], z=p[2]) for p in box_outline_points(b)]
            ma.markers.append(m)
        return ma

    def _diagnostics(self, arr, timings: dict, cav_meta: dict) -> None:
        st = DiagnosticStatus(name=f"ego_node/{self.vid}", hardware_id=self.vid, level=DiagnosticStatus.OK)
        rej = self.validator.counter.as_dict()
        st.message = (f"frame {self.frames}: fused {list(arr.fused_vehicle_ids)}, missing "
                      f"{list(arr.missing_vehicle_ids)}, rejected {rej['rejected_total']}")
        if arr.missing_vehicle_ids or rej["rejected_total"]:
            st.level = DiagnosticStatus.WARN
        vals = [KeyValue(key=f"latency_ms/{k}", value=f"{v:.3f}") for k, v in timings.items()]
        vals.append(KeyValue(key="cavs_fused", value=str(len(arr.fused_vehicle_ids) - 1)))
        vals += [KeyValue(key=f"bytes_received/{c}", value=str(m.get("bytes", 0))) for c, m in cav_meta.items()]
        vals += [KeyValue(key=f"messages/{k}", value=str(v)) for k, v in rej.items()]
        vals += [KeyValue(key=f"gather/{k}", value=str(v)) for k, v in self.gather.stats.items()]
        st.values = vals
        d = DiagnosticArray(status=[st])
        d.header.stamp = arr.header.stamp
        self.diag_pub.publish(d)

    # ------------------------------------------------------------------ status
    def ready(self) -> bool:
        """Every CAV feature topic has its publisher (the link); the replay checks the scan inputs."""
        return all(sub.get_publisher_count() > 0 for sub in self.feature_subs)

    def stats(self) -> dict:
        return {"vehicle_id": self.vid, "ready": self.ready(), "frames": self.frames, **self.counts,
                "messages": self.validator.counter.as_dict(), "gather": dict(self.gather.stats),
                "bytes_in": dict(self.bytes_in),
                "timings_ms": {k: percentiles(v) for k, v in self.timings.items()}}

    def close(self) -> None:
        self.ego.close()
        if self.results is not None:
            self.results.close()
            self.results = None


def _on_exit(node) -> None:
    try:
        node.status.final("EGO_NODE_STATS", node.stats())
    finally:
        node.close()


def main(args=None) -> int:
    return run_node("ego_node", EgoNode, args, on_exit=_on_exit)

if __name__ == "__main__":
    sys.exit(main())
