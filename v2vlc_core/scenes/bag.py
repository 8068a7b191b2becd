"""Scene <-> ROS 2 MCAP bag, without ROS: `mcap` writes the file, `mcap-ros2-support` the CDR.

Frames: every message is in a ROS REP 103 right-handed frame; the scene files' CARLA (left-handed)
coordinates are mirrored in y (:func:`mirror_y`) once, here, when a message is built
(:func:`scene_to_bag`, the nodes' detections) and back when one is read (:func:`decode_cloud`,
:func:`ros_boxes`), so the core keeps the CARLA convention.

Layout of a scene bag (profile `ros2`, schemas `ros2msg` with their dependencies appended after a
line of 80 `=` and `MSG: pkg/msg/Name`, messages `cdr`), per CAV `<id>`:
- `/cav_<id>/lidar/points` sensor_msgs/msg/PointCloud2: the sensor-frame points of the PCD, y
  mirrored (fields x, y, z, intensity float32, little endian), frame_id `cav_<id>_lidar`.
- `/cav_<id>/pose` v2vlc_msgs/msg/VehicleMeta: `lidar_pose` the exact OPV2V 6-tuple (CARLA,
  left-handed, degrees) and `pose` the same pose in ROS convention (right-handed): the world is
  mirrored in y, so position (x, -y, z) and rotation S R S with S = diag(1, -1, 1);
  `true_ego_pos` the vehicle's own OPV2V pose (its base_link).
- `/cav_<id>/ground_truth` v2vlc_msgs/msg/Detection3DArray: that CAV's labelled vehicles as boxes
  in its LiDAR frame (y and yaw mirrored, like the points), `object_id` the actor id, score 1.
and for all: `/tf` tf2_msgs/msg/TFMessage (of every CAV `world -> cav_<id>_base_link ->
cav_<id>_lidar`, :func:`vehicle_transforms`),
`/tf_static` once at the first frame (`world -> map`, latched QoS)
and `/clock` rosgraph_msgs/msg/Clock (the stamp: nodes with use_sim_time follow a replay), so a
viewer places the vehicles together on the scene timeline.
Stamps: `t0 + 0.1 s * index` on the scene timeline (10 Hz); the original 6-digit timestamps, the
scenario name, the CAV ids and the ego id are in the metadata record `v2vlc_scene`. Channels carry
`offered_qos_profiles` (rosbag2's YAML) and `topic_type_hash` (RIHS01, computed with the `rosbags`
type store; omitted when `rosbags` is not installed); a `rosbag2` metadata record holds
`serialized_metadata`. The mcap writer adds statistics, summary and indexes.
"""

import contextlib
import json
import os
import re
import struct
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from .. import topics as names
from ..errors import BagFormatError
from ..geometry.poses import pose_to_matrix, x1_to_x2
from ..msg_types import CLOCK, DETECTIONS, POINTCLOUD2, TF_MESSAGE, VEHICLE_META
from .cooperative import labels_to_boxes

T0_NS = 1_600_000_000 * 10**9  # fixed epoch of the scene timeline (2020-09-13T12:26:40Z)
PERIOD_NS = 100_000_000  # 10 Hz
SEPARATOR = "=" * 80
_PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
               "int32", "uint32", "int64", "uint64", "string", "wstring"}
_FLOAT32 = 7  # sensor_msgs/PointField FLOAT32

