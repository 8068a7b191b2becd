"""Stamps and TF of the graph's messages without ROS: what the replay, the recorder and the live
view need to put every message on the scene timeline and every frame under ``world``.

Messages arrive as CDR bytes (raw subscriptions) and are decoded with mcap-ros2-support from the
ros2msg schema texts of ``scenes.bag``; a vehicle's transforms are ``scenes.bag.vehicle_transforms``
(the one ``world -> cav_<id>_base_link -> cav_<id>_lidar`` rule of the scene bags). The bag replay
publishes ``/tf`` and ``/tf_static`` into every vehicle domain (:class:`ReplayTf`: each vehicle's
transforms from its VehicleMeta, the fixed :func:`static_transforms`), which the recorder records
as it arrives; the live view builds ``/tf`` from the poses it receives (:class:`TfFromPoses`: the
ego's VehicleMeta; a CAV's FeatureMap ``sender_pose``, ``world -> cav_<id>_lidar`` - a CAV's own
/tf stays in its domain, and only its LiDAR pose crosses over V2V).
"""

from __future__ import annotations

from ..msg_types import FEATURE_MAP, TF_MESSAGE, VEHICLE_META
from ..scenes.bag import (
    cdr_header_stamp_ns,
    msg_definition,
    static_transforms,
    tf_transform,
    vehicle_transforms,
)
from ..topics import is_sensor_topic, lidar_frame, vehicle_of

_HEADER_TYPES = {"Header", "std_msgs/Header", "std_msgs/msg/Header"}
# type -> (id field, ROS LiDAR pose field) of the messages that carry only a vehicle's LiDAR
# pose; a VehicleMeta carries both its poses and gives both transforms (vehicle_transforms)
POSE_FIELDS = {FEATURE_MAP: ("sender_id", "sender_pose")}


class Cdr:
    """CDR encoders / decoders of message types by name (``pkg/msg/Name``), built once a type."""

    def __init__(self) -> None:
        self._dec: dict = {}
        self._enc: dict = {}
        self._defs: dict = {}

    def definition(self, type_name: str) -> str:
        """The ros2msg schema text of ``type_name`` (``scenes.bag.msg_definition``), cached."""
        if type_name not in self._defs:
            self._defs[type_name] = msg_definition(type_name)
        return self._defs[type_name]

    def decode(self, type_name: str, data: bytes):
        """CDR bytes -> a message object (attributes as the .msg fields)."""
        if type_name not in self._dec:
            from mcap_ros2._dynamic import generate_dynamic

            self._dec[type_name] = generate_dynamic(type_name, self.definition(type_name))[type_name]
        return self._dec[type_name](bytes(data))

    def encode(self, type_name: str, msg: dict) -> bytes:
        """A message as nested dicts -> CDR bytes."""
        if type_name not in self._enc:
            from mcap_ros2._dynamic import serialize_dynamic

            self._enc[type_name] = serialize_dynamic(type_name, self.definition(type_name))[type_name]
        return bytes(self._enc[type_name](msg))


def starts_with_header(definition: str) -> bool:
    """True when the first field of a .msg / ros2msg text is a std_msgs/Header."""
    for line in definition.splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            return line.split()[0] in _HEADER_TYPES
    return False


def _ns(t) -> int:
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


def message_stamp(msg) -> int | None:
    """The stamp (ns) of a decoded message: its header's; else the header of the first element of
    its first non-empty array of stamped messages (MarkerArray, TFMessage); else its first time
    field (Clock); None when it has none."""
    header = getattr(msg, "header", None)
    if header is not None:
        return _ns(header.stamp)
    for name in getattr(msg, "__slots__", ()):
        value = getattr(msg, name)
        if isinstance(value, list) and value and hasattr(value[0], "header"):
            return _ns(value[0].header.stamp)
        if hasattr(value, "sec") and hasattr(value, "nanosec"):
            return _ns(value)
    return None


class StampReader:
    """``reader(type_name, cdr) -> stamp ns | None``: a type whose first field is a Header is read
    from its first bytes (``scenes.bag.cdr_header_stamp_ns``: no decode, cheap for clouds), any
    other type is decoded (:func:`message_stamp`) - a MarkerArray starts with its length."""

    def __init__(self, cdr: Cdr | None = None) -> None:
        self.cdr = cdr or Cdr()
        self._headed: dict[str, bool] = {}

    def __call__(self, type_name: str, data: bytes) -> int | None:
        if type_name not in self._headed:
            self._headed[type_name] = starts_with_header(self.cdr.definition(type_name))
        if self._headed[type_name]:
            return cdr_header_stamp_ns(bytes(data[:12]))
        return message_stamp(self.cdr.decode(type_name, data))


