"""Cooperative frames for intermediate fusion (OpenCOOD's protocol, `proj_first=True`).

Per (scenario, timestamp): the ego plus the CAVs within the communication range, each CAV's
own-car points removed in its own frame, then every CAV's points projected into the ego LiDAR
frame (the paper's V2V metadata sharing), and ground truth as the union of the in-range CAVs'
labels, de-duplicated by vehicle id, in the ego frame.
"""

from dataclasses import dataclass

import numpy as np

from ..errors import SceneFormatError
from ..geometry.boxes import vehicle_to_box
from ..geometry.poses import planar_distance, pose_to_matrix, transform_points, x1_to_x2

# Points on the CAV's own body, in its LiDAR frame (OpenCOOD's mask_ego_points).
OWN_CAR_X = (-1.95, 2.95)
OWN_CAR_Y = (-1.1, 1.1)


@dataclass
class CoopFrame:
    """One cooperative sample; agent lists are ego first.

    `lidar_poses (A, 6)`, `points_ego` list of `(N_i, 4)` float32 in the ego LiDAR frame,
    `gt_boxes (M, 7)` / `gt_ids (M,)` in the ego frame, `frames` the CavFrames read (raw points).
    """

    scenario: str
    timestamp: str
    ego_id: int
    cav_ids: list
    lidar_poses: np.ndarray
    points_ego: list
    gt_boxes: np.ndarray
    gt_ids: np.ndarray
    frames: list


def remove_own_points(points: np.ndarray) -> np.ndarray:
    """Drop the points that fall on the vehicle itself (CAV's own LiDAR frame)."""
    x, y = points[:, 0], points[:, 1]
    on_car = ((x >= OWN_CAR_X[0]) & (x <= OWN_CAR_X[1])
              & (y >= OWN_CAR_Y[0]) & (y <= OWN_CAR_Y[1]))
    return points[~on_car]


def project_to_ego(points: np.ndarray, sensor_pose, ego_pose) -> np.ndarray:
    """A vehicle's raw scan -> float32 points in the ego LiDAR frame (the paper's Eq. 1).

    Own-car points are removed in the sensor's own frame first. The one definition of this step:
    offline samples and the runtime's CAV node both call it, so their features are bit-identical.
    """
    pts = remove_own_points(np.asarray(points).astype(np.float32, copy=False))
    return transform_points(x1_to_x2(sensor_pose, ego_pose), pts).astype(np.float32, copy=False)


def labels_to_boxes(vehicles: dict, world_to_frame: np.ndarray):
    """`{id: VehicleLabel}` -> (boxes (M, 7) float64, ids (M,) int64) in the given frame."""
    ids = np.array(sorted(vehicles), dtype=np.int64)
    if len(ids) == 0:
        return np.zeros((0, 7)), ids
    boxes = np.stack([vehicle_to_box(v.location, v.center, v.extent, v.angle, world_to_frame)
                      for v in (vehicles[int(i)] for i in ids)])
    return boxes, ids


def cavs_in_range(ego_pose, candidates, max_cav: int, comm_range: float) -> tuple[list, list]:
    """(kept ids, dropped ids) of ``candidates`` = ``[(cav_id, pose), ...]`` (ego excluded, in
    stacking order): a CAV is fused when its planar distance to the ego is within ``comm_range``
    and fewer than ``max_cav`` agents, the ego included, are kept. The one CAV-selection rule,
    used by offline frames, the ego node and the graph's ground truth."""
    kept, dropped = [], []
    for cav_id, pose in candidates:
        if len(kept) + 1 < max_cav and planar_distance(pose, ego_pose) <= comm_range:
            kept.append(cav_id)
        else:
            dropped.append(cav_id)
    return kept, dropped


def select_cavs(scenario, ts, ego_id=None, max_cav: int = 5, comm_range: float = 70.0):
    """(cav_ids ego first, poses (A, 6)): :func:`cavs_in_range` over the scenario's CAVs in sorted
    id order, from their LiDAR poses."""
    ego = scenario.cav_ids[0] if ego_id is None else int(ego_id)
    if ego not in scenario.cav_ids:
        raise SceneFormatError(f"{scenario.path}: ego {ego} is not a CAV of the scenario "
                               f"(have {scenario.cav_ids})")
    poses = {c: scenario.read_pose(c, ts) for c in scenario.cav_ids}
    kept, _ = cavs_in_range(poses[ego], [(c, poses[c]) for c in scenario.cav_ids if c != ego],
                            max_cav, comm_range)
    ids = [ego] + kept
    return ids, np.stack([poses[c] for c in ids])


def build_cooperative_frame(scenario, ts, max_cav: int = 5, comm_range: float = 70.0,
                            ego_id=None) -> CoopFrame:
    """The cooperative sample of `scenario` at `ts` (see module doc).

    Ego = the first CAV id in sorted order unless `ego_id` is given. Deviation from OpenCOOD,
    which truncates to `max_cav` before the range test: here the range test comes first, so a far
    CAV never takes the place of a near one. The ego vehicle's own box is in the ground truth when
    another in-range CAV labels it (as in OpenCOOD; the ego's own yaml never lists it).
    """
    from .opv2v import format_timestamp

    ts = format_timestamp(ts)
    cav_ids, _ = select_cavs(scenario, ts, ego_id, max_cav, comm_range)
    frames = [scenario.read(c, ts) for c in cav_ids]
    ego_pose = frames[0].lidar_pose
    world_to_ego = np.linalg.inv(pose_to_matrix(ego_pose))
    points_ego, merged = [], {}
    for f in frames:
        points_ego.append(project_to_ego(f.points, f.lidar_pose, ego_pose))
        for vid, label in f.vehicles.items():
            merged.setdefault(vid, label)  # same actor at the same stamp: first CAV's label
    gt_boxes, gt_ids = labels_to_boxes(merged, world_to_ego)
    return CoopFrame(scenario=scenario.name, timestamp=ts, ego_id=cav_ids[0], cav_ids=cav_ids,
                     lidar_poses=np.stack([f.lidar_pose for f in frames]),
                     points_ego=points_ego, gt_boxes=gt_boxes, gt_ids=gt_ids, frames=frames)
