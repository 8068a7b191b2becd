"""Topic inspection without the ros2 CLI: ``list | echo | hz | bw`` over rclpy graph APIs.

``python -m v2vlc_ros.topic_tool list [-t] [--domain D]``
``python -m v2vlc_ros.topic_tool echo TOPIC [--count N] [--timeout S] [--domain D]``
``python -m v2vlc_ros.topic_tool hz TOPIC [--window S] [--count N] [--domain D]``
``python -m v2vlc_ros.topic_tool bw TOPIC [--window S] [--count N] [--domain D]``

(front end: ``v2vlc topic ...``). Types are resolved from the graph and imported generically
(``pkg/msg/Name`` -> ``pkg.msg.Name``). ``echo`` prints YAML-like text with long arrays
elided; a ``v2vlc_msgs/msg/FeatureMap`` prints a one-block summary (sender, stamp, shape,
dtype, codec, bytes, missing ranges), never its payload. ``hz`` and ``bw`` use raw
subscriptions (no deserialisation), so they also work on 9 MB messages.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time

import rclpy
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

FEATURE_TYPE = "v2vlc_msgs/msg/FeatureMap"
MAX_ARRAY = 8


def get_message_class(type_name: str):
    """``"pkg/msg/Name"`` -> the generated class."""
    pkg, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def _fmt_scalar(v) -> str:
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return repr(v) if (not v or v.strip() != v or ":" in v) else v
    return str(v)


def to_lines(msg, indent: int = 0, max_array: int = MAX_ARRAY) -> list[str]:
    """YAML-like lines of a ROS message; sequences longer than ``max_array`` are elided."""
    pad = "  " * indent
    lines = []
    for name in msg.get_fields_and_field_types():
        v = getattr(msg, name)
        if hasattr(v, "get_fields_and_field_types"):
            lines.append(f"{pad}{name}:")
            lines += to_lines(v, indent + 1, max_array)
        elif isinstance(v, (bytes, bytearray, list, tuple)) or hasattr(v, "__len__") and not isinstance(v, str):
            n = len(v)
            if n > max_array:
                lines.append(f"{pad}{name}: '<sequence of {n} elements>'")
            elif n and hasattr(v[0], "get_fields_and_field_types"):
                lines.append(f"{pad}{name}:")
                for item in v:
                    sub = to_lines(item, indent + 2, max_array)
                    lines.append(f"{pad}- " + sub[0].lstrip())
                    lines += sub[1:]
            else:
                lines.append(f"{pad}{name}: [{', '.join(_fmt_scalar(x) for x in list(v))}]")
        else:
            lines.append(f"{pad}{name}: {_fmt_scalar(v)}")
    return lines


def feature_summary(msg) -> list[str]:
    """The summary printed for a FeatureMap (no payload)."""
    mr = [int(x) for x in msg.missing_ranges]
    missing = sum(mr[i + 1] - mr[i] for i in range(0, len(mr) - 1, 2))
    pairs = [f"[{mr[i]}, {mr[i + 1]})" for i in range(0, min(len(mr), 2 * MAX_ARRAY) - 1, 2)]
    more = " ..." if len(mr) > 2 * MAX_ARRAY else ""
    return [
        f"sender_id: {msg.sender_id}", f"ego_id: {msg.ego_id}", f"seq: {msg.seq}",
        f"stamp: {msg.header.stamp.sec}.{msg.header.stamp.nanosec:09d}",
        f"frame_id: {msg.header.frame_id}",
        f"shape: {[int(s) for s in msg.shape]}", f"dtype: {msg.dtype}",
        f"codec: {msg.codec}", f"codec_params: {msg.codec_params}",
        f"bytes: {len(msg.data)}",
        f"missing_ranges: {len(mr) // 2} ({missing} bytes) {' '.join(pairs)}{more}".rstrip(),
    ]


class Inspector(Node):
    def __init__(self) -> None:
        super().__init__("v2vlc_topic_tool", start_parameter_services=False)

    def wait_type(self, topic: str, timeout: float) -> str | None:
        """The topic's type once it shows up in the graph (None after ``timeout``)."""
        end = time.monotonic() + timeout
        while True:
            types = dict(self.get_topic_names_and_types()).get(topic)
            if types:
                return types[0]
            if time.monotonic() > end:
                return None
            time.sleep(0.1)

    def qos_for(self, topic: str) -> QoSProfile:
        """Reliable unless some publisher is best effort (a reliable reader would not match it)."""
        infos = self.get_publishers_info_by_topic(topic)
        best = any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos)
        rel = ReliabilityPolicy.BEST_EFFORT if best else ReliabilityPolicy.RELIABLE
        return QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST, reliability=rel)


