import numpy as np
import pytest

from v2vlc_core.errors import V2VLCError
from v2vlc_core.eval.ap import evaluate, filter_to_range, in_range_mask, match_frame, voc_ap


def car(x, y, yaw=0.0, length=4.0, w=2.0):
    return [x, y, 0.0, length, w, 1.5, yaw]


def frame(preds, scores, gts):
    return {"pred_boxes": np.array(preds, float).reshape(-1, 7), "pred_scores": np.array(scores, float),
            "gt_boxes": np.array(gts, float).reshape(-1, 7)}


FAR = car(50, 30)  # overlaps nothing


def test_perfect_detections():
    frames = [frame([car(0, 0), car(10, 0, 0.3)], [0.9, 0.8], [car(10, 0, 0.3), car(0, 0)]),
              frame([car(-5, 3)], [0.4], [car(-5, 3)])]
    r = evaluate(frames)
    assert r["ap_30"] == r["ap_50"] == r["ap_70"] == pytest.approx(1.0)
    assert (r["n_gt"], r["n_pred"], r["n_frames"], r["no_gt"], r["order"]) == (3, 3, 2, False, "global")
    assert r["precision_recall"]["ap_50"]["recall"] == [1 / 3, 2 / 3, 1.0]


def test_tp_then_fp_and_fp_then_tp():
    # one GT; TP scored above the FP: recall 1 reached at precision 1 -> AP 1
    assert evaluate([frame([car(0, 0), FAR], [0.9, 0.1], [car(0, 0)])])["ap_50"] == pytest.approx(1.0)
    # FP above the TP: recall 1 first reached at precision 1/2 -> AP 0.5
    assert evaluate([frame([car(0, 0), FAR], [0.1, 0.9], [car(0, 0)])])["ap_50"] == pytest.approx(0.5)


def test_two_gt_hand_computed_curve():
    # ranking TP, FP, TP over 2 GT: P/R = (1, .5), (.5, .5), (2/3, 1)
    # envelope: 1 on (0, .5], 2/3 on (.5, 1] -> AP = .5 + .5 * 2/3
    f = frame([car(0, 0), FAR, car(10, 0)], [0.9, 0.8, 0.7], [car(0, 0), car(10, 0)])
    assert evaluate([f])["ap_50"] == pytest.approx(0.5 + 1 / 3)
    assert voc_ap(np.array([0.5, 0.5, 1.0]), np.array([1.0, 0.5, 2 / 3])) == pytest.approx(0.5 + 1 / 3)


def test_threshold_is_inclusive_and_duplicates_are_fp():
    # 1x1 box inside a 2x1 GT: IoU exactly 0.5 -> TP at 0.5 (>=), FP at 0.7
    f = frame([car(0.5, 0, length=1, w=1)], [0.9], [car(0, 0, length=2, w=1)])
    r = evaluate([f])
    assert r["ap_50"] == 1.0 and r["ap_70"] == 0.0 and r["ap_30"] == 1.0
    # two detections on one GT: the lower-scored one is a FP
    _, tp = match_frame(np.array([car(0, 0), car(0.1, 0)]), np.array([0.2, 0.9]), np.array([car(0, 0)]), [0.5])
    assert tp.tolist() == [[True, False]]


def test_greedy_takes_best_unmatched_gt():
    gts = np.array([car(0, 0), car(1.0, 0)])
    dets = np.array([car(0.9, 0), car(0.1, 0)])  # first det is closer to GT 1, second to GT 0
    scores, tp = match_frame(dets, np.array([0.9, 0.8]), gts, [0.5])
    assert tp.tolist() == [[True, True]] and scores.tolist() == [0.9, 0.8]


def test_ties_in_score_are_broken_by_frame_then_input_order():
    fp_frame = frame([FAR], [0.5], [])
    tp_frame = frame([car(0, 0)], [0.5], [car(0, 0)])
    assert evaluate([fp_frame, tp_frame])["ap_50"] == pytest.approx(0.5)
    assert evaluate([tp_frame, fp_frame])["ap_50"] == pytest.approx(1.0)
    # within a frame the input order decides
    assert evaluate([frame([FAR, car(0, 0)], [0.5, 0.5], [car(0, 0)])])["ap_50"] == pytest.approx(0.5)


