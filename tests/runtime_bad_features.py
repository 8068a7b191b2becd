"""Test helper (a separate process under the ROS env): feed a running ego_node malformed feature
messages between real scans, and record the detections it publishes.

  python runtime_bad_features.py BAG EGO CAV C,H,W OUT.json

Plays frame 0 of the scene bag's ego pose + scan, then sends one bad FeatureMap per kind
(wrong shape, dtype, size, NaN, unknown sender, stale stamp, wrong ego, garbled codec params)
on /cav_<CAV>/feature, then frame 1 (and frame 2) of the ego; writes the stamps of the
detections it saw to OUT.json.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np
import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from v2vlc_msgs.msg import Detection3DArray, FeatureMap

QOS = QoSProfile(depth=20, reliability=ReliabilityPolicy.RELIABLE)


def main() -> int:
    bag, ego, cav, shape, out = sys.argv[1:6]
    c, h, w = (int(v) for v in shape.split(","))
    from mcap.reader import make_reader


    frames: dict[int, dict] = {}
    with open(bag, "rb") as f:
        for _s, ch, m in make_reader(f).iter_messages(log_time_order=True):
            if ch.topic in (f"/cav_{ego}/pose", f"/cav_{ego}/lidar/points"):
                frames.setdefault(m.log_time, {})[ch.topic] = bytes(m.data)
    stamps = sorted(frames)
    rclpy.init()
    node = Node("bad_features")
    from sensor_msgs.msg import PointCloud2
    from v2vlc_msgs.msg import VehicleMeta

    pose_pub = node.create_publisher(VehicleMeta, f"/cav_{ego}/pose", QOS)
    pts_pub = node.create_publisher(PointCloud2, f"/cav_{ego}/lidar/points", QOS)
    feat_pub = node.create_publisher(FeatureMap, f"/cav_{cav}/feature", QOS)
    seen: list[int] = []
    node.create_subscription(Detection3DArray, f"/cav_{ego}/detections",
                             lambda m: seen.append(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec), QOS)
    end = time.monotonic() + 20
    while time.monotonic() < end and not (pts_pub.get_subscription_count() and feat_pub.get_subscription_count()
                                          and pose_pub.get_subscription_count()):
        rclpy.spin_once(node, timeout_sec=0.05)

    def play(i):
        pose_pub.publish(frames[stamps[i]][f"/cav_{ego}/pose"])
        time.sleep(0.05)
        pts_pub.publish(frames[stamps[i]][f"/cav_{ego}/lidar/points"])

    def feature(stamp_ns, **kw):
        m = FeatureMap()
        m.header.stamp.sec, m.header.stamp.nanosec = stamp_ns // 10**9, stamp_ns % 10**9
        m.header.frame_id = f"cav_{ego}_lidar"
        m.sender_id, m.ego_id, m.seq = cav, ego, kw.pop("seq", 0)
        m.dtype, m.shape, m.codec, m.codec_params = "float32", [c, h, w], "raw", "{}"
        m.data = np.zeros(c * h * w, "<f4").tobytes()
        for k, v in kw.items():
            setattr(m, k, v)
        return m

    def wait_for(n, t=15.0):
        e = time.monotonic() + t
        while len(seen) < n and time.monotonic() < e:
            rclpy.spin_once(node, timeout_sec=0.05)

    play(0)
    s1 = stamps[1]
    nan = np.zeros(c * h * w, "<f4")
    nan[5] = np.nan
    bad = [feature(s1, seq=1, shape=[c, h, w + 1]),                       # wrong_shape
           feature(s1, seq=2, dtype="float64"),                          # wrong_dtype
           feature(s1, seq=3, data=b"\x00" * 17),                        # wrong_size
           feature(s1, seq=4, data=nan.tobytes()),                       # nan_or_inf
           feature(s1, seq=5, sender_id="9999"),                         # unknown_sender
           feature(stamps[0] - 10 * 10**9, seq=6),                       # stale_stamp
           feature(s1, seq=7, ego_id="4242"),                            # wrong_ego
           feature(s1, seq=8, codec_params="{not json")]                 # bad_codec
    wait_for(1)
    for m in bad:
        feat_pub.publish(m)
        rclpy.spin_once(node, timeout_sec=0.02)
    time.sleep(0.3)
    play(1)
    wait_for(2)
    play(2)
    wait_for(3)
    with open(out, "w") as f:
        json.dump({"seen": seen, "stamps": stamps[:3]}, f)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
