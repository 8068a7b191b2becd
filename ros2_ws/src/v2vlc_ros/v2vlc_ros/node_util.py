"""Small helpers shared by the nodes: the node lifecycle, QoS, parameter descriptors.

Message conversions are in ``v2vlc_ros.convert``; the status file and the list-parameter rule
are core (``v2vlc_core.runtime.status``), imported here for the nodes that take them from here.
"""

from __future__ import annotations

import sys

import numpy as np
import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

QOS = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE)
DYN = ParameterDescriptor(dynamic_typing=True)


def run_node(name: str, make_node, args=None, on_exit=None, errors=(Exception,)) -> int:
    """The lifecycle every spinning node shares; returns the process exit code.

    rclpy.init, build the node, spin until Ctrl-C or an external shutdown (exit 0); an error of
    the kinds in ``errors`` while building/spinning (bad parameters, a missing checkpoint) is one
    line on stderr and exit code 2, never a traceback. At the end ``on_exit(node)`` (final stats,
    closing files and sessions) runs best effort, then the node is destroyed and rclpy shut down.
    """
    rclpy.init(args=args)
    node, rc = None, 0
    try:
        node = make_node()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except errors as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        rc = 2
    finally:
        if node is not None:
            if on_exit is not None:
                try:
                    on_exit(node)
                except Exception as exc:  # noqa: BLE001 - shutdown must go on
                    print(f"{name}: error at shutdown: {exc}", file=sys.stderr)
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return rc


def percentiles(values, qs=(50, 99)) -> dict:
    """{"p50": ..., "p99": ..., "mean": ..., "n": ...} of a list of numbers (empty -> n only)."""
    v = [float(x) for x in values]
    if not v:
        return {"n": 0}
    out = {f"p{q}": float(np.percentile(v, q)) for q in qs}
    out.update(mean=float(np.mean(v)), n=len(v))
    return out
