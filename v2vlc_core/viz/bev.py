"""Bird's-eye-view picture of a cooperative frame: each CAV's points in its own colour, the CAVs
named by id, ground truth boxes and, optionally, detections coloured by outcome (true / false
positive, ground truth found / missed, by the AP matching rule), all in the ego LiDAR frame.

Axes are drawn as the frame is defined (x right on the page, y up on the page); CARLA frames are
left-handed, so the picture is the mirror image of a top view of the world (y points right of the
driving direction).
"""

import numpy as np

from ..geometry.boxes import box_corners_bev, range_mask
from . import pyplot

# point colours kept apart from the outcome colours below (no green, red or magenta)
CAV_COLOURS = ("tab:blue", "tab:purple", "tab:cyan", "tab:olive", "tab:brown", "tab:gray")
# detection outcome colours, the same in every BEV picture
TP_COLOUR, FP_COLOUR, MISSED_COLOUR, GT_COLOUR, OUTSIDE_COLOUR = "#1a9850", "#d73027", "#e7298a", "black", "0.6"
VIEW_MARGIN_M = 5.0


def _draw_boxes(ax, boxes, colour, lw, label=None, ls="-", scores=None):
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    for i, c in enumerate(box_corners_bev(boxes)):
        poly = np.vstack([c, c[:1]])
        ax.plot(poly[:, 0], poly[:, 1], color=colour, lw=lw, ls=ls, label=label if i == 0 else None)
        # Heading tick: centre -> middle of the front edge.
        front = (c[0] + c[3]) / 2
        ax.plot([boxes[i, 0], front[0]], [boxes[i, 1], front[1]], color=colour, lw=lw)
        if scores is not None:
            ax.annotate(f"{float(scores[i]):.2f}", (boxes[i, 0], boxes[i, 1]), xytext=(0, 5),
                        textcoords="offset points", ha="center", color=colour, fontsize=5)


def detection_outcomes(gt_boxes, pred_boxes, pred_scores, eval_range=None, iou_threshold: float = 0.5) -> dict:
    """Boxes split for drawing, by the AP matching rule at ``iou_threshold``
    (:func:`v2vlc_core.eval.ap.assign_detections`): ``tp`` / ``fp`` detections (with their
    ``tp_scores`` / ``fp_scores``), ``found`` / ``missed`` ground truth inside ``eval_range`` and
    ``outside``: ground truth beyond it (not evaluated). Detections outside the range are left out,
    as the evaluation drops them."""
    from ..eval.ap import assign_detections

    gt = np.asarray(gt_boxes if gt_boxes is not None else np.zeros((0, 7)), np.float64).reshape(-1, 7)
    pb = np.asarray(pred_boxes if pred_boxes is not None else np.zeros((0, 7)), np.float64).reshape(-1, 7)
    ps = np.asarray(pred_scores if pred_scores is not None else np.ones(len(pb)), np.float64).reshape(-1)
    inside = range_mask(gt, eval_range) if eval_range is not None else np.ones(len(gt), bool)
    if eval_range is not None:
        keep = range_mask(pb, eval_range)
        pb, ps = pb[keep], ps[keep]
    pred_gt, found = assign_detections(pb, ps, gt[inside], iou_threshold)
    tp = pred_gt >= 0
    return {"tp": pb[tp], "tp_scores": ps[tp], "fp": pb[~tp], "fp_scores": ps[~tp],
            "found": gt[inside][found], "missed": gt[inside][~found], "outside": gt[~inside]}


def _draw_outcomes(ax, out: dict, show_scores: bool, iou_threshold: float) -> str:
    _draw_boxes(ax, out["outside"], OUTSIDE_COLOUR, 0.6, "ground truth, outside the eval range")
    _draw_boxes(ax, out["found"], GT_COLOUR, 0.8, "ground truth, found")
    _draw_boxes(ax, out["missed"], MISSED_COLOUR, 1.4, "ground truth, missed", ls="--")
    _draw_boxes(ax, out["tp"], TP_COLOUR, 1.0, f"true positive (IoU >= {iou_threshold:g})",
                scores=out["tp_scores"] if show_scores else None)
    _draw_boxes(ax, out["fp"], FP_COLOUR, 1.0, "false positive",
                scores=out["fp_scores"] if show_scores else None)
    return (f"TP {len(out['tp'])}, FP {len(out['fp'])}, missed {len(out['missed'])} "
            f"(IoU {iou_threshold:g})")


