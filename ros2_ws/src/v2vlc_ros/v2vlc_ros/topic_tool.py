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
import sys
import time

import rclpy
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from v2vlc_core.msg_types import FEATURE_MAP
from v2vlc_core.runtime.topic_text import (
    TRUNCATE_LENGTH,
    feature_summary,
    rate_report,
    select_field,
    to_plain,
    to_yaml,
)
from v2vlc_ros.convert import get_message_class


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


def cmd_info(node: Inspector, a) -> int:
    type_name, _ = _resolve(node, a.topic, a.timeout)
    if type_name is None:
        return 1
    pubs, subs = node.get_publishers_info_by_topic(a.topic), node.get_subscriptions_info_by_topic(a.topic)
    print(f"Type: {type_name}\nPublisher count: {len(pubs)}\nSubscription count: {len(subs)}", flush=True)
    if a.verbose:
        for kind, infos in (("Publisher", pubs), ("Subscription", subs)):
            for e in infos:
                q = e.qos_profile
                print(f"{kind}: node {e.node_namespace.rstrip('/')}/{e.node_name}, reliability {q.reliability.name}, "
                      f"durability {q.durability.name}, history {q.history.name} depth {q.depth}", flush=True)
    return 0


def cmd_echo(node: Inspector, a) -> int:
    type_name, cls = _resolve(node, a.topic, a.timeout)
    if cls is None:
        return 1
    got = [0]

    truncate = None if a.full_length else TRUNCATE_LENGTH
    bad: list[str] = []   # a --field the message does not have: one line, exit 2

    def on_msg(msg):
        data = feature_summary(msg) if type_name == FEATURE_MAP and not a.full else to_plain(msg, truncate, a.no_arr)
        if a.field:
            try:
                data = select_field(data, a.field)
            except ValueError as exc:
                bad.append(str(exc))
                return
        print(to_yaml(data) + "---", flush=True)
        got[0] += 1

    node.create_subscription(cls, a.topic, on_msg, node.qos_for(a.topic))
    end = time.monotonic() + a.timeout
    while rclpy.ok() and (a.count <= 0 or got[0] < a.count) and not bad:
        if a.count > 0 and time.monotonic() > end:
            print(f"received {got[0]} of {a.count} messages within {a.timeout} s", file=sys.stderr)
            return 1
        rclpy.spin_once(node, timeout_sec=0.1)
    if bad:
        print(f"v2vlc topic echo: {bad[0]}", file=sys.stderr)
        return 2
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
            print(rate_report(recent, what, a.window), flush=True)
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
        return {"list": cmd_list, "info": cmd_info, "echo": cmd_echo, "hz": lambda n, x: _rate(n, x, "hz"),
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
