"""Test helper (a separate process under the ROS env): an attacker beside a genuine, signing CAV.

  python runtime_spoof_features.py BAG EGO CAV ATTACKER_KEY OUT.json

Plays every frame of the scene bag for the ego and the CAV (poses and scans, one ROS domain: the
CAV node's features reach the ego node directly). Before each frame's scans it sends, under the
CAV's id and for that frame's stamp: 3 unsigned copies, 3 copies signed with ATTACKER_KEY (not the
CAV's key), and a replay of every genuine feature captured so far. Writes to OUT.json the stamps,
the ego's detections (stamp -> fused vehicle ids) and how many messages of each kind were sent.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np
import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2
from v2vlc_msgs.msg import Detection3DArray, FeatureMap, VehicleMeta
from v2vlc_ros.convert import feature_fields

from v2vlc_core.security import Signer

QOS = QoSProfile(depth=20, reliability=ReliabilityPolicy.RELIABLE)


def _frames(bag: str, vehicles) -> tuple[list[int], dict]:
    from mcap.reader import make_reader

    topics = {f"/cav_{v}/{t}" for v in vehicles for t in ("pose", "lidar/points")}
    frames: dict[int, dict] = {}
    with open(bag, "rb") as f:
        for _s, ch, m in make_reader(f).iter_messages(log_time_order=True):
            if ch.topic in topics:
                frames.setdefault(m.log_time, {})[ch.topic] = bytes(m.data)
    return sorted(frames), frames


def _spoof(template: FeatureMap, stamp_ns: int, seq: int, signer=None) -> FeatureMap:
    m = FeatureMap()
    m.header.stamp.sec, m.header.stamp.nanosec = stamp_ns // 10**9, stamp_ns % 10**9
    m.header.frame_id = template.header.frame_id
    m.sender_id, m.ego_id, m.seq, m.epoch = template.sender_id, template.ego_id, seq, template.epoch
    m.dtype, m.shape, m.codec, m.codec_params = template.dtype, template.shape, "raw", "{}"
    m.data = np.full(int(np.prod(template.shape)), 5.0, "<f4").tobytes()   # plausible values, wrong content (raw)
    m.sender_pose = template.sender_pose
    if signer is not None:
        m.chunk_digests, m.signature = signer.sign(feature_fields(m))
    return m


def main() -> int:
    bag, ego, cav, attacker_key, out = sys.argv[1:6]
    stamps, frames = _frames(bag, (ego, cav))
    rclpy.init()
    node = Node("spoofer")
    pubs = {t: node.create_publisher(VehicleMeta if t.endswith("pose") else PointCloud2, t, QOS)
            for t in frames[stamps[0]]}
    feat_pub = node.create_publisher(FeatureMap, f"/cav_{cav}/feature", QOS)
    genuine: dict[int, FeatureMap] = {}   # the CAV node's features by seq (our own spoofs say codec_params {})
    seen: dict[int, list] = {}
    node.create_subscription(FeatureMap, f"/cav_{cav}/feature",
                             lambda m: m.codec_params != "{}" and genuine.setdefault(m.seq, m), QOS)
    node.create_subscription(Detection3DArray, f"/cav_{ego}/detections", lambda m: seen.setdefault(
        m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, list(m.fused_vehicle_ids)), QOS)
    attacker = Signer.from_file(attacker_key)
    sent = {"unsigned": 0, "forged": 0, "replayed": 0}

    def spin_until(pred, t: float) -> bool:
        end = time.monotonic() + t
        while not pred() and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.02)
        return pred()

    # the ego node (features, poses, scans) and the CAV node (its scan, both poses) are listening
    spin_until(lambda: feat_pub.get_subscription_count() >= 2 and all(p.get_subscription_count() for p in
                                                                       pubs.values()), 40)
    for i, s in enumerate(stamps):
        for v in (ego, cav):
            pubs[f"/cav_{v}/pose"].publish(frames[s][f"/cav_{v}/pose"])
        captured = list(genuine.values())
        if captured:   # the attack comes first: every spoof for this stamp is on the wire before the genuine one
            template = captured[0]
            for k in range(3):
                feat_pub.publish(_spoof(template, s, 1000 * i + k))
                feat_pub.publish(_spoof(template, s, 1000 * i + 500 + k, attacker))
            for old in list(captured):
                feat_pub.publish(old)
            sent["unsigned"] += 3
            sent["forged"] += 3
            sent["replayed"] += len(captured)
        time.sleep(0.05)
        pubs[f"/cav_{cav}/lidar/points"].publish(frames[s][f"/cav_{cav}/lidar/points"])
        pubs[f"/cav_{ego}/lidar/points"].publish(frames[s][f"/cav_{ego}/lidar/points"])
        spin_until(lambda s=s, i=i: s in seen and len(genuine) > i, 30)
    with open(out, "w") as f:
        json.dump({"stamps": stamps, "seen": {str(k): v for k, v in seen.items()}, "sent": sent}, f)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