class SceneClock:
    """The log time of a message on the replay's time base (the scene bag's stamps), as a viewer
    or a bag needs it: the replayed sensor topics set the clock; a message stamped near it (within
    ``max_skew_ns``: a frame's outputs, a CAV's feature) is logged at its stamp, any other (the
    links' wall-clock diagnostics, an unstamped message) at the clock's time - or None before the
    first replayed message (the caller holds it or drops it)."""

    def __init__(self, max_skew_ns: int = 60 * 1_000_000_000) -> None:
        self.max_skew_ns = max_skew_ns
        self.now: int | None = None

    def log_time(self, topic: str, stamp: int | None) -> int | None:
        """The log time (ns) of a message of ``topic`` stamped ``stamp`` (None: unstamped)."""
        if stamp is not None and is_sensor_topic(topic):
            self.now = stamp if self.now is None else max(self.now, stamp)
            return stamp
        if stamp is not None and self.now is not None and abs(stamp - self.now) <= self.max_skew_ns:
            return stamp
        return self.now


def pose_dict(pose) -> dict:
    """A decoded geometry_msgs/Pose -> the dict ``scenes.bag.tf_transform`` takes."""
    p, q = pose.position, pose.orientation
    return {"position": {"x": p.x, "y": p.y, "z": p.z},
            "orientation": {"x": q.x, "y": q.y, "z": q.z, "w": q.w}}


class TfFromPoses:
    """``tf(type_name, cdr) -> TFMessage CDR | None``: the transforms of a message that carries a
    vehicle's pose, stamped like the message: a VehicleMeta's ``world -> cav_<id>_base_link ->
    cav_<id>_lidar``, a FeatureMap's ``world -> cav_<id>_lidar`` (:data:`POSE_FIELDS`)."""

    def __init__(self, cdr: Cdr | None = None) -> None:
        self.cdr = cdr or Cdr()

    @staticmethod
    def carries_pose(type_name: str) -> bool:
        """Whether messages of ``type_name`` give a transform."""
        return type_name == VEHICLE_META or type_name in POSE_FIELDS

    def transforms(self, type_name: str, msg) -> list[dict]:
        """The transforms of a decoded message ([] for a type without a pose)."""
        if type_name == VEHICLE_META:
            return vehicle_transforms(_ns(msg.header.stamp), msg.vehicle_id, msg.lidar_pose, msg.true_ego_pos)
        if type_name not in POSE_FIELDS:
            return []
        id_field, pose_field = POSE_FIELDS[type_name]
        return [tf_transform(_ns(msg.header.stamp), lidar_frame(getattr(msg, id_field)),
                             pose_dict(getattr(msg, pose_field)))]

    def __call__(self, type_name: str, data: bytes) -> bytes | None:
        if not self.carries_pose(type_name):
            return None
        return self.cdr.encode(TF_MESSAGE, {"transforms": self.transforms(type_name, self.cdr.decode(type_name, data))})


class ReplayTf:
    """The TF a replay publishes into each vehicle domain, as TFMessage CDR. ``domain_of``
    {vehicle id: ROS domain} (the vehicles replayed)."""

    def __init__(self, domain_of: dict, cdr: Cdr | None = None) -> None:
        self.domain_of = dict(domain_of)
        self.cdr = cdr or Cdr()
        self._poses = TfFromPoses(self.cdr)

    def frame(self, items) -> dict[int, bytes]:
        """One replayed frame's ``/tf`` per domain: of ``items`` ``[(topic, type name, cdr)]``, the
        ``world -> cav_<id>_base_link -> cav_<id>_lidar`` transforms of each replayed vehicle's
        VehicleMeta (stamped with the scan stamp), all of a domain's vehicles in one message; {}
        without poses."""
        out: dict[int, list] = {}
        for topic, type_name, data in items:
            vehicle = vehicle_of(topic)
            if type_name == VEHICLE_META and vehicle in self.domain_of:
                out.setdefault(self.domain_of[vehicle], []).extend(
                    self._poses.transforms(type_name, self.cdr.decode(type_name, data)))
        return {d: self.cdr.encode(TF_MESSAGE, {"transforms": tfs}) for d, tfs in out.items()}

    def static(self, stamp_ns: int) -> bytes:
        """The ``/tf_static`` message (:func:`static_transforms`), the same for every domain."""
        return self.cdr.encode(TF_MESSAGE, {"transforms": static_transforms(stamp_ns)})
