"""ego_node: the ego vehicle's cooperative detector (a thin wrapper over v2vlc_core.runtime).

Inputs (in the ego's own ROS 2 domain):
  ``/cav_<ego>/lidar/points`` sensor_msgs/PointCloud2 - its own scan -> its own feature (never lossy)
  ``/cav_<ego>/pose``         v2vlc_msgs/VehicleMeta - its own LiDAR pose per stamp (the ego's link
                              also forwards this topic to every CAV: V2V metadata sharing)
  ``/cav_<k>/feature``        v2vlc_msgs/FeatureMap, one topic per expected CAV k, republished into
                              this domain by the ego's v2v_link after the channel model
The session logic is ``runtime.session.EgoSession`` (no ROS); this node converts messages
(``v2vlc_ros.convert``) and publishes. Every feature message is validated (``runtime.FeatureValidator``: unknown sender, wrong ego,
stale/future stamp, duplicate seq, dtype, shape, size, codec, signature, NaN/Inf, values outside
the checkpoint's plausible feature range - rejected and counted,
never raised) and gathered per scan stamp (``runtime.FrameGatherer``) until all expected CAVs
delivered or ``deadline_s`` after the ego's own scan (``strict``: wait for all, give up after
``give_up_s``). CAVs whose ``sender_pose`` is farther than the config's ``comm_range`` from the
ego are not fused (the offline rule; at most ``max_cav`` agents, in the offline stacking order).
Fusion runs step by step as inputs arrive (``EgoProcessor.set_ego`` / ``add_cav``: V2VAM's
intra-vehicle attention on the own feature, LCRN repair + inter-vehicle attention per CAV
feature, in ``fusion_workers`` threads); when the frame is ready ``EgoProcessor.finish`` sums,
pools, runs the head and decodes (+ NMS), and for EVERY scan publishes:

  ``/cav_<ego>/detections``   v2vlc_msgs/Detection3DArray (the ego's ROS right-handed LiDAR frame,
                              like the scans: the core's CARLA boxes y-mirrored; fused and missing
                              vehicle ids)
  ``/cav_<ego>/markers``      visualization_msgs/MarkerArray (LINE_LIST box outlines, the same frame)
  (the frame's /tf comes from the bag replay, which publishes every scan's pose)
  ``/diagnostics``            diagnostic_msgs/DiagnosticArray (per-stage latency, CAVs fused, bytes
                              received, messages rejected by reason, gatherer counters)

Parameters: ``vehicle_id`` (the ego id), ``cav_ids`` (expected CAV ids), ``checkpoint``,
``deadline_s`` (0.1), ``strict`` (false), ``give_up_s`` (10.0; <= 0: never), ``max_age_s`` (2.0),
``max_future_s`` (0.5), ``threads`` (1, torch threads per step), ``fusion_workers`` (2: threads
running the early fusion steps side by side; 0 = in the executor thread), ``results_out`` (JSON
lines, one per frame: boxes at full precision, scores, ids, timings - the supervisor's source),
``keyring`` (a ``v2vlc keys make`` keyring.json: signed mode, unsigned or badly signed features are
rejected; empty: no authentication, for benchmarks, said in the log and the diagnostics),
``ego_only_control`` (true: after publishing, also run the same model on the ego alone and write
those boxes to ``results_out`` - the supervisor's cooperation gain; never delays the detections),
``status_out`` (JSON status file;
``ready`` once every CAV feature topic has a publisher - the link). Prints ``EGO_NODE_STATS <json>`` at shutdown.

Start::

    .venv/bin/python -m v2vlc_core.rosenv run ego_node --ros-args -p vehicle_id:=0 \\
        -p "cav_ids:=['1','2']" -p checkpoint:=v2vlc_core/checkpoints/cpu_rt_v2vam_lcrn__lossy.pt
"""

from __future__ import annotations

import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from v2vlc_msgs.msg import Detection3DArray, FeatureMap, VehicleMeta
from visualization_msgs.msg import MarkerArray

from v2vlc_core.graph.params import EgoParams
from v2vlc_core.runtime.status import StatusFile, percentiles
from v2vlc_core.topics import DETECTIONS, FEATURE, MARKERS, POINTS, POSE, lidar_frame, vehicle_topic
from v2vlc_ros.convert import detections_msg, diagnostics_msg, feature_fields, markers_msg, stamp_ns
from v2vlc_ros.node_util import FEATURE_QOS, QOS, declare_params, run_node

IDLE_TIMER_S = 0.1   # the timer's period when no frame waits on the clock


