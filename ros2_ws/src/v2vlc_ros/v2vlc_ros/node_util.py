"""Small helpers shared by the nodes: the node lifecycle, message <-> numpy, status files, parameters."""

from __future__ import annotations

import json
import os
import sys
import time

import numpy as np
import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

QOS = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE)
DYN = ParameterDescriptor(dynamic_typing=True)
_FLOAT32 = 7  # sensor_msgs/PointField.FLOAT32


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


def stamp_ns(header) -> int:
    """Header stamp -> integer nanoseconds (the runtime's frame key)."""
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def set_stamp(header, ns: int) -> None:
    header.stamp.sec = int(ns // 1_000_000_000)
    header.stamp.nanosec = int(ns % 1_000_000_000)


def cloud_to_numpy(msg) -> np.ndarray:
    """PointCloud2 with float32 fields x, y, z, intensity (any order/offsets) -> (N, 4) float32.

    Raises ValueError on another layout (the node logs and skips that scan)."""
    offs = {f.name: f.offset for f in msg.fields if f.datatype == _FLOAT32}
    missing = [n for n in ("x", "y", "z", "intensity") if n not in offs]
    if missing or msg.is_bigendian:
        raise ValueError(f"PointCloud2 needs little-endian float32 x, y, z, intensity (missing {missing})")
    n = int(msg.width) * int(msg.height)
    step = int(msg.point_step)
    buf = np.frombuffer(bytes(msg.data), dtype=np.uint8, count=n * step)
    if step == 16 and [offs[k] for k in ("x", "y", "z", "intensity")] == [0, 4, 8, 12]:
        return buf.view("<f4").reshape(n, 4).astype(np.float32)
    dt = np.dtype({"names": ["x", "y", "z", "intensity"], "formats": ["<f4"] * 4,
                   "offsets": [offs[k] for k in ("x", "y", "z", "intensity")], "itemsize": step})
    rec = buf.view(dt)
    return np.stack([rec[k] for k in ("x", "y", "z", "intensity")], 1).astype(np.float32)


def str_list(value) -> list[str]:
    """A list parameter (strings or numbers) -> non-empty strings."""
    if value is None:
        return []
    if isinstance(value, (str, int)):
        value = [value]
    return [str(v) for v in value if str(v)]


class StatusFile:
    """A JSON status file rewritten atomically (the supervisor polls it for readiness)."""

    def __init__(self, path: str):
        self.path = path
        self.last = 0.0

    def write(self, data: dict, every_s: float = 0.0) -> None:
        if not self.path:
            return
        now = time.monotonic()
        if every_s and now - self.last < every_s:
            return
        self.last = now
        tmp = self.path + ".tmp"
        with open(tmp, "w") as f:
            json.dump(data, f)
        os.replace(tmp, self.path)

    def final(self, tag: str, stats: dict) -> None:
        """A node's last word: its stats to the status file and as ``<tag> <json>`` on stdout
        (the line the supervisor and the tests read)."""
        self.write(stats)
        print(f"{tag} " + json.dumps(stats, sort_keys=True), flush=True)


def percentiles(values, qs=(50, 99)) -> dict:
    """{"p50": ..., "p99": ..., "mean": ..., "n": ...} of a list of numbers (empty -> n only)."""
    v = [float(x) for x in values]
    if not v:
        return {"n": 0}
    out = {f"p{q}": float(np.percentile(v, q)) for q in qs}
    out.update(mean=float(np.mean(v)), n=len(v))
    return out
