"""The ROS names of a vehicle, the one place they are built: its topics ``/cav_<id>/<name>`` (the
scene bag, the nodes and the supervisor's plan) and its LiDAR frame ``cav_<id>_lidar``."""

from __future__ import annotations

POINTS = "lidar/points"
POSE = "pose"
GROUND_TRUTH = "ground_truth"
FEATURE = "feature"
DETECTIONS = "detections"
MARKERS = "markers"
_PREFIX = "cav_"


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