def _draw_vehicles(ax, cav_poses_ego, ids) -> None:
    for i, T in enumerate(cav_poses_ego):
        T = np.asarray(T)
        o, fwd, left = T[:2, 3], T[:2, 0], T[:2, 1]
        tri = np.array([o + 3.0 * fwd, o - 1.5 * fwd + 1.2 * left, o - 1.5 * fwd - 1.2 * left, o + 3.0 * fwd])
        colour = CAV_COLOURS[i % len(CAV_COLOURS)]
        ax.fill(tri[:, 0], tri[:, 1], color=colour, alpha=0.95, ec="black", lw=0.6, zorder=5)
        ax.annotate(("ego " if i == 0 else "CAV ") + str(ids[i]), (o[0], o[1]), xytext=(6, 6),
                    textcoords="offset points", fontsize=7, color="black", zorder=6,
                    bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": colour, "lw": 0.8})


def _view(view_range, eval_range, points_list):
    if view_range is not None:
        return [float(v) for v in view_range]
    if eval_range is not None:   # zoom to what is evaluated
        x0, y0, x1, y1 = (float(v) for v in eval_range)
        return [x0 - VIEW_MARGIN_M, y0 - VIEW_MARGIN_M, x1 + VIEW_MARGIN_M, y1 + VIEW_MARGIN_M]
    pts = np.concatenate([np.asarray(p)[:, :2] for p in points_list]) if points_list else np.zeros((0, 2))
    if len(pts) == 0:
        return [-50.0, -50.0, 50.0, 50.0]
    lo, hi = np.percentile(pts, 1, axis=0), np.percentile(pts, 99, axis=0)
    return [lo[0], lo[1], hi[0], hi[1]]


def draw_bev(points_list, gt_boxes=None, pred_boxes=None, pred_scores=None, cav_ids=None,
             cav_poses_ego=None, view_range=None, eval_range=None, title=None, ax=None,
             max_points: int = 60000, point_size: float = 0.3, show_scores: bool = False,
             iou_threshold: float = 0.5):
    """Draw one BEV picture; returns the matplotlib Figure.

    `points_list`: per CAV `(N_i, >=2)` points in the ego frame (ego first); `cav_poses_ego`:
    per CAV a 4x4 CAV->ego matrix (drawn as a triangle at the LiDAR, pointing along its x, named
    by its id); `eval_range`: `[x0, y0, x1, y1]`, drawn dashed; `view_range`: the plotted area
    (default: the evaluation range plus 5 m, else the points' extent). With `pred_boxes`, boxes are
    coloured by outcome (:func:`detection_outcomes`): true / false positives, found / missed ground
    truth; `show_scores` writes each detection's score. Points are subsampled deterministically
    (every k-th) to at most `max_points` per CAV.
    """
    plt = pyplot()
    if ax is None:
        fig, ax = plt.subplots(figsize=(12, 6), dpi=110)
    else:
        fig = ax.figure
    ids = list(cav_ids) if cav_ids is not None else list(range(len(points_list)))
    for i, pts in enumerate(points_list):
        pts = np.asarray(pts)
        p = pts[::max(1, int(np.ceil(len(pts) / max_points)))]
        name = ("ego " if i == 0 else "CAV ") + f"{ids[i]} points"
        ax.scatter(p[:, 0], p[:, 1], s=point_size, c=CAV_COLOURS[i % len(CAV_COLOURS)], linewidths=0,
                   label=name, rasterized=True, alpha=0.7)
    counts = None
    if pred_boxes is not None:
        counts = _draw_outcomes(ax, detection_outcomes(gt_boxes, pred_boxes, pred_scores, eval_range,
                                                       iou_threshold), show_scores, iou_threshold)
    elif gt_boxes is not None and len(gt_boxes):
        _draw_boxes(ax, gt_boxes, GT_COLOUR, 0.8, label="ground truth")
    if cav_poses_ego is not None:
        _draw_vehicles(ax, cav_poses_ego, ids)
    if eval_range is not None:
        x0, y0, x1, y1 = eval_range
        ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], "k--", lw=0.7, label="evaluation range")
    v = _view(view_range, eval_range, points_list)
    ax.set_xlim(v[0], v[2])
    ax.set_ylim(v[1], v[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, ego LiDAR frame)")
    ax.set_ylabel("y (m)")
    if title or counts:
        ax.set_title("\n".join(t for t in (title, counts) if t), fontsize=9)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, markerscale=12, frameon=False)
    return fig


def render_coop_frame(frame, out_path, view_range=None, eval_range=None, pred_boxes=None,
                      pred_scores=None, title=None, show_scores: bool = False):
    """Save the BEV picture of a `CoopFrame` (scenes.cooperative) to `out_path` (PNG, ...)."""
    from ..geometry.poses import x1_to_x2

    plt = pyplot()
    ego_pose = frame.lidar_poses[0]
    poses = [x1_to_x2(p, ego_pose) for p in frame.lidar_poses]
    title = title or (f"{frame.scenario} @ {frame.timestamp}: ego {frame.ego_id}, "
                      f"CAVs {frame.cav_ids}, {len(frame.gt_boxes)} GT boxes")
    fig = draw_bev(frame.points_ego, frame.gt_boxes, pred_boxes, pred_scores, frame.cav_ids,
                   poses, view_range, eval_range, title, show_scores=show_scores)
    fig.savefig(out_path, bbox_inches="tight")
    plt.close(fig)
    return out_path
