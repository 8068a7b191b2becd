"""Every ROS message <-> core conversion of the nodes, in one place.

The core (``v2vlc_core``) never sees a message: PointCloud2 decoding and the raw CDR stamp are
core functions (``scenes.bag.decode_cloud`` / ``cdr_header_stamp_ns``: they need no message
class), and everything here only copies fields between messages and core values.
"""

from __future__ import annotations

import importlib
import json

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point
from v2vlc_msgs.msg import Detection3D, Detection3DArray, FeatureMap
from visualization_msgs.msg import Marker, MarkerArray

# v2vlc_core.runtime (torch) is imported where it is used: the link imports this module too


def get_message_class(type_name: str):
    """``"pkg/msg/Name"`` -> the generated Python class (ValueError when unknown)."""
    parts = type_name.split("/")
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"message type must look like pkg/msg/Name, got {type_name!r}")
    try:
        return getattr(importlib.import_module(f"{parts[0]}.{parts[1]}"), parts[2])
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"unknown message type {type_name!r}: {exc}") from exc


# ---------------------------------------------------------------------------- stamps
def stamp_ns(header) -> int:
    """Header stamp -> integer nanoseconds (the runtime's frame key)."""
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def set_stamp(header, ns: int) -> None:
    """Integer nanoseconds -> the header's stamp."""
    header.stamp.sec = int(ns // 1_000_000_000)
    header.stamp.nanosec = int(ns % 1_000_000_000)


# ---------------------------------------------------------------------------- features
def feature_fields(msg: FeatureMap, max_bytes: int | None = None):
    """A received FeatureMap -> the core's ``runtime.FeatureFields`` (what the ego session validates).

    The payload is not copied (a view of the message's buffer); a payload longer than
    ``max_bytes`` is cut there (the validator then rejects it as ``wrong_size``), so an oversized
    message costs no second copy."""
    from v2vlc_core.runtime.validate import FeatureFields

    p = msg.sender_pose.position
    data = memoryview(msg.data).cast("B")
    if max_bytes is not None and len(data) > max_bytes:
        data = data[:max_bytes + 1]
    return FeatureFields(sender_id=msg.sender_id, ego_id=msg.ego_id, stamp_ns=stamp_ns(msg.header), seq=msg.seq,
                         dtype=msg.dtype, shape=msg.shape, codec=msg.codec, codec_params=msg.codec_params,
                         data=data, missing_ranges=msg.missing_ranges, frame_id=msg.header.frame_id,
                         sender_position=(float(p.x), float(p.y), float(p.z)), epoch=msg.epoch,
                         chunk_digests=memoryview(msg.chunk_digests).cast("B"),
                         signature=memoryview(msg.signature).cast("B"))


def feature_msg(payload, header, frame_id: str, sender_id: str, ego_id: str, seq: int, sender_pose,
                epoch: int = 0, signer=None) -> FeatureMap:
    """A CAV's ``runtime.FeaturePayload`` -> the FeatureMap it publishes (stamp of ``header``),
    signed with ``signer`` (``security.Signer``) when given."""
    out = FeatureMap()
    out.header.stamp = header.stamp
    out.header.frame_id = frame_id
    out.sender_id, out.ego_id, out.seq, out.epoch = sender_id, ego_id, seq, epoch
    out.dtype, out.shape = payload.dtype, [int(v) for v in payload.shape]
    out.codec, out.codec_params = payload.codec, payload.codec_params
    out.data = payload.data
    out.sender_pose = sender_pose
    if signer is not None:
        out.chunk_digests, out.signature = signer.sign(feature_fields(out))
    return out


def decode_feature(msg) -> np.ndarray:
    """The decoded (C, H, W) tensor of a FeatureMap (``raw`` here; other codecs via the core codec)."""
    shape = tuple(int(s) for s in msg.shape)
    if msg.codec == "raw":
        return np.frombuffer(bytes(msg.data), dtype=np.dtype(msg.dtype).newbyteorder("<")).reshape(shape)
    from v2vlc_core.channel import codec

    array, _ = codec.decode_tensor(bytes(msg.data), msg.dtype, shape, msg.codec,
                                   json.loads(msg.codec_params or "{}"))
    return np.asarray(array)


def encode_feature(msg, arr: np.ndarray) -> None:
    """Put ``arr`` back into ``msg`` with the message's own codec."""
    if msg.codec == "raw":
        msg.data = np.ascontiguousarray(arr, dtype=np.dtype(msg.dtype).newbyteorder("<")).tobytes()
        return
    from v2vlc_core.channel import codec

    data, params = codec.encode_tensor(arr, msg.codec)
    msg.data = bytes(data)
    msg.codec_params = json.dumps(params)


# ---------------------------------------------------------------------------- ego outputs
def detections_msg(frame, frame_id: str) -> Detection3DArray:
    """A fused ``runtime.session.EgoFrame`` -> Detection3DArray (boxes in the ego's ROS LiDAR
    frame: the core's CARLA boxes y-mirrored by ``scenes.bag.ros_boxes``, like the clouds)."""
    from v2vlc_core.scenes.bag import ros_boxes

    arr = Detection3DArray()
    set_stamp(arr.header, frame.stamp_ns)
    arr.header.frame_id = frame_id
    arr.ego_id = frame.ego_id
    arr.fused_vehicle_ids = frame.fused_ids
    arr.missing_vehicle_ids = list(frame.ready.missing_ids)
    for b, sc in zip(ros_boxes(frame.det.boxes), frame.det.scores):
        d = Detection3D()
        d.center.x, d.center.y, d.center.z = float(b[0]), float(b[1]), float(b[2])
        d.size.x, d.size.y, d.size.z = float(b[3]), float(b[4]), float(b[5])
        d.yaw, d.score, d.class_name, d.object_id = float(b[6]), float(sc), "vehicle", -1
        arr.detections.append(d)
    return arr


def markers_msg(header, boxes) -> MarkerArray:
    """Boxes -> a MarkerArray (clear all, then one LINE_LIST outline per box, ROS coordinates)."""
    from v2vlc_core.runtime.session import box_line_list

    ma = MarkerArray()
    clear = Marker(action=Marker.DELETEALL)
    clear.header = header
    ma.markers.append(clear)
    for i, line in enumerate(box_line_list(boxes)):
        m = Marker(ns="detections", id=i, type=Marker.LINE_LIST, action=Marker.ADD)
        m.header = header
        m.pose.orientation.w = 1.0
        m.scale.x = 0.1
        m.color.r, m.color.g, m.color.b, m.color.a = 0.1, 0.9, 0.2, 1.0
        m.points = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in line]
        ma.markers.append(m)
    return ma


def diagnostics_msg(name: str, hardware_id: str, warn: bool, message: str, values, header) -> DiagnosticArray:
    """One status (OK or WARN, ``[(key, value)]``) as a DiagnosticArray stamped like ``header``."""
    st = DiagnosticStatus(name=name, hardware_id=hardware_id, message=message,
                          level=DiagnosticStatus.WARN if warn else DiagnosticStatus.OK)
    st.values = [KeyValue(key=k, value=v) for k, v in values]
    d = DiagnosticArray(status=[st])
    d.header.stamp = header.stamp
    return d
