"""Test helper (run as a separate process under v2vlc_core.rosenv.ros_env): publish or receive
ROS messages described as JSON, so the foundation tests can compare field values across processes.

  python foundation_ros_peer.py pub SPEC.json            publish until killed / 30 s
  python foundation_ros_peer.py sub SPEC.json OUT.json   write the first message per topic, exit 0

SPEC.json: {"<topic>": {"type": "v2vlc_msgs/msg/FeatureMap", "fields": {...nested dicts/lists...}}}
"""

from __future__ import annotations

import array
import importlib
import json
import re
import sys
import time

import numpy as np
import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)


def msg_class(type_name: str):
    """'pkg/msg/Name' or 'pkg/Name' -> the generated class."""
    parts = type_name.split("/")
    return getattr(importlib.import_module(f"{parts[0]}.msg"), parts[-1])


def to_msg(cls, fields: dict):
    msg = cls()
    types = cls.get_fields_and_field_types()
    for key, value in fields.items():
        ftype = types[key]
        m = re.fullmatch(r"sequence<([\w/]+)(?:, \d+)?>", ftype)
        if m and "/" in m.group(1):
            setattr(msg, key, [to_msg(msg_class(m.group(1)), v) for v in value])
        elif "/" in ftype and isinstance(value, dict):
            setattr(msg, key, to_msg(type(getattr(msg, key)), value))
        else:
            setattr(msg, key, value)
    return msg


def to_dict(msg) -> dict:
    out = {}
    for key in msg.get_fields_and_field_types():
        out[key] = _plain(getattr(msg, key))
    return out


def _plain(value):
    if hasattr(value, "get_fields_and_field_types"):
        return to_dict(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, array.array | bytes | bytearray):
        return list(value)
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def main(argv: list[str]) -> int:
    mode, spec_path = argv[0], argv[1]
    spec = json.loads(open(spec_path).read())
    rclpy.init()
    node = Node(f"foundation_peer_{mode}")
    deadline = time.monotonic() + 30.0
    if mode == "pub":
        pubs = {t: (node.create_publisher(msg_class(s["type"]), t, QOS), to_msg(msg_class(s["type"]), s["fields"]))
                for t, s in spec.items()}
        while time.monotonic() < deadline and rclpy.ok():
            for pub, msg in pubs.values():
                if pub.get_subscription_count():
                    pub.publish(msg)
            rclpy.spin_once(node, timeout_sec=0.2)
        return 0
    got: dict = {}

    def keep(topic):
        return lambda m: got.setdefault(topic, {"type": type(m).__module__ + "/" + type(m).__name__,
                                                "fields": to_dict(m)})

    for t, s in spec.items():
        node.create_subscription(msg_class(s["type"]), t, keep(t), QOS)
    while time.monotonic() < deadline and len(got) < len(spec):
        rclpy.spin_once(node, timeout_sec=0.1)
    with open(argv[2], "w") as f:
        json.dump(got, f)
    return 0 if len(got) == len(spec) else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