def _resolve(node: Inspector, topic: str, timeout: float):
    type_name = node.wait_type(topic, timeout)
    if type_name is None:
        print(f"topic {topic!r} not found in the graph within {timeout} s", file=sys.stderr)
        return None, None
    return type_name, get_message_class(type_name)


def cmd_list(node: Inspector, a) -> int:
    time.sleep(a.wait)  # discovery needs a moment
    for name, types in sorted(node.get_topic_names_and_types()):
        if name in ("/rosout", "/parameter_events") and not a.all:
            continue
        print(f"{name} [{', '.join(types)}]" if a.show_types else name, flush=True)
    return 0


def cmd_echo(node: Inspector, a) -> int:
    type_name, cls = _resolve(node, a.topic, a.timeout)
    if cls is None:
        return 1
    got = [0]

    def on_msg(msg):
        lines = feature_summary(msg) if type_name == FEATURE_TYPE and not a.full else to_lines(msg)
        print("\n".join(lines) + "\n---", flush=True)
        got[0] += 1

    node.create_subscription(cls, a.topic, on_msg, node.qos_for(a.topic))
    end = time.monotonic() + a.timeout
    while rclpy.ok() and (a.count <= 0 or got[0] < a.count):
        if a.count > 0 and time.monotonic() > end:
            print(f"received {got[0]} of {a.count} messages within {a.timeout} s", file=sys.stderr)
            return 1
        rclpy.spin_once(node, timeout_sec=0.1)
    return 0


def _rate(node: Inspector, a, what: str) -> int:
    type_name, cls = _resolve(node, a.topic, a.timeout)
    if cls is None:
        return 1
    arrivals: list[tuple[float, int]] = []
    node.create_subscription(cls, a.topic, lambda data: arrivals.append((time.monotonic(), len(data))),
                             node.qos_for(a.topic), raw=True)
    reports = 0
    last = time.monotonic()
    end = last + a.timeout
    while rclpy.ok():
        rclpy.spin_once(node, timeout_sec=0.05)
        now = time.monotonic()
        if now - last < a.window:
            if not arrivals and now > end:
                print(f"no messages on {a.topic} within {a.timeout} s", file=sys.stderr)
                return 1
            continue
        last = now
        recent = [x for x in arrivals if x[0] >= now - a.window]
        del arrivals[: len(arrivals) - len(recent)]
        if len(recent) >= 2:
            span = recent[-1][0] - recent[0][0]
            if what == "hz":
                gaps = [b[0] - q[0] for q, b in zip(recent, recent[1:])]
                rate = (len(recent) - 1) / span if span > 0 else float("inf")
                print(f"average rate: {rate:.3f}\n\tmin: {min(gaps):.3f}s max: {max(gaps):.3f}s "
                      f"window: {len(recent)}", flush=True)
            else:
                total = sum(n for _, n in recent)
                print(f"{total / a.window / 1e6:.3f} MB/s from {len(recent)} messages\n\tMessage size mean: "
                      f"{total / len(recent) / 1e3:.2f} KB min: {min(n for _, n in recent) / 1e3:.2f} KB "
                      f"max: {max(n for _, n in recent) / 1e3:.2f} KB", flush=True)
        else:
            print(f"({len(recent)} message(s) in the last {a.window:g} s)", flush=True)
        reports += 1
        if a.count > 0 and reports >= a.count:
            return 0
    return 0


def build_parser() -> argparse.ArgumentParser:
    """Same flags as the ``v2vlc topic`` front end (definitions shared from v2vlc_core.cli.topic)."""
    from v2vlc_core.cli.topic import add_verbs

    p = argparse.ArgumentParser(prog="v2vlc topic", description="Inspect ROS 2 topics (no ros2 CLI needed).")
    add_verbs(p.add_subparsers(dest="verb", required=True))
    return p


def run(a) -> int:
    """Run one parsed verb in its own rclpy context (domain ``a.domain``)."""
    rclpy.init(args=None, domain_id=a.domain)
    node = Inspector()
    try:
        return {"list": cmd_list, "echo": cmd_echo, "hz": lambda n, x: _rate(n, x, "hz"),
                "bw": lambda n, x: _rate(n, x, "bw")}[a.verb](node, a)
    except KeyboardInterrupt:
        return 130
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


def main(argv=None) -> int:
    return run(build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
