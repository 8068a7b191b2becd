"""The ROS names of a vehicle, the one place they are built: its topics ``/cav_<id>/<name>`` (the
scene bag, the nodes and the supervisor's plan), its frames - the vehicle ``cav_<id>_base_link``
(REP 105) and under it its LiDAR ``cav_<id>_lidar`` - and their common parent :data:`WORLD_FRAME`
(with :data:`MAP_FRAME` under it); the graph-wide
``/tf``, ``/tf_static``, ``/clock`` and ``/diagnostics``.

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
#: REP 105's world-fixed frame, here the town map: the same as :data:`WORLD_FRAME` (identity,
#: on /tf_static), so a viewer whose fixed frame is ``map`` (RViz's default) places everything
MAP_FRAME = "map"
TF = "/tf"
TF_STATIC = "/tf_static"
CLOCK = "/clock"
DIAGNOSTICS = "/diagnostics"


def vehicle_topic(vehicle_id, name: str) -> str:
    """``/cav_<vehicle_id>/<name>``."""
    return f"/{_PREFIX}{vehicle_id}/{name}"


def vehicle_of(topic: str) -> str | None:
    """``/cav_<id>/...`` -> ``"<id>"``; None for a topic outside the vehicles' namespaces."""
    first = topic.strip("/").split("/")[0]
    return first[len(_PREFIX):] if first.startswith(_PREFIX) else None


def base_frame(vehicle_id) -> str:
    """The frame id of a vehicle's body (OPV2V ``true_ego_pos``): the parent of its LiDAR frame."""
    return f"{_PREFIX}{vehicle_id}_base_link"


def lidar_frame(vehicle_id) -> str:
    """The frame id of a vehicle's LiDAR (its points, and the ego's detections)."""
    return f"{_PREFIX}{vehicle_id}_lidar"


def is_sensor_topic(topic: str) -> bool:
    """A vehicle's sensor topic (points, pose, ground truth): published by the bag replay, which
    starts once the graph is ready (so a subscriber of one cannot wait for its publisher)."""
    return vehicle_of(topic) is not None and topic.split("/", 2)[2] in (POINTS, POSE, GROUND_TRUTH)


def is_replayed_topic(topic: str) -> bool:
    """A topic the bag replay publishes (a vehicle's sensor topic, :data:`TF`, :data:`TF_STATIC`):
    its publisher appears only once the graph is ready and the replay starts."""
    return is_sensor_topic(topic) or topic in (TF, TF_STATIC)