def qos_yaml(profiles) -> str:
    """rosbag2's (Jazzy) ``offered_qos_profiles`` YAML of QoS profiles, each a dict with
    ``history``, ``depth``, ``reliability``, ``durability``, ``liveliness`` (the policy names in
    lower case, as rosbag2 writes them) and optional ``deadline`` / ``lifespan`` /
    ``liveliness_lease_duration`` in ns (0: the default)."""
    out = []
    for p in profiles:
        def dur(key, p=p):
            ns = int(p.get(key, 0))
            return {"sec": ns // 10**9, "nsec": ns % 10**9}

        out.append({"history": p["history"], "depth": int(p["depth"]), "reliability": p["reliability"],
                    "durability": p["durability"], "deadline": dur("deadline"), "lifespan": dur("lifespan"),
                    "liveliness": p.get("liveliness", "automatic"),
                    "liveliness_lease_duration": dur("liveliness_lease_duration"),
                    "avoid_ros_namespace_conventions": False})
    return yaml.safe_dump(out, sort_keys=False) if out else ""


# the graph's publishers (v2vlc_ros.node_util.QOS): keep_last 10, reliable, volatile
DEFAULT_QOS = {"history": "keep_last", "depth": 10, "reliability": "reliable", "durability": "volatile"}
QOS_YAML = qos_yaml([DEFAULT_QOS])
# /tf_static as tf2 publishes it (node_util.STATIC_QOS): latched
STATIC_QOS_YAML = qos_yaml([{**DEFAULT_QOS, "depth": 1, "durability": "transient_local"}])


def offered_qos_yaml(topic: str) -> str:
    """The ``offered_qos_profiles`` a scene bag writes for ``topic``: latched for /tf_static."""
    return STATIC_QOS_YAML if topic == names.TF_STATIC else QOS_YAML


def msg_search_paths() -> list:
    """Folders `<root>/<pkg>/msg/*.msg` are looked up in: this repo's msgs/ (as v2vlc_msgs), then
    the share/ folders of the Python prefix and of AMENT_PREFIX_PATH."""
    roots = [Path(sys.prefix) / "share"]
    roots += [Path(p) / "share" for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)
              if p]
    return roots


# tf2_msgs/msg/TFMessage (its one field): the ROS wheels of the set-up do not ship tf2_msgs
TF_DEFINITION = "geometry_msgs/TransformStamped[] transforms\n"


def _msg_text(typename: str) -> str:
    try:
        return _msg_file(typename).read_text()
    except BagFormatError:
        if typename == TF_MESSAGE:
            return TF_DEFINITION
        raise


def _msg_file(typename: str) -> Path:
    pkg, _, name = typename.split("/")
    if pkg == "v2vlc_msgs":
        p = Path(__file__).resolve().parents[2] / "msgs" / "msg" / f"{name}.msg"
        if p.exists():
            return p
    for root in msg_search_paths():
        p = root / pkg / "msg" / f"{name}.msg"
        if p.exists():
            return p
    raise BagFormatError(f"message definition {typename} not found (looked in msgs/msg and "
                         f"{[str(r) for r in msg_search_paths()]})")


def _deps(text: str, pkg: str) -> list:
    """Full names of the non-primitive field types of a .msg text."""
    out = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        typ, rest = (line.split(None, 1) + [""])[:2]
        if re.match(r"^[A-Za-z][A-Za-z0-9_]*\s*=", rest):
            continue  # constant
        base = typ.split("[", 1)[0].split("<=", 1)[0]
        if base in _PRIMITIVES:
            continue
        if "/" in base:
            p, n = base.split("/", 1)
            n = n.split("/")[-1]
        else:
            p, n = pkg, base
        out.append(f"{p}/msg/{n}")
    return out


def msg_definition(typename: str) -> str:
    """The ros2msg schema text of `pkg/msg/Name`: its .msg text, then every dependency (depth
    first, each once) after a line of 80 '=' and `MSG: pkg/msg/Name`."""
    main = _msg_text(typename)
    parts, seen = [main.rstrip("\n")], {typename}
    stack = list(reversed(_deps(main, typename.split("/")[0])))
    while stack:
        dep = stack.pop()
        if dep in seen:
            continue
        seen.add(dep)
        text = _msg_text(dep)
        parts.append(f"{SEPARATOR}\nMSG: {dep}\n{text.rstrip(chr(10))}")
        stack.extend(reversed(_deps(text, dep.split("/")[0])))
    return "\n".join(parts) + "\n"


def split_definition(typename: str, text: str) -> list:
    """A ros2msg schema text -> [(type name, .msg text)] (main type first)."""
    chunks = text.split(SEPARATOR + "\n")
    out = [(typename, chunks[0])]
    for c in chunks[1:]:
        head, _, body = c.partition("\n")
        out.append((head.removeprefix("MSG: ").strip(), body))
    return out


