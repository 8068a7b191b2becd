"""Bird's-eye-view picture of a cooperative frame: each CAV's points in its own colour, ground
truth boxes, optional predicted boxes with scores, and the CAV poses, all in the ego LiDAR frame.

Axes are drawn as the frame is defined (x right on the page, y up on the page); CARLA frames are
left-handed, so the picture is the mirror image of a top view of the world (y points right of the
driving direction). Reusable for detections: pass `pred_boxes` / `pred_scores`.
"""

import numpy as np

from ..geometry.boxes import box_corners_bev
from . import pyplot

CAV_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:pink",
               "tab:olive", "tab:cyan")


def _draw_boxes(ax, boxes, colour, lw, label=None, scores=None):
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    for i, c in enumerate(box_corners_bev(boxes)):
        poly = np.vstack([c, c[:1]])
        ax.plot(poly[:, 0], poly[:, 1], color=colour, lw=lw, label=label if i == 0 else None)
        # Heading tick: centre -> middle of the front edge.
        front = (c[0] + c[3]) / 2
        ax.plot([boxes[i, 0], front[0]], [boxes[i, 1], front[1]], color=colour, lw=lw)
        if scores is not None:
            ax.text(c[0, 0], c[0, 1], f"{float(scores[i]):.2f}", color=colour, fontsize=6)


def draw_bev(points_list, gt_boxes=None, pred_boxes=None, pred_scores=None, cav_ids=None,
             cav_poses_ego=None, view_range=None, eval_range=None, title=None, ax=None,
             max_points: int = 60000, point_size: float = 0.3):
    """Draw one BEV picture; returns the matplotlib Figure.

    `points_list`: per CAV `(N_i, >=2)` points in the ego frame (ego first); `cav_poses_ego`:
    per CAV a 4x4 CAV->ego matrix (drawn as a triangle at the LiDAR, pointing along its x);
    `view_range` / `eval_range`: `[x0, y0, x1, y1]` (the latter drawn as a dashed rectangle).
    Points are subsampled deterministically (every k-th) to at most `max_points` per CAV.
    """
    plt = pyplot()

    if ax is None:
        fig, ax = plt.subplots(figsize=(12, 7), dpi=110)
    else:
        fig = ax.figure
    ids = list(cav_ids) if cav_ids is not None else list(range(len(points_list)))
    for i, pts in enumerate(points_list):
        pts = np.asarray(pts)
        step = max(1, int(np.ceil(len(pts) / max_points)))
        p = pts[::step]
        colour = CAV_COLOURS[i % len(CAV_COLOURS)]
        name = f"CAV {ids[i]}" + (" (ego)" if i == 0 else "")
        ax.scatter(p[:, 0], p[:, 1], s=point_size, c=colour, linewidths=0, label=name,
                   rasterized=True)
    if gt_boxes is not None and len(gt_boxes):
        _draw_boxes(ax, gt_boxes, "black", 1.0, label="ground truth")
    if pred_boxes is not None and len(pred_boxes):
        _draw_boxes(ax, pred_boxes, "red", 0.8, label="prediction", scores=pred_scores)
    if cav_poses_ego is not None:
        for i, T in enumerate(cav_poses_ego):
            T = np.asarray(T)
            o, fwd, left = T[:2, 3], T[:2, 0], T[:2, 1]
            tri = np.array([o + 3.0 * fwd, o - 1.5 * fwd + 1.2 * left, o - 1.5 * fwd - 1.2 * left,
                            o + 3.0 * fwd])
            colour = CAV_COLOURS[i % len(CAV_COLOURS)]
            ax.fill(tri[:, 0], tri[:, 1], color=colour, alpha=0.9, ec="black", lw=0.6)
            ax.text(o[0] + 2, o[1] + 2, str(ids[i]), fontsize=7, color=colour)
    if eval_range is not None:
        x0, y0, x1, y1 = eval_range
        ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], "k--", lw=0.7, label="eval range")
    if view_range is not None:
        ax.set_xlim(view_range[0], view_range[2])
        ax.set_ylim(view_range[1], view_range[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, ego LiDAR frame)")
    ax.set_ylabel("y (m)")
    if title:
        ax.set_title(title, fontsize=9)
    ax.legend(loc="upper right", fontsize=7, markerscale=12)
    return fig


def render_coop_frame(frame, out_path, view_range=(-100.0, -50.0, 100.0, 50.0), eval_range=None,
                      pred_boxes=None, pred_scores=None, title=None):
    """Save the BEV picture of a `CoopFrame` (scenes.cooperative) to `out_path` (PNG, ...)."""
    plt = pyplot()

    from ..geometry.poses import x1_to_x2

    ego_pose = frame.lidar_poses[0]
    poses = [x1_to_x2(p, ego_pose) for p in frame.lidar_poses]
    title = title or (f"{frame.scenario} @ {frame.timestamp}: ego {frame.ego_id}, "
                      f"CAVs {frame.cav_ids}, {len(frame.gt_boxes)} GT boxes")
    fig = draw_bev(frame.points_ego, frame.gt_boxes, pred_boxes, pred_scores, frame.cav_ids,
                   poses, view_range, eval_range, title)
    fig.savefig(out_path, bbox_inches="tight")
    plt.close(fig)
    return out_path
