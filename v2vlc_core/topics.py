"""The ROS names of a vehicle, the one place they are built: its topics ``/cav_<id>/<name>`` (the
scene bag, the nodes and the supervisor's plan), its LiDAR frame ``cav_<id>_lidar`` and the
frames' common parent :data:`WORLD_FRAME`; the graph-wide ``/tf``, ``/clock`` and ``/diagnostics``.

Every frame is ROS REP 103 right-handed (x forward, y left, z up): the CARLA (left-handed) data is
mirrored in y once, where a message is built or read (``scenes.bag``)."""

from __future__ import annotations

POINTS = "lidar/points"
POSE = "pose"
GROUND_TRUTH = "ground_truth"
FEATURE = "feature"
DETECTIONS = "detections"
MARKERS = "markers"
_PREFIX = "cav_"
WORLD_FRAME = "world"
TF = "/tf"
CLOCK = "/clock"
DIAGNOSTICS = "/diagnostics"


def vehicle_topic(vehicle_id, name: str) -> str:
    """``/cav_<vehicle_id>/<name>``."""
    return f"/{_PREFIX}{vehicle_id}/{name}"


def vehicle_of(topic: str) -> str | None:
    """``/cav_<id>/...`` -> ``"<id>"``; None for a topic outside the vehicles' namespaces."""
    first = topic.strip("/").split("/")[0]
    return first[len(_PREFIX):] if first.startswith(_PREFIX) else None


def lidar_frame(vehicle_id) -> str:
    """The frame id of a vehicle's LiDAR (its points, and the ego's detections)."""
    return f"{_PREFIX}{vehicle_id}_lidar"


def is_sensor_topic(topic: str) -> bool:
    """A vehicle's sensor topic (points, pose, ground truth): published by the bag replay, which
    starts once the graph is ready (so a subscriber of one cannot wait for its publisher)."""
    return vehicle_of(topic) is not None and topic.split("/", 2)[2] in (POINTS, POSE, GROUND_TRUTH)