def type_hash(typename: str, definitions: dict):
    """RIHS01 type hash via the `rosbags` type store (None when rosbags is unavailable)."""
    try:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    except ImportError:
        return None
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for name, text in definitions.items():
        for sub, body in split_definition(name, text):
            if sub.startswith("v2vlc_msgs/"):  # standard types are in the Jazzy store already
                types.update(get_types_from_msg(body, sub))
    store.register(types)
    return store.hash_rihs01(typename)


MIRROR_Y = np.diag([1.0, -1.0, 1.0])   # S: CARLA (left-handed) <-> ROS (right-handed)


def mirror_y(xyz) -> np.ndarray:
    """Coordinates (..., 3) (or (..., 2)) between CARLA (left-handed) and ROS (right-handed): the
    world mirrored in y, so y negated; its own inverse. Rotations map as ``S R S`` (:data:`MIRROR_Y`).
    The one definition of the mirror: poses, clouds and boxes in bags and messages (:func:`ros_boxes`,
    :func:`cloud_fields`, :func:`decode_cloud`), markers, the senders' positions."""
    out = np.array(xyz, dtype=np.float64)
    out[..., 1] *= -1.0
    return out


def ros_pose_from_carla(pose6) -> dict:
    """OPV2V/CARLA pose (left-handed) -> ROS geometry_msgs/Pose dict (right-handed, y mirrored)."""
    return ros_pose_from_matrix(pose_to_matrix(pose6))


def ros_pose_from_matrix(m) -> dict:
    """A CARLA (left-handed) 4x4 rigid transform -> the ROS geometry_msgs/Pose dict of it
    (right-handed, y mirrored: S M S)."""
    q = _quat_from_matrix(MIRROR_Y @ m[:3, :3] @ MIRROR_Y)
    x, y, z = (float(v) for v in mirror_y(m[:3, 3]))
    return {"position": {"x": x, "y": y, "z": z}, "orientation": {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}}


