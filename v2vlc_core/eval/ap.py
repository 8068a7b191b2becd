"""Average precision of BEV vehicle detection, as OPV2V/OpenCOOD report it (numpy).

Protocol (see shared/notes/opv2v-format.md, "Evaluation"):

* IoU: exact rotated BEV polygon IoU (:func:`v2vlc_core.geometry.iou.rotated_iou_bev`).
* Matching, per frame: detections in descending score order (stable: equal scores keep input
  order); each takes the still-unmatched GT with the highest IoU (first on ties) and is a true
  positive when that IoU is ``>= threshold`` - the same rule as OpenCOOD, which counts a
  detection as FP only when ``max IoU < threshold`` - otherwise a false positive. Each GT is
  matched at most once.
* Ranking: by default all detections of all frames are sorted by score (stable, ties keep frame
  order, then in-frame order), the standard definition. ``opencood_order=True`` instead
  concatenates the per-frame lists in frame order with no global sort, which is what OpenCOOD
  does by default; the two can differ by many AP points. Results say which one was used.
* AP: VOC all-point interpolation - precision made monotone (running max from the right),
  summed over the recall steps.
* No detections: AP 0. No ground truth at all: AP 0.0 (not NaN) and ``no_gt = True`` in the
  result, so a caller can tell "nothing to find" from "found nothing".
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from v2vlc_core.errors import V2VLCError
from v2vlc_core.geometry.boxes import as_boxes, range_mask
from v2vlc_core.geometry.iou import rotated_iou_bev


class EvalError(V2VLCError):
    """Evaluation input (a frame's boxes/scores or the evaluation range) is malformed."""


def _boxes(x, what: str) -> np.ndarray:
    return as_boxes(x, f"ap: {what}", EvalError)


def in_range_mask(boxes, eval_range) -> np.ndarray:
    """(N,) bool: the box inside ``eval_range`` (:func:`v2vlc_core.geometry.boxes.range_mask`)."""
    return range_mask(boxes, eval_range, EvalError)


def filter_to_range(boxes, eval_range) -> np.ndarray:
    """Boxes whose BEV corners are all inside ``eval_range`` ([x_min, y_min, x_max, y_max],
    or a 6-value lidar range whose z is ignored), e.g. OPV2V's [-140, -40, 140, 40]."""
    b = _boxes(boxes, "boxes")
    return b[in_range_mask(b, eval_range)]


def match_frame(pred_boxes, pred_scores, gt_boxes, iou_thresholds: Sequence[float]):
    """Greedy per-frame matching. Returns ``(sorted_scores (K,), tp (T, K) bool)`` with the
    detections in descending score order and one row per IoU threshold."""
    pb = _boxes(pred_boxes, "pred_boxes")
    gb = _boxes(gt_boxes, "gt_boxes")
    ps = np.asarray(pred_scores if pred_scores is not None else np.zeros(0), dtype=np.float64).reshape(-1)
    if ps.shape[0] != pb.shape[0]:
        raise EvalError(f"ap: {pb.shape[0]} pred_boxes but {ps.shape[0]} pred_scores")
    if not np.isfinite(ps).all():
        raise EvalError("ap: pred_scores hold NaN or Inf")
    order = np.argsort(-ps, kind="stable")
    pb, ps = pb[order], ps[order]
    tp = np.zeros((len(iou_thresholds), pb.shape[0]), dtype=bool)
    if pb.shape[0] == 0 or gb.shape[0] == 0:
        return ps, tp
    iou = rotated_iou_bev(pb, gb)
    for t, thr in enumerate(iou_thresholds):
        tp[t] = _greedy_match(iou, thr) >= 0
    return ps, tp


def _greedy_match(iou: np.ndarray, thr: float) -> np.ndarray:
    """(K,) int: for detections in descending score order (rows of ``iou``), the GT each one
    matches (-1: false positive) - the matching rule of the module doc."""
    match = np.full(iou.shape[0], -1, dtype=np.int64)
    free = np.ones(iou.shape[1], dtype=bool)
    for i in range(iou.shape[0]):
        if not free.any():
            break
        cand = np.where(free, iou[i], -1.0)
        j = int(np.argmax(cand))
        if cand[j] >= thr:
            match[i] = j
            free[j] = False
    return match


def assign_detections(pred_boxes, pred_scores, gt_boxes, iou_threshold: float = 0.5):
    """``(pred_gt (K,) int, gt_found (M,) bool)`` in input order: the GT index each detection is
    matched to (-1: false positive) and which GT were found, by :func:`match_frame`'s rule (for
    pictures: true / false positives and missed vehicles)."""
    pb, gb = _boxes(pred_boxes, "pred_boxes"), _boxes(gt_boxes, "gt_boxes")
    ps = np.asarray(pred_scores, dtype=np.float64).reshape(-1)
    if ps.shape[0] != pb.shape[0]:
        raise EvalError(f"ap: {pb.shape[0]} pred_boxes but {ps.shape[0]} pred_scores")
    pred_gt = np.full(pb.shape[0], -1, dtype=np.int64)
    if pb.shape[0] and gb.shape[0]:
        order = np.argsort(-ps, kind="stable")
        pred_gt[order] = _greedy_match(rotated_iou_bev(pb[order], gb), float(iou_threshold))
    found = np.zeros(gb.shape[0], dtype=bool)
    found[pred_gt[pred_gt >= 0]] = True
    return pred_gt, found


def voc_ap(recall: np.ndarray, precision: np.ndarray) -> float:
    """VOC all-point interpolated AP from the cumulative recall/precision curve."""
    mrec = np.concatenate([[0.0], np.asarray(recall, dtype=np.float64), [1.0]])
    mpre = np.concatenate([[0.0], np.asarray(precision, dtype=np.float64), [0.0]])
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]  # monotone envelope
    step = np.nonzero(mrec[1:] != mrec[:-1])[0] + 1
    return float(np.sum((mrec[step] - mrec[step - 1]) * mpre[step]))


