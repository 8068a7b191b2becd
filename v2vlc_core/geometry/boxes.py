"""3-D boxes `[x, y, z, l, w, h, yaw]` (metres, radians; length along (cos yaw, sin yaw)).

Pure numpy helpers: OPV2V label -> box, corners, point-in-box tests.
"""

import numpy as np

from .poses import pose_to_matrix


def as_boxes(x, what: str, error: type[Exception] = ValueError) -> np.ndarray:
    """`x` as a float64 (N, 7) box array (None or empty -> (0, 7)); raises `error` naming `what`
    for a wrong shape or non-finite values."""
    a = np.asarray(x if x is not None else np.zeros((0, 7)), dtype=np.float64)
    if a.size == 0:
        return a.reshape(0, 7)
    if a.ndim != 2 or a.shape[1] != 7:
        raise error(f"{what} must be (N, 7) [x, y, z, l, w, h, yaw], got shape {a.shape}")
    if not np.isfinite(a).all():
        raise error(f"{what} holds NaN or Inf")
    return a


def wrap_angle(a):
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def vehicle_to_box(location, center, extent, angle, world_to_frame: np.ndarray) -> np.ndarray:
    """Box of an OPV2V vehicle label in a target frame.

    OPV2V: the box centre is `location + center` in WORLD coordinates (the offset is not rotated),
    `extent` holds half sizes, `angle` is `[roll, yaw, pitch]` in degrees. The box's eight corners
    are built in the world, moved into the target frame, and the box is re-fitted there (centre
    from the corners, yaw from the length axis) so a tilted frame is handled consistently.
    """
    location = np.asarray(location, dtype=np.float64)
    centre_world = location + np.asarray(center, dtype=np.float64)
    ex, ey, ez = (float(v) for v in extent)
    roll, yaw, pitch = (float(v) for v in angle)
    rot = pose_to_matrix([0, 0, 0, roll, yaw, pitch])[:3, :3]
    axis_l = world_to_frame[:3, :3] @ rot[:, 0]
    c = world_to_frame[:3, :3] @ centre_world + world_to_frame[:3, 3]
    box_yaw = float(wrap_angle(np.arctan2(axis_l[1], axis_l[0])))
    return np.array([c[0], c[1], c[2], 2 * ex, 2 * ey, 2 * ez, box_yaw])


def box_corners_bev(boxes: np.ndarray) -> np.ndarray:
    """(N, 7) boxes -> (N, 4, 2) BEV corners, counter-clockwise in the (x, y) plane."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    hl, hw = boxes[:, 3] / 2, boxes[:, 4] / 2
    local = np.stack([np.stack([hl, hw], -1), np.stack([-hl, hw], -1),
                      np.stack([-hl, -hw], -1), np.stack([hl, -hw], -1)], axis=1)  # (N,4,2)
    rx = local[..., 0] * c[:, None] - local[..., 1] * s[:, None]
    ry = local[..., 0] * s[:, None] + local[..., 1] * c[:, None]
    return np.stack([rx + boxes[:, None, 0], ry + boxes[:, None, 1]], axis=-1)


def range_mask(boxes, eval_range, error: type[Exception] = ValueError) -> np.ndarray:
    """(N,) bool: all four BEV corners of each box inside ``eval_range`` (bounds inclusive).

    ``eval_range`` is ``[x_min, y_min, x_max, y_max]`` or a 6-value lidar range whose z is ignored
    (OpenCOOD's GT crop). The one range test: ground truth, detections and scene statistics use it.
    """
    b = as_boxes(boxes, "boxes", error)
    r = [float(v) for v in eval_range]
    if len(r) == 6:  # lidar_range layout [x_min, y_min, z_min, x_max, y_max, z_max]
        r = [r[0], r[1], r[3], r[4]]
    if len(r) != 4 or not (r[0] < r[2] and r[1] < r[3]):
        raise error(f"eval_range must be [x_min, y_min, x_max, y_max] (or a 6-value lidar range) "
                    f"with min < max, got {list(eval_range)}")
    if b.shape[0] == 0:
        return np.zeros(0, dtype=bool)
    x0, y0, x1, y1 = r
    c = box_corners_bev(b)
    return ((c[..., 0] >= x0) & (c[..., 0] <= x1) & (c[..., 1] >= y0) & (c[..., 1] <= y1)).all(axis=1)


def transform_boxes(boxes, T: np.ndarray) -> np.ndarray:
    """(M, 7) boxes in frame A -> frame B under the 4x4 ``T`` (A -> B): the centre is moved, the
    yaw re-fitted from the rotated length axis (as :func:`vehicle_to_box` does), sizes kept."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    R = np.asarray(T, dtype=np.float64)[:3, :3]
    centres = b[:, :3] @ R.T + np.asarray(T, dtype=np.float64)[:3, 3]
    axis = np.stack([np.cos(b[:, 6]), np.sin(b[:, 6]), np.zeros(len(b))], axis=1) @ R.T
    yaw = wrap_angle(np.arctan2(axis[:, 1], axis[:, 0]))
    return np.concatenate([centres, b[:, 3:6], yaw[:, None]], axis=1)


def box_corners_3d(boxes: np.ndarray) -> np.ndarray:
    """(N, 7) boxes -> (N, 8, 3) corners: the 4 BEV corners at the bottom, then at the top."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    bev = box_corners_bev(boxes)
    zb = (boxes[:, 2] - boxes[:, 5] / 2)[:, None, None].repeat(4, 1)
    zt = (boxes[:, 2] + boxes[:, 5] / 2)[:, None, None].repeat(4, 1)
    return np.concatenate([np.concatenate([bev, zb], -1), np.concatenate([bev, zt], -1)], axis=1)


def points_in_boxes(points: np.ndarray, boxes: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """(P, >=3) points, (M, 7) boxes -> (P, M) bool: point inside box (optionally grown by margin)."""
    pts = np.asarray(points[:, :3], dtype=np.float64)
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    if len(boxes) == 0 or len(pts) == 0:
        return np.zeros((len(pts), len(boxes)), dtype=bool)
    d = pts[:, None, :] - boxes[None, :, :3]  # (P, M, 3)
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    lx = d[..., 0] * c + d[..., 1] * s
    ly = -d[..., 0] * s + d[..., 1] * c
    return ((np.abs(lx) <= boxes[:, 3] / 2 + margin) & (np.abs(ly) <= boxes[:, 4] / 2 + margin)
            & (np.abs(d[..., 2]) <= boxes[:, 5] / 2 + margin))
