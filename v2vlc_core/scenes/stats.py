"""Scene statistics: sizes and how much cooperation can add (occlusion share).

The key number is the share of ground-truth vehicles in the ego's evaluation range that the ego
LiDAR does not see (no ego point inside the box, grown by `margin`) while another in-range CAV
does (>= 1 of its points inside). If it is small, cooperation is not needed on that data.
"""

import numpy as np

from ..geometry.boxes import points_in_boxes, range_mask
from .cooperative import build_cooperative_frame
from .opv2v import open_scenes

CPU_EVAL_RANGE = (-57.6, -28.8, 57.6, 28.8)  # cpu_base.yaml data.eval_range (a test checks they agree)
PAPER_EVAL_RANGE = (-140.0, -40.0, 140.0, 40.0)  # OpenCOOD / the paper


def box_hit_counts(points: np.ndarray, boxes: np.ndarray, margin: float = 0.0,
                   chunk: int = 16384) -> np.ndarray:
    """(M,) number of points inside each box; points far from every box are dropped first so
    the (P, M) test stays small."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    counts = np.zeros(len(boxes), dtype=np.int64)
    if len(boxes) == 0 or len(points) == 0:
        return counts
    reach = np.hypot(boxes[:, 3], boxes[:, 4]) / 2 + margin
    lo, hi = boxes[:, :2] - reach[:, None], boxes[:, :2] + reach[:, None]
    xy = points[:, :2]
    near = ((xy[:, None, :] >= lo[None]) & (xy[:, None, :] <= hi[None])).all(-1).any(1) \
        if len(points) * len(boxes) <= 4_000_000 else np.ones(len(points), bool)
    pts = points[near]
    for s in range(0, len(pts), chunk):
        counts += points_in_boxes(pts[s:s + chunk], boxes, margin=margin).sum(0)
    return counts


def _summary(values) -> dict:
    a = np.asarray(values, dtype=np.float64)
    if a.size == 0:
        return {"mean": 0.0, "min": 0.0, "max": 0.0}
    return {"mean": float(a.mean()), "min": float(a.min()), "max": float(a.max())}


def scene_stats(path, eval_range=CPU_EVAL_RANGE, max_cav: int = 5, comm_range: float = 70.0,
                margin: float = 0.1, extra_ranges=None, progress=None) -> dict:
    """Statistics of a scenario or split folder.

    Returns a dict with `scenarios`, `frames`, per-frame summaries (`cavs_per_frame` in the
    scenario, `cavs_in_range_per_frame`, `points_per_cav_frame`, `points_per_frame` over the
    in-range CAVs after own-car removal, `boxes_per_frame` of the union GT) and `ranges`: for the
    evaluation range and each extra range (default: the paper's) the counts `gt` (boxes fully
    inside, the ego's own box excluded: it is trivially unseen by the ego), `ego_visible`,
    `hidden_seen_by_other`, `unseen_by_all` and `share_hidden_seen_by_other`.
    ``progress(i, n, name)``, when given, is called before each scenario.
    """
    ranges = {"eval": tuple(float(v) for v in eval_range)}
    extra = {"paper": PAPER_EVAL_RANGE} if extra_ranges is None else dict(extra_ranges)
    for k, r in extra.items():
        ranges[k] = tuple(float(v) for v in r)
    scenarios = open_scenes(path)
    acc = {k: {"gt": 0, "ego_visible": 0, "hidden_seen_by_other": 0, "unseen_by_all": 0}
           for k in ranges}
    cavs, cavs_in, pts_cav, pts_frame, boxes = [], [], [], [], []
    n_frames = 0
    for i, sc in enumerate(scenarios):
        if progress is not None:
            progress(i, len(scenarios), sc.name)
        for ts in sc.timestamps:
            f = build_cooperative_frame(sc, ts, max_cav=max_cav, comm_range=comm_range)
            n_frames += 1
            cavs.append(len(sc.cav_ids))
            cavs_in.append(len(f.cav_ids))
            pts_cav.extend(len(fr.points) for fr in f.frames)
            pts_frame.append(sum(len(p) for p in f.points_ego))
            boxes.append(len(f.gt_boxes))
            keep = f.gt_ids != f.ego_id
            gtb = f.gt_boxes[keep]
            union = np.zeros(len(gtb), bool)
            for r in ranges.values():
                union |= range_mask(gtb, r)
            sel = gtb[union]
            ego_hit = box_hit_counts(f.points_ego[0], sel, margin) > 0
            other_hit = np.zeros(len(sel), bool)
            for p in f.points_ego[1:]:
                other_hit |= box_hit_counts(p, sel, margin) > 0
            for k, r in ranges.items():
                m = range_mask(sel, r)
                a = acc[k]
                a["gt"] += int(m.sum())
                a["ego_visible"] += int((m & ego_hit).sum())
                a["hidden_seen_by_other"] += int((m & ~ego_hit & other_hit).sum())
                a["unseen_by_all"] += int((m & ~ego_hit & ~other_hit).sum())
    for k, a in acc.items():
        a["range"] = list(ranges[k])
        a["share_hidden_seen_by_other"] = a["hidden_seen_by_other"] / a["gt"] if a["gt"] else 0.0
    return {"path": str(path), "scenarios": len(scenarios), "frames": n_frames,
            "max_cav": max_cav, "comm_range": comm_range, "margin": margin,
            "cavs_per_frame": _summary(cavs), "cavs_in_range_per_frame": _summary(cavs_in),
            "points_per_cav_frame": _summary(pts_cav), "points_per_frame": _summary(pts_frame),
            "boxes_per_frame": _summary(boxes), "ranges": acc}


def format_stats(stats: dict) -> str:
    """A plain-text table of `scene_stats` output."""
    lines = [f"scene statistics of {stats['path']}",
             f"  scenarios {stats['scenarios']}, frames {stats['frames']} "
             f"(max_cav {stats['max_cav']}, comm_range {stats['comm_range']} m)"]
    lines.append(f"  {'per frame':<28}{'mean':>10}{'min':>10}{'max':>10}")
    for key, label in (("cavs_per_frame", "CAVs in scenario"),
                       ("cavs_in_range_per_frame", "CAVs in range (ego incl.)"),
                       ("points_per_cav_frame", "points per CAV scan"),
                       ("points_per_frame", "points per coop frame"),
                       ("boxes_per_frame", "GT boxes (union)")):
        s = stats[key]
        lines.append(f"  {label:<28}{s['mean']:>10.1f}{s['min']:>10.0f}{s['max']:>10.0f}")
    lines.append(f"  {'range':<34}{'GT':>7}{'ego sees':>10}{'only other':>12}{'nobody':>8}"
                 f"{'share':>8}")
    for k, a in stats["ranges"].items():
        r = "[" + ", ".join(f"{v:g}" for v in a["range"]) + "]"
        lines.append(f"  {k + ' ' + r:<34}{a['gt']:>7}{a['ego_visible']:>10}"
                     f"{a['hidden_seen_by_other']:>12}{a['unseen_by_all']:>8}"
                     f"{100 * a['share_hidden_seen_by_other']:>7.1f}%")
    lines.append("  share = GT in range with no ego point inside (margin "
                 f"{stats['margin']} m) but >= 1 point of another CAV; ego's own box excluded")
    return "\n".join(lines)