def _quat_from_matrix(r) -> list:
    """(x, y, z, w) unit quaternion of a rotation matrix, w >= 0."""
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        q = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, s / 4]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2
        q = [s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s, (r[2, 1] - r[1, 2]) / s]
    elif r[1, 1] > r[2, 2]:
        s = np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2
        q = [(r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s, (r[0, 2] - r[2, 0]) / s]
    else:
        s = np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2
        q = [(r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4, (r[1, 0] - r[0, 1]) / s]
    q = np.asarray(q) / np.linalg.norm(q)
    if q[3] < 0:
        q = -q
    return [float(v) for v in q]


def _stamp(ns: int) -> dict:
    return {"sec": ns // 10**9, "nanosec": ns % 10**9}


def ros_boxes(boxes) -> np.ndarray:
    """(N, 7) boxes ``[x, y, z, l, w, h, yaw]`` between CARLA and ROS frames: y and yaw negated
    (the y mirror of :func:`mirror_y` on a box); its own inverse."""
    out = np.array(boxes, dtype=np.float64).reshape(-1, 7)
    out[:, :3] = mirror_y(out[:, :3])
    out[:, 6] *= -1.0   # a heading mirrored in y: (cos a, sin a) -> (cos a, -sin a)
    return out


def cloud_fields(points: np.ndarray) -> dict:
    """(N, 4) core points (CARLA) -> the PointCloud2 fields of a ROS frame (y mirrored), no header."""
    pts = np.ascontiguousarray(points[:, :4], dtype="<f4").copy()
    pts[:, :3] = mirror_y(pts[:, :3])   # exact: a sign flip survives float64 and back
    n = len(pts)
    return {"height": 1, "width": n,
            "fields": [{"name": nm, "offset": 4 * i, "datatype": _FLOAT32, "count": 1}
                       for i, nm in enumerate(("x", "y", "z", "intensity"))],
            "is_bigendian": False, "point_step": 16, "row_step": 16 * n,
            "data": pts.tobytes(), "is_dense": True}


def _cloud_msg(points: np.ndarray, stamp_ns: int, frame_id: str) -> dict:
    return {"header": {"stamp": _stamp(stamp_ns), "frame_id": frame_id}, **cloud_fields(points)}


def _gt_msg(vehicles: dict, lidar_pose, stamp_ns: int, cav_id: int) -> dict:
    boxes, ids = labels_to_boxes(vehicles, np.linalg.inv(pose_to_matrix(lidar_pose)))
    dets = [{"center": {"x": float(b[0]), "y": float(b[1]), "z": float(b[2])},
             "size": {"x": float(b[3]), "y": float(b[4]), "z": float(b[5])},
             "yaw": float(b[6]), "score": 1.0, "class_name": "vehicle", "object_id": int(i)}
            for b, i in zip(ros_boxes(boxes), ids)]
    return {"header": {"stamp": _stamp(stamp_ns), "frame_id": names.lidar_frame(cav_id)},
            "detections": dets, "ego_id": str(cav_id), "fused_vehicle_ids": [],
            "missing_vehicle_ids": []}


def tf_transform(stamp_ns: int, child_frame: str, ros_pose: dict, parent: str = names.WORLD_FRAME) -> dict:
    """A geometry_msgs/TransformStamped dict ``parent -> child_frame`` of a ROS pose dict (as
    :func:`ros_pose_from_carla` gives): the pose of the child frame in the parent's."""
    p, q = ros_pose["position"], ros_pose["orientation"]
    return {"header": {"stamp": _stamp(stamp_ns), "frame_id": parent},
            "child_frame_id": child_frame,
            "transform": {"translation": {k: float(p[k]) for k in "xyz"},
                          "rotation": {k: float(q[k]) for k in "xyzw"}}}


#: a ROS pose dict of the identity (``tf_transform`` takes it)
IDENTITY_POSE = {"position": {"x": 0.0, "y": 0.0, "z": 0.0},
                 "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def static_transforms(stamp_ns: int) -> list[dict]:
    """The fixed transforms of the frame convention (``/tf_static``), stamped ``stamp_ns``:
    ``world -> map``, the identity (the scene's world is the town map; ``topics.MAP_FRAME``). No
    vehicle frame is fixed: OPV2V gives a LiDAR pose and a vehicle pose at every scan and nothing
    in the format fixes their offset, so both go on ``/tf`` (:func:`vehicle_transforms`)."""
    return [tf_transform(stamp_ns, names.MAP_FRAME, IDENTITY_POSE)]


def vehicle_transforms(stamp_ns: int, vehicle_id, lidar_pose, true_ego_pos) -> list[dict]:
    """A vehicle's two transforms at a scan (the one rule of vehicle frames on ``/tf``):
    ``world -> cav_<id>_base_link`` (its OPV2V ``true_ego_pos``) and ``cav_<id>_base_link ->
    cav_<id>_lidar`` (the LiDAR pose in the vehicle's frame), so that the chain gives exactly the
    ``lidar_pose`` the core uses. Poses are CARLA 6-tuples; the transforms are ROS (REP 103)."""
    base = tf_transform(stamp_ns, names.base_frame(vehicle_id), ros_pose_from_carla(true_ego_pos))
    lidar = tf_transform(stamp_ns, names.lidar_frame(vehicle_id),
                         ros_pose_from_matrix(x1_to_x2(lidar_pose, true_ego_pos)), parent=names.base_frame(vehicle_id))
    return [base, lidar]


def _frame_messages(fr_of: dict, stamp: int, ego: int) -> list:
    """One scene frame's messages ``[(topic, type, message dict)]``: per CAV pose, ground truth and
    cloud, then /tf and /clock. ``fr_of`` {cav id: CavFrame}."""
    out, tf = [], []
    for cav, fr in fr_of.items():
        pose = ros_pose_from_carla(fr.lidar_pose)
        out += [(names.vehicle_topic(cav, names.POSE), VEHICLE_META,
                 {"header": {"stamp": _stamp(stamp), "frame_id": names.WORLD_FRAME},
                  "vehicle_id": str(cav), "is_ego": cav == ego,
                  "lidar_pose": [float(v) for v in fr.lidar_pose], "pose": pose,
                  "true_ego_pos": [float(v) for v in fr.true_ego_pos]}),
                (names.vehicle_topic(cav, names.GROUND_TRUTH), DETECTIONS,
                 _gt_msg(fr.vehicles, fr.lidar_pose, stamp, cav)),
                (names.vehicle_topic(cav, names.POINTS), POINTCLOUD2,
                 _cloud_msg(fr.points, stamp, names.lidar_frame(cav)))]
        tf += vehicle_transforms(stamp, cav, fr.lidar_pose, fr.true_ego_pos)
    out += [(names.TF, TF_MESSAGE, {"transforms": tf}), (names.CLOCK, CLOCK, {"clock": _stamp(stamp)})]
    return out


@contextlib.contextmanager
def atomic_output(path: Path):
    """A binary file that appears at ``path`` only complete: written as a temporary file next to
    it and renamed at the end; removed when the writing fails (no partial bag at ``--out``)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
    try:
        with open(tmp, "wb") as f:
            yield f
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def scene_to_bag(scenario_dir, out_path, ego_id=None, compression: str = "zstd") -> dict:
    """Write one OPV2V scenario as a ROS 2 MCAP bag (see module doc); returns a summary dict
    (`path`, `messages`, `topics`, `frames`, `bytes`, `type_hashes`)."""
    from mcap.writer import CompressionType, Writer
    from mcap_ros2._dynamic import serialize_dynamic

    from .opv2v import Scenario

    sc = Scenario(scenario_dir)
    ego = sc.cav_ids[0] if ego_id is None else int(ego_id)
    types = (POINTCLOUD2, VEHICLE_META, DETECTIONS, TF_MESSAGE, CLOCK)
    defs = {t: msg_definition(t) for t in types}
    hashes = {t: type_hash(t, defs) for t in types}
    encoders = {t: serialize_dynamic(t, defs[t])[t] for t in types}
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE}[compression]
    counts, topics, channels = {}, {}, {}
    with atomic_output(out_path) as f:
        w = Writer(f, compression=comp)
        w.start(profile="ros2", library="v2vlc scenes.bag")
        schema_ids = {t: w.register_schema(t, "ros2msg", defs[t].encode()) for t in types}
        for i, ts in enumerate(sc.timestamps):
            stamp = T0_NS + i * PERIOD_NS
            frame = _frame_messages({cav: sc.read(cav, ts) for cav in sc.cav_ids}, stamp, ego)
            if i == 0:   # the fixed frames once, at the start (a viewer latches them)
                frame.append((names.TF_STATIC, TF_MESSAGE, {"transforms": static_transforms(stamp)}))
            for topic, t, msg in frame:
                if topic not in channels:
                    meta = {"offered_qos_profiles": offered_qos_yaml(topic)}
                    if hashes[t]:
                        meta["topic_type_hash"] = hashes[t]
                    channels[topic] = w.register_channel(topic, "cdr", schema_ids[t], meta)
                    topics[topic], counts[topic] = t, 0
                w.add_message(channels[topic], log_time=stamp, publish_time=stamp,
                              sequence=i, data=encoders[t](msg))
                counts[topic] += 1
        n_msgs = sum(counts.values())
        start = T0_NS
        dur = (len(sc.timestamps) - 1) * PERIOD_NS
        w.add_metadata("v2vlc_scene", {
            "scenario": sc.name, "ego_id": str(ego), "cav_ids": json.dumps(sc.cav_ids),
            "timestamps": json.dumps(sc.timestamps), "t0_ns": str(T0_NS),
            "period_ns": str(PERIOD_NS),
            "data_protocol": yaml.safe_dump(sc.protocol, sort_keys=False) if sc.protocol else ""})
        w.add_metadata("rosbag2", {"serialized_metadata": rosbag2_metadata(
            out_path.name, topics, counts, hashes, start, dur, n_msgs,
            qos={tp: offered_qos_yaml(tp) for tp in topics})})
        w.finish()
    return {"path": str(out_path), "messages": n_msgs, "topics": len(topics),
            "frames": len(sc.timestamps), "cavs": len(sc.cav_ids),
            "bytes": out_path.stat().st_size, "type_hashes": hashes}


def rosbag2_metadata(fname, topics, counts, hashes, start, dur, n_msgs, qos=QOS_YAML) -> str:
    """rosbag2's ``serialized_metadata`` (YAML) of one MCAP file ``fname``: ``topics`` {topic:
    type}, ``counts`` {topic: messages}, ``hashes`` {type: RIHS01 or None}, ``start`` / ``dur`` in
    ns, ``n_msgs`` in all, ``qos`` the ``offered_qos_profiles`` of every topic (a str) or per
    topic ({topic: str})."""
    info = {"rosbag2_bagfile_information": {
        "version": 9, "storage_identifier": "mcap",
        "duration": {"nanoseconds": int(dur)},
        "starting_time": {"nanoseconds_since_epoch": int(start)},
        "message_count": int(n_msgs),
        "topics_with_message_count": [
            {"topic_metadata": {"name": tp, "type": t, "serialization_format": "cdr",
                                "offered_qos_profiles": qos if isinstance(qos, str) else qos[tp],
                                "type_description_hash": hashes[t] or ""},
             "message_count": counts[tp]} for tp, t in topics.items()],
        "compression_format": "", "compression_mode": "",
        "relative_file_paths": [fname],
        "files": [{"path": fname, "starting_time": {"nanoseconds_since_epoch": int(start)},
                   "duration": {"nanoseconds": int(dur)}, "message_count": int(n_msgs)}],
        "custom_data": {}, "ros_distro": "jazzy"}}
    return yaml.safe_dump(info, sort_keys=False)


@dataclass
class BagFrame:
    """One CAV at one timestamp as read back from a scene bag."""

    cav_id: int
    timestamp: str
    stamp_ns: int
    points: np.ndarray = None
    lidar_pose: np.ndarray = None
    ros_pose: dict = None
    is_ego: bool = False
    gt_boxes: np.ndarray = None
    gt_ids: np.ndarray = None


@dataclass
class SceneBag:
    """A scene bag read back: `frames[(cav_id, timestamp)] -> BagFrame` (empty when only its
    description was read: :func:`open_scene_bag`)."""

    name: str
    ego_id: int
    cav_ids: list
    timestamps: list
    frames: dict = field(default_factory=dict)
    metadata: dict = field(default_factory=dict)
    message_counts: dict = field(default_factory=dict)   # topic -> messages in the bag
    path: str = ""


def decode_cloud(msg, where: str = "") -> np.ndarray:
    """A PointCloud2 in a ROS (right-handed) frame -> (N, 4) float32 ``[x, y, z, intensity]`` in
    the core's CARLA convention (y mirrored back; the inverse of :func:`cloud_fields`).

    Duck-typed: any object with ``fields`` (``name``, ``offset``, ``datatype``), ``point_step``,
    ``width``, ``height``, ``is_bigendian`` and ``data`` - a rclpy message or a decoded bag
    message. The four fields must be little-endian float32, at any offsets and order (extra
    fields are skipped). Raises BagFormatError (naming ``where``) on another layout.
    """
    names = ("x", "y", "z", "intensity")
    offs = {f.name: int(f.offset) for f in msg.fields if int(f.datatype) == _FLOAT32}
    missing = [n for n in names if n not in offs]
    if missing or msg.is_bigendian:
        raise BagFormatError(f"{where}: PointCloud2 needs little-endian float32 x, y, z, intensity "
                             f"(fields {[f.name for f in msg.fields]}, missing {missing})")
    n = int(msg.width) * int(msg.height)
    step = int(msg.point_step)
    buf = np.frombuffer(bytes(msg.data), dtype=np.uint8, count=n * step)
    if step == 16 and [offs[k] for k in names] == [0, 4, 8, 12]:
        out = buf.view("<f4").reshape(n, 4).astype(np.float32)
    else:
        dt = np.dtype({"names": list(names), "formats": ["<f4"] * 4,
                       "offsets": [offs[k] for k in names], "itemsize": step})
        rec = buf.view(dt)
        out = np.stack([rec[k] for k in names], 1).astype(np.float32)
    out[:, :3] = mirror_y(out[:, :3])
    return out


def cdr_header_stamp_ns(cdr: bytes) -> int | None:
    """Header stamp (integer ns) of serialised CDR bytes of a message whose first field is a
    std_msgs/Header, read without deserialising (raw subscriptions); None for another
    encapsulation than little-endian CDR or too few bytes."""
    if len(cdr) < 12 or cdr[1] != 1:   # encapsulation CDR_LE = 00 01
        return None
    sec, nsec = struct.unpack_from("<iI", cdr, 4)
    return sec * 1_000_000_000 + nsec


MCAP_MAGIC = b"\x89MCAP0\r\n"


def check_finished(path) -> Path:
    """``path`` as a Path once it is an MCAP file with its footer (a bag cut short by a crash or
    a full disk ends elsewhere); else BagFormatError with one line saying what is wrong."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
            f.seek(0, 2)
            size = f.tell()
            f.seek(max(0, size - len(MCAP_MAGIC)))
            tail = f.read()
    except OSError as err:
        raise BagFormatError(f"{path}: cannot open bag ({err.strerror})") from None
    if head != MCAP_MAGIC:
        raise BagFormatError(f"{path}: not an MCAP file")
    if size < 2 * len(MCAP_MAGIC) or tail != MCAP_MAGIC:
        raise BagFormatError(f"{path}: the bag is truncated ({size} bytes, no MCAP footer at the end): it was "
                             "not finished; write it again (`v2vlc scenes to-bag`)")
    return path


def open_reader(f, path):
    """An MCAP reader of the open file ``f`` with its summary and the ROS 2 decoder: ``(reader,
    summary)``; BagFormatError when the summary section is missing (the bag could not be streamed
    in time order with bounded memory)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    reader = make_reader(f, decoder_factories=[DecoderFactory()])
    summary = reader.get_summary()
    if summary is None or not summary.chunk_indexes:
        raise BagFormatError(f"{path}: the bag has no MCAP summary / chunk index; write it again "
                             "(`v2vlc scenes to-bag`)")
    return reader, summary


def bag_error(path, err: Exception) -> BagFormatError:
    """``err`` met reading bag ``path`` as one BagFormatError line."""
    if isinstance(err, BagFormatError):
        return err
    # mcap raises many types for a corrupt file
    return BagFormatError(f"{path}: cannot read MCAP bag ({type(err).__name__}: {err})")


def _fields(definition: str) -> list[str]:
    """A ros2msg schema text without comments and blank lines: what decides its layout."""
    return [ln.split("#", 1)[0].strip() for ln in definition.splitlines() if ln.split("#", 1)[0].strip()]


def check_schemas(path, schemas) -> None:
    """BagFormatError when a bag's schema of one of the project's own types (``v2vlc_msgs/``)
    differs from the installed definition: written by another version, its messages would not
    decode as the nodes' types. ``schemas``: the MCAP summary's {id: Schema}."""
    for schema in schemas.values():
        if not schema.name.startswith("v2vlc_msgs/"):
            continue
        try:
            current = msg_definition(schema.name)
        except (BagFormatError, ValueError):
            raise BagFormatError(f"{path}: message type {schema.name} is not one of this version's") from None
        if _fields(bytes(schema.data).decode("utf-8", "replace")) != _fields(current):
            raise BagFormatError(f"{path}: written with another definition of {schema.name} than this "
                                 "version's; write the bag again (`v2vlc scenes to-bag`)")


def open_scene_bag(path) -> SceneBag:
    """A scene bag's description without its messages (``frames`` empty): name, ego, CAVs,
    timestamps, metadata and ``message_counts`` (topic -> messages, from the summary). Reads only
    the summary and the metadata, whatever the bag's length."""
    path = check_finished(path)
    try:
        with open(path, "rb") as f:
            reader, summary = open_reader(f, path)
            meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    except Exception as err:
        raise bag_error(path, err) from None
    check_schemas(path, summary.schemas)
    if "v2vlc_scene" not in meta:
        raise BagFormatError(f"{path}: no 'v2vlc_scene' metadata record; not a scene bag")
    info = meta["v2vlc_scene"]
    counts = summary.statistics.channel_message_counts if summary.statistics else {}
    return SceneBag(name=info["scenario"], ego_id=int(info["ego_id"]), cav_ids=json.loads(info["cav_ids"]),
                    timestamps=json.loads(info["timestamps"]), metadata=meta, path=str(path),
                    message_counts={ch.topic: int(counts.get(cid, 0)) for cid, ch in summary.channels.items()})


def _fill(fr: BagFrame, kind: str, msg, where: str) -> None:
    """One decoded message of a scene bag into its frame."""
    if kind == names.POINTS:
        fr.points = decode_cloud(msg, where)
    elif kind == names.POSE:
        fr.lidar_pose = np.array(msg.lidar_pose, dtype=np.float64)
        fr.is_ego = bool(msg.is_ego)
        p, o = msg.pose.position, msg.pose.orientation
        fr.ros_pose = {"position": {"x": p.x, "y": p.y, "z": p.z},
                       "orientation": {"x": o.x, "y": o.y, "z": o.z, "w": o.w}}
    elif kind == names.GROUND_TRUTH:
        # the bag is in ROS frames: back to the core's (CARLA) convention
        fr.gt_boxes = ros_boxes([[d.center.x, d.center.y, d.center.z, d.size.x, d.size.y, d.size.z, d.yaw]
                                 for d in msg.detections])
        fr.gt_ids = np.array([d.object_id for d in msg.detections], dtype=np.int64)


SCENE_KINDS = (names.POINTS, names.POSE, names.GROUND_TRUTH)
GROUND_TRUTH_KINDS = (names.POSE, names.GROUND_TRUTH)   # what the ground truth needs: no point clouds


def iter_scene_frames(path, kinds=SCENE_KINDS):
    """The frames of a scene bag one timestamp at a time, in time order: ``{cav_id: BagFrame}``
    with the messages of ``kinds`` decoded (e.g. without ``lidar/points`` for the ground truth).
    Streams the bag: one frame (plus the MCAP chunk being read) is in memory at a time.
    BagFormatError (one line) for a truncated or corrupt bag, also when found half-way."""
    bag = open_scene_bag(path)
    path = Path(path)
    t0, period = int(bag.metadata["v2vlc_scene"]["t0_ns"]), int(bag.metadata["v2vlc_scene"]["period_ns"])
    wanted = [t for t in bag.message_counts if (names.vehicle_of(t) is not None
                                                 and t.split("/", 2)[2] in kinds)]
    current, frame = None, {}
    try:
        with open(path, "rb") as f:
            reader, _ = open_reader(f, path)
            for _schema, channel, message, msg in reader.iter_decoded_messages(topics=wanted, log_time_order=True):
                idx = (message.log_time - t0) // period
                if not 0 <= idx < len(bag.timestamps):
                    raise BagFormatError(f"{path}: {channel.topic} message at {message.log_time} ns is outside "
                                         "the scene timeline")
                if idx != current:
                    if frame:
                        yield frame
                    current, frame = idx, {}
                cav = int(names.vehicle_of(channel.topic))
                fr = frame.setdefault(cav, BagFrame(cav, bag.timestamps[idx], message.log_time))
                _fill(fr, channel.topic.split("/", 2)[2], msg, f"{path}:{channel.topic}")
    except Exception as err:
        raise bag_error(path, err) from None
    if frame:
        yield frame


def read_scene_bag(path) -> SceneBag:
    """A whole scene bag in memory (``frames[(cav_id, timestamp)]``): for small bags and tests;
    long runs use :func:`open_scene_bag` + :func:`iter_scene_frames`, which stream."""
    bag = open_scene_bag(path)
    for frame in iter_scene_frames(path):
        for cav, fr in frame.items():
            bag.frames[(cav, fr.timestamp)] = fr
    return bag