class EgoNode(Node):
    """See the module docstring."""

    def __init__(self) -> None:
        super().__init__("ego_node")
        p = declare_params(self, EgoParams)
        self.vid, self.cav_ids = p.vehicle_id, list(p.cav_ids)
        if not self.vid or not p.checkpoint:
            raise ValueError("ego_node: parameters vehicle_id and checkpoint are required")
        if self.vid in self.cav_ids:
            raise ValueError(f"ego_node: cav_ids {self.cav_ids} contain the ego {self.vid!r}")
        dp = self.declare_parameter   # topic names default from the vehicle id
        points_topic = str(dp("points_topic", vehicle_topic(self.vid, POINTS)).value)
        pose_topic = str(dp("pose_topic", vehicle_topic(self.vid, POSE)).value)
        det_topic = str(dp("detections_topic", vehicle_topic(self.vid, DETECTIONS)).value)
        marker_topic = str(dp("markers_topic", vehicle_topic(self.vid, MARKERS)).value)
        self.status = StatusFile(p.status_out)

        import torch

        from v2vlc_core.checkpoint import load_model
        from v2vlc_core.runtime import EgoProcessor, FeatureValidator, FrameGatherer
        from v2vlc_core.runtime.session import EgoSession
        from v2vlc_core.runtime.validate import max_payload_bytes, plausible_range
        from v2vlc_core.security import Keyring

        torch.set_num_threads(max(1, p.threads))
        model, cfg, state = load_model(p.checkpoint)
        gather = FrameGatherer(self.cav_ids, deadline_s=p.deadline_s, strict=p.strict,
                               give_up_s=p.give_up_s if p.give_up_s > 0 else None)
        ego = EgoProcessor(model, cfg, cav_order=gather.expected, workers=max(0, p.fusion_workers))
        validator = FeatureValidator(cfg.feature_shape, self.cav_ids, self.vid, max_age_s=p.max_age_s,
                                     max_future_s=p.max_future_s,
                                     keyring=Keyring.from_file(p.keyring) if p.keyring else None,
                                     value_range=plausible_range(state.get("feature_range")))
        self.max_bytes = max_payload_bytes(cfg.feature_shape)
        warm = ego.warm_up(len(self.cav_ids))   # before `ready`: not on the first real frame
        log = self.get_logger()
        if validator.signed:
            log.info(f"ego_node {self.vid}: features {validator.mode} {p.keyring}")
        else:
            log.warning(f"ego_node {self.vid}: features {validator.mode}")
        self.session = EgoSession(ego, gather, validator, self.vid, cfg.data.comm_range, cfg.data.max_cav,
                                  results_out=p.results_out, ego_only_control=p.ego_only_control,
                                  on_error=log.error,
                                  on_reject=lambda text: log.warning(text, throttle_duration_sec=1.0))
        self.frame_id = lidar_frame(self.vid)

        self.det_pub = self.create_publisher(Detection3DArray, det_topic, QOS)
        self.marker_pub = self.create_publisher(MarkerArray, marker_topic, QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.subs = [self.create_subscription(PointCloud2, points_topic, self._on_scan, QOS),
                     self.create_subscription(VehicleMeta, pose_topic, self._on_pose, QOS)]
        self.feature_subs = [self.create_subscription(FeatureMap, vehicle_topic(c, FEATURE),
                                                      self._on_feature, FEATURE_QOS) for c in self.cav_ids]
        # one timer, armed for the next frame due by time alone (FrameGatherer.next_due): a 5 ms
        # polling timer cost this node ~17 % of a core in rclpy's executor on this 2-core machine
        self.timer = self.create_timer(IDLE_TIMER_S, self._poll)
        self.status_timer = self.create_timer(0.2, lambda: self.status.write(self.stats()))
        log.info(f"ego_node {self.vid}: expects {gather.expected}, deadline {p.deadline_s} s, strict {p.strict}, "
                 f"feature {tuple(cfg.feature_shape)}, out {det_topic}, warmed up in {warm:.2f} s")

    # ------------------------------------------------------------------ inputs
    def _on_pose(self, msg) -> None:
        self.session.add_pose(stamp_ns(msg.header), msg.lidar_pose, now_s=time.monotonic())
        self._poll()

    def _on_scan(self, msg) -> None:
        self.session.add_scan(stamp_ns(msg.header), msg, t_rx_ns=time.time_ns(), now_s=time.monotonic())
        self._poll()

    def _on_feature(self, msg) -> None:
        t0 = time.perf_counter()
        self.session.add_feature(feature_fields(msg, self.max_bytes), now_s=time.monotonic(), t_rx_ns=time.time_ns(),
                                 t_start=t0)
        self._poll()

    # ------------------------------------------------------------------ outputs
    def _poll(self) -> None:
        self.session.poll(time.monotonic(), self._publish)
        due = self.session.gather.next_due()
        wait_s = IDLE_TIMER_S if due is None else min(IDLE_TIMER_S, max(0.0005, due - time.monotonic()))
        self.timer.timer_period_ns = int(wait_s * 1e9)
        self.timer.reset()

    def _publish(self, frame) -> None:
        """Detections, markers, then (after the session's record and ego-only control) the
        diagnostics: the last output of a frame, which the replay paces on."""
        t1 = time.perf_counter()
        arr = detections_msg(frame, self.frame_id)
        self.det_pub.publish(arr)
        t_pub_ns = time.time_ns()
        self.marker_pub.publish(markers_msg(arr.header, frame.det.boxes))
        timings, cav_meta = self.session.complete(frame, t_pub_ns, (time.perf_counter() - t1) * 1e3)
        warn, message, values = self.session.diagnostics(frame, timings, cav_meta)
        self.diag_pub.publish(diagnostics_msg(f"ego_node/{self.vid}", self.vid, warn, message, values, arr.header))

    # ------------------------------------------------------------------ status
    def ready(self) -> bool:
        """Every CAV feature topic has its publisher (the link); the replay checks the scan inputs."""
        return all(sub.get_publisher_count() > 0 for sub in self.feature_subs)

    def stats(self) -> dict:
        return {**self.session.stats(), "ready": self.ready(),
                "timings_ms": {k: percentiles(v) for k, v in self.session.timings.items()}}


def _on_exit(node) -> None:
    try:
        node.status.final("EGO_NODE_STATS", node.stats())
    finally:
        node.session.close()


def main(args=None) -> int:
    return run_node("ego_node", EgoNode, args, on_exit=_on_exit)

if __name__ == "__main__":
    sys.exit(main())