def _key(thr: float) -> str:
    return f"ap_{int(round(thr * 100)):02d}"


def check_thresholds(iou_thresholds: Sequence[float], where: str) -> list[float]:
    """The IoU thresholds as floats, each in (0, 1]; EvalError naming ``where`` otherwise."""
    thrs = [float(t) for t in iou_thresholds]
    if not thrs or any(not (0.0 < t <= 1.0) for t in thrs):
        raise EvalError(f"{where}: iou_thresholds must be in (0, 1], got {list(iou_thresholds)}")
    return thrs


def match_frames(frames: Iterable[dict], iou_thresholds: Sequence[float], eval_range=None, where: str = "ap"):
    """Per frame ``(sorted_scores (K,), tp (T, K) bool, n_gt)``: :func:`match_frame` on each frame
    dict (``pred_boxes``, ``pred_scores``, ``gt_boxes``), predictions and GT first restricted to
    ``eval_range`` when given. The per-frame step of :func:`evaluate`, shared with the bootstrap."""
    for fi, fr in enumerate(frames):
        try:
            pb, ps, gb = fr["pred_boxes"], fr["pred_scores"], fr["gt_boxes"]
        except (KeyError, TypeError) as exc:
            raise EvalError(f"{where}: frame {fi} needs keys pred_boxes, pred_scores, gt_boxes ({exc})") from exc
        pb = _boxes(pb, f"frame {fi} pred_boxes")
        gb = _boxes(gb, f"frame {fi} gt_boxes")
        ps = np.asarray(ps if ps is not None else np.zeros(0), dtype=np.float64).reshape(-1)
        if eval_range is not None:
            if ps.shape[0] != pb.shape[0]:
                raise EvalError(f"{where}: frame {fi}: {pb.shape[0]} pred_boxes but {ps.shape[0]} pred_scores")
            keep = in_range_mask(pb, eval_range)
            pb, ps = pb[keep], ps[keep]
            gb = filter_to_range(gb, eval_range)
        try:
            s, tp = match_frame(pb, ps, gb, iou_thresholds)
        except EvalError as exc:
            raise EvalError(f"frame {fi}: {exc}") from exc
        yield s, tp, gb.shape[0]


def evaluate(frames: Iterable[dict], iou_thresholds: Sequence[float] = (0.3, 0.5, 0.7),
             opencood_order: bool = False, eval_range=None) -> dict:
    """AP over frames, each ``{"pred_boxes" (K,7), "pred_scores" (K,), "gt_boxes" (M,7)}``.

    Args:
        iou_thresholds: thresholds; the keys are ``ap_<100*thr>`` (``ap_30``, ``ap_50``, ``ap_70``).
        opencood_order: rank by per-frame concatenation (OpenCOOD default) instead of a
            global score sort.
        eval_range: if given, predictions and GT are both restricted to boxes fully inside it
            (:func:`filter_to_range`); by default the caller has already filtered.

    Returns:
        ``{"ap_30", "ap_50", "ap_70", "n_gt", "n_pred", "n_frames", "no_gt", "order",
        "iou_thresholds", "precision_recall": {"ap_50": {"precision", "recall", "scores"}, ...}}``.
    """
    thrs = check_thresholds(iou_thresholds, "ap")
    all_scores, all_tp = [], []
    n_gt = n_frames = 0
    for s, tp, n in match_frames(frames, thrs, eval_range=eval_range, where="ap"):
        all_scores.append(s)
        all_tp.append(tp)
        n_gt += n
        n_frames += 1
    scores = np.concatenate(all_scores) if all_scores else np.zeros(0)
    tp = np.concatenate(all_tp, axis=1) if all_tp else np.zeros((len(thrs), 0), dtype=bool)
    if not opencood_order:
        order = np.argsort(-scores, kind="stable")  # stable: ties keep frame, then in-frame order
        scores, tp = scores[order], tp[:, order]
    result: dict = {
        "n_gt": int(n_gt), "n_pred": int(scores.shape[0]), "n_frames": int(n_frames),
        "no_gt": n_gt == 0, "order": "opencood" if opencood_order else "global",
        "iou_thresholds": thrs, "precision_recall": {},
    }
    for t, thr in enumerate(thrs):
        ctp = np.cumsum(tp[t]).astype(np.float64)
        cfp = np.cumsum(~tp[t]).astype(np.float64)
        if n_gt == 0 or scores.shape[0] == 0:
            rec = ctp * 0.0
            prec = np.where(ctp + cfp > 0, ctp / np.maximum(ctp + cfp, 1), 0.0)
            ap = 0.0
        else:
            rec = ctp / n_gt
            prec = ctp / (ctp + cfp)
            ap = voc_ap(rec, prec)
        key = _key(thr)
        result[key] = ap
        result["precision_recall"][key] = {"precision": prec.tolist(), "recall": rec.tolist(),
                                           "scores": scores.tolist()}
    return result
