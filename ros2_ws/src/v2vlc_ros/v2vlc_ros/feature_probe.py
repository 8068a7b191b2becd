"""feature_probe: publish or receive a v2vlc_msgs/FeatureMap carrying a seeded float32 tensor.

A diagnostic node that proves the whole path works here (custom interface package, node
executable, large-message transport): one process publishes a deterministic tensor, another
receives it and reports a SHA-256 of the payload and of the decoded array.

Parameters (``--ros-args -p name:=value``):
  mode       "publish" | "echo"                                  (default "echo")
  topic      topic name                                          (default "features")
  shape      [C, H, W] of the tensor                             (default [256, 50, 176])
  seed       numpy generator seed of the published tensor        (default 0)
  sender_id  / ego_id / frame_id   header fields of published messages
  period     seconds between publications while a subscriber is matched (default 0.5)
  count      echo: messages to receive before exiting (default 1); publish: messages to send, then
             wait until the subscribers acknowledged them (default 0 = until duration)
  duration   seconds before giving up / stopping                 (default 30.0)
  out        echo: also write the JSON summary lines to this file (default "": stdout only)

Echo mode prints one line ``FEATURE_PROBE <json>`` per message and exits 0 after ``count``
messages, 1 if ``duration`` passes first. Published probes are unsigned (epoch 0): a transport
check, not a vehicle; a signed ego rejects them (``unsigned``).
"""

from __future__ import annotations

import hashlib
import json
import sys
import time

import numpy as np
import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from v2vlc_msgs.msg import FeatureMap

# Reliable, keep-last-1: a probe cares about one complete tensor, not a backlog of 9 MB messages.
QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE)


def make_tensor(shape, seed: int) -> np.ndarray:
    """The probe's deterministic tensor: standard normal float32 from ``np.random.default_rng(seed)``."""
    return np.random.default_rng(seed).standard_normal(tuple(int(s) for s in shape), dtype=np.float32)


def summarize(msg: FeatureMap) -> dict:
    """JSON-able summary of a received FeatureMap (payload hash, decoded-array hash and stats)."""
    data = bytes(msg.data)
    shape = [int(s) for s in msg.shape]
    summary = {
        "sender_id": msg.sender_id, "ego_id": msg.ego_id, "seq": int(msg.seq),
        "frame_id": msg.header.frame_id,
        "stamp": [int(msg.header.stamp.sec), int(msg.header.stamp.nanosec)],
        "dtype": msg.dtype, "shape": shape, "codec": msg.codec, "codec_params": msg.codec_params,
        "nbytes": len(data), "sha256": hashlib.sha256(data).hexdigest(),
        "missing_ranges": [int(v) for v in msg.missing_ranges],
        "epoch": int(msg.epoch), "signed": len(msg.signature) > 0,
    }
    if msg.codec == "raw" and msg.dtype in ("float32", "float16", "uint8"):
        arr = np.frombuffer(data, dtype=np.dtype(msg.dtype).newbyteorder("<")).reshape(shape)
        summary["array_sha256"] = hashlib.sha256(np.ascontiguousarray(arr).tobytes()).hexdigest()
        summary["sum"] = float(arr.astype(np.float64).sum())
    return summary


class FeatureProbe(Node):
    def __init__(self) -> None:
        super().__init__("feature_probe")
        self.mode = self.declare_parameter("mode", "echo").value
        self.topic = self.declare_parameter("topic", "features").value
        self.shape = list(self.declare_parameter("shape", [256, 50, 176]).value)
        self.seed = int(self.declare_parameter("seed", 0).value)
        # ids are strings in the messages, but `-p sender_id:=641` arrives as an integer
        any_type = ParameterDescriptor(dynamic_typing=True)
        self.sender_id = str(self.declare_parameter("sender_id", "1", any_type).value)
        self.ego_id = str(self.declare_parameter("ego_id", "0", any_type).value)
        self.frame_id = self.declare_parameter("frame_id", "ego_lidar").value
        self.period = float(self.declare_parameter("period", 0.5).value)
        self.count = int(self.declare_parameter("count", 1 if self.mode == "echo" else 0).value)
        self.duration = float(self.declare_parameter("duration", 30.0).value)
        out = self.declare_parameter("out", "").value
        self.out = open(out, "a") if out else None  # closed in close()
        self.received = 0
        self.sent = 0
        self.started = time.monotonic()
        if self.mode == "publish":
            self.pub = self.create_publisher(FeatureMap, self.topic, QOS)
            self.msg = self._build()
            self.timer = self.create_timer(self.period, self._tick)
            self.get_logger().info(f"publishing {self.shape} float32 (seed {self.seed}) on {self.topic}")
        elif self.mode == "echo":
            self.sub = self.create_subscription(FeatureMap, self.topic, self._on_msg, QOS)
        else:
            raise SystemExit(f"feature_probe: parameter mode must be 'publish' or 'echo', got {self.mode!r}")

    def _build(self) -> FeatureMap:
        arr = make_tensor(self.shape, self.seed)
        msg = FeatureMap()
        msg.header.frame_id = self.frame_id
        msg.sender_id = self.sender_id
        msg.ego_id = self.ego_id
        msg.dtype = "float32"
        msg.shape = [int(s) for s in arr.shape]
        msg.codec = "raw"
        msg.codec_params = "{}"
        # bytes -> uint8[] in one copy; element-wise assignment of 9 MB would take seconds.
        msg.data = arr.astype("<f4").tobytes()
        return msg

    def _tick(self) -> None:
        if self.pub.get_subscription_count() == 0:
            return
        self.msg.seq = self.sent
        self.msg.header.stamp = self.get_clock().now().to_msg()
        self.pub.publish(self.msg)
        self.sent += 1
        if self.sent == 1:
            self.get_logger().info(f"first FeatureMap sent ({len(self.msg.data)} bytes)")

    def _on_msg(self, msg: FeatureMap) -> None:
        line = "FEATURE_PROBE " + json.dumps(summarize(msg), sort_keys=True)
        print(line, flush=True)
        if self.out:
            self.out.write(line + "\n")
            self.out.flush()
        self.received += 1

    def done(self) -> bool:
        if self.mode == "echo":
            return self.received >= self.count
        return self.count > 0 and self.sent >= self.count

    def timed_out(self) -> bool:
        return time.monotonic() - self.started > self.duration

    def close(self) -> None:
        if self.out:
            self.out.close()


def main(args=None) -> int:
    rclpy.init(args=args)
    node = FeatureProbe()
    rc = 0
    try:
        while rclpy.ok() and not node.done():
            if node.timed_out():
                rc = 1 if node.mode == "echo" else 0
                if rc:
                    node.get_logger().error(f"no FeatureMap on {node.topic} within {node.duration} s")
                break
            rclpy.spin_once(node, timeout_sec=0.1)
        if node.mode == "publish" and node.sent and rclpy.ok():
            # Exiting right after publish() would drop a large reliable message still in flight.
            node.pub.wait_for_all_acked(Duration(seconds=10.0))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.close()
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return rc


if __name__ == "__main__":
    sys.exit(main())