def test_no_detections_and_no_gt():
    r = evaluate([frame([], [], [car(0, 0)]), frame([], [], [])])
    assert r["ap_50"] == 0.0 and r["n_gt"] == 1 and r["n_pred"] == 0 and not r["no_gt"]
    r = evaluate([frame([car(0, 0)], [0.9], [])])
    assert r["ap_30"] == 0.0 and r["no_gt"] and r["n_gt"] == 0 and not np.isnan(r["ap_70"])
    r = evaluate([])
    assert r["ap_50"] == 0.0 and r["no_gt"] and r["n_frames"] == 0


def test_global_sort_vs_opencood_order():
    # frame 0: a low-score TP; frame 1: a high-score FP and a missed GT (2 GT overall)
    frames = [frame([car(0, 0)], [0.1], [car(0, 0)]), frame([FAR], [0.9], [car(20, 0)])]
    # global: FP(0.9), TP(0.1): P/R (0,0), (.5,.5) -> AP = .5 * .5
    assert evaluate(frames)["ap_50"] == pytest.approx(0.25)
    # OpenCOOD: TP, FP in frame order: P/R (1,.5), (.5,.5) -> AP = .5 * 1
    r = evaluate(frames, opencood_order=True)
    assert r["ap_50"] == pytest.approx(0.5) and r["order"] == "opencood"


def test_custom_thresholds_keys():
    r = evaluate([frame([car(0, 0)], [1.0], [car(0, 0)])], iou_thresholds=(0.25, 0.5))
    assert set(k for k in r if k.startswith("ap_")) == {"ap_25", "ap_50"}


def test_filter_to_range():
    rng = [-140, -40, 140, 40]
    boxes = np.array([car(0, 0), car(139, 0), car(138.0, 0), car(0, 39.5, np.pi / 2), car(0, 38.9, 0.0),
                      car(137.9, 0, 0.3)])
    # inside; straddles x_max; touches x_max exactly (inclusive); rotated crosses y_max; inside;
    # centre and axis-aligned extent inside but a rotated corner outside
    assert in_range_mask(boxes, rng).tolist() == [True, False, True, False, True, False]
    assert filter_to_range(boxes, [-140, -40, -3, 140, 40, 1]).shape == (3, 7)
    assert filter_to_range(np.zeros((0, 7)), rng).shape == (0, 7)
    with pytest.raises(V2VLCError):
        filter_to_range(boxes, [1, 2, 3])


def test_evaluate_with_eval_range():
    f = frame([car(0, 0), car(139.5, 0)], [0.9, 0.95], [car(0, 0), car(139.5, 0)])
    r = evaluate([f], eval_range=[-140, -40, 140, 40])
    assert r["n_gt"] == 1 and r["n_pred"] == 1 and r["ap_70"] == 1.0


def test_bad_frames_raise():
    with pytest.raises(V2VLCError, match="pred_scores"):
        evaluate([frame([car(0, 0)], [0.5, 0.4], [car(0, 0)])])
    with pytest.raises(V2VLCError, match="keys"):
        evaluate([{"pred_boxes": np.zeros((0, 7))}])
    with pytest.raises(V2VLCError, match=r"\(N, 7\)"):
        evaluate([{"pred_boxes": np.zeros((2, 6)), "pred_scores": np.zeros(2), "gt_boxes": np.zeros((0, 7))}])
    with pytest.raises(V2VLCError, match="iou_thresholds"):
        evaluate([], iou_thresholds=(0.0,))


def test_single_frame_orders_agree_and_ap_bounded():
    rng = np.random.default_rng(0)
    gts = np.column_stack([rng.uniform(-30, 30, (20, 2)), np.zeros(20), np.full(20, 4.0), np.full(20, 2.0),
                           np.ones(20), rng.uniform(-np.pi, np.pi, 20)])
    preds = gts[rng.permutation(20)[:15]].copy()
    preds[:, :2] += rng.normal(0, 0.4, (15, 2))
    preds = np.vstack([preds, gts[:5] + [8, 8, 0, 0, 0, 0, 0]])
    f = {"pred_boxes": preds, "pred_scores": rng.random(20), "gt_boxes": gts}
    a, b = evaluate([f]), evaluate([f], opencood_order=True)
    for k in ("ap_30", "ap_50", "ap_70"):
        assert a[k] == b[k] and 0.0 <= a[k] <= 1.0
    assert a["ap_30"] >= a["ap_50"] >= a["ap_70"]
