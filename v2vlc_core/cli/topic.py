"""``v2vlc topic list|info|echo|hz|bw [--domain D]``: live topic inspection without the ros2 CLI.

This front end is ROS-free: it parses the arguments, then runs
``python -m v2vlc_ros.topic_tool <same arguments>`` under the ROS environment of
:mod:`v2vlc_core.rosenv` (the workspace must be built: ``make setup``). The argument
definitions live here so both front ends accept exactly the same flags.
"""

from __future__ import annotations

import subprocess

VERBS = ("list", "info", "echo", "hz", "bw")


def add_verbs(sub) -> None:
    """Add the list/info/echo/hz/bw sub-parsers (shared with ``v2vlc_ros.topic_tool``)."""
    def common(sp):
        sp.add_argument("--domain", type=int, default=None, help="ROS_DOMAIN_ID (default: the environment's)")
        return sp

    sp = common(sub.add_parser("list", help="list the topics in the graph"))
    sp.add_argument("-t", "--show-types", action="store_true", help="also print each topic's type")
    sp.add_argument("-a", "--all", action="store_true", help="include /rosout and /parameter_events")
    sp.add_argument("--wait", type=float, default=1.5, help="seconds of discovery before listing")
    sp = common(sub.add_parser("info", help="a topic's type, publishers and subscribers (-v: each with its QoS)"))
    sp.add_argument("topic")
    sp.add_argument("-v", "--verbose", action="store_true", help="every endpoint: node, type, QoS")
    sp.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the topic")
    sp = common(sub.add_parser("echo", help="print messages as YAML (a FeatureMap as a summary, never its payload)"))
    sp.add_argument("topic")
    sp.add_argument("--no-arr", action="store_true", help="print no array field, only its length")
    sp.add_argument("--full-length", action="store_true", help="print arrays whole (default: up to 128 elements)")
    sp.add_argument("--field", default=None, help="print only this field (dotted path, e.g. header.stamp)")
    sp.add_argument("--count", "-n", type=int, default=0, help="exit after N messages (0 = forever)")
    sp.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the topic / messages")
    sp.add_argument("--full", action="store_true", help="print a FeatureMap field by field (payload elided)")
    for verb, what in (("hz", "message rate"), ("bw", "bandwidth")):
        sp = common(sub.add_parser(verb, help=f"print the {what}"))
        sp.add_argument("topic")
        sp.add_argument("--window", type=float, default=1.0, help="report period and window, seconds")
        sp.add_argument("--count", "-n", type=int, default=0, help="exit after N reports (0 = forever)")
        sp.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the topic")


def to_argv(args) -> list[str]:
    """Rebuild the command line of a parsed ``topic`` namespace (for the ROS subprocess)."""
    argv = [args.verb]
    if getattr(args, "topic", None):
        argv.append(args.topic)
    for flag in ("domain", "wait", "count", "timeout", "window", "field"):
        v = getattr(args, flag, None)
        if v is not None:
            argv += [f"--{flag}", str(v)]
    for flag in ("show_types", "all", "full", "no_arr", "full_length", "verbose"):
        if getattr(args, flag, False):
            argv.append("--" + flag.replace("_", "-"))
    return argv


def _run(args) -> int:
    from v2vlc_core import rosenv

    proc = rosenv.spawn_ros_python("v2vlc_ros.topic_tool", to_argv(args))
    try:
        return proc.wait()
    except KeyboardInterrupt:
        proc.terminate()
        try:
            return proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            return 130


def register(subparsers) -> None:
    """Add ``v2vlc topic`` to the main parser."""
    p = subparsers.add_parser("topic", help="inspect live ROS 2 topics: list, echo, hz, bw",
                              description=__doc__.split("\n\n")[0])
    p.set_defaults(group_parser=p)
    sub = p.add_subparsers(dest="verb", metavar="VERB")
    add_verbs(sub)
    for verb in VERBS:
        sub.choices[verb].set_defaults(func=_run)
