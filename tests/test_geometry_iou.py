import math

import numpy as np
import pytest
import torch

from v2vlc_core.errors import V2VLCError
from v2vlc_core.geometry.boxes import box_corners_bev
from v2vlc_core.geometry.iou import nearest_bev_iou, nms_bev, rotated_iou_bev


def box(x, y, length, w, yaw=0.0, z=0.0, h=1.5):
    return [x, y, z, length, w, h, yaw]


def test_identical_boxes_iou_one():
    b = np.array([box(3.0, -2.0, 4.2, 1.8, 0.7), box(0, 0, 1, 1, 0), box(5, 5, 2, 1, np.pi / 2)])
    iou = rotated_iou_bev(b, b)
    np.testing.assert_allclose(np.diag(iou), 1.0, atol=1e-12)


def test_unit_squares_offset_half():
    a = np.array([box(0, 0, 1, 1)])
    b = np.array([box(0.5, 0, 1, 1)])
    assert rotated_iou_bev(a, b)[0, 0] == pytest.approx(1 / 3, abs=1e-12)
    c = np.array([box(0.5, 0.5, 1, 1)])  # quarter overlap: 0.25 / 1.75
    assert rotated_iou_bev(a, c)[0, 0] == pytest.approx(1 / 7, abs=1e-12)


def test_square_and_rotated_45():
    # unit square vs itself rotated 45 deg about the centre: the intersection is a regular
    # octagon with side s = sqrt(2) - 1 (corners cut off: 4 triangles of legs t = (1 - s)/2).
    t = (1 - (math.sqrt(2) - 1)) / 2
    inter = 1 - 4 * (t * t / 2)  # = 2 (sqrt2 - 1)
    expected = inter / (2 - inter)
    a = np.array([box(0, 0, 1, 1)])
    b = np.array([box(0, 0, 1, 1, np.pi / 4)])
    assert inter == pytest.approx(2 * (math.sqrt(2) - 1))
    assert rotated_iou_bev(a, b)[0, 0] == pytest.approx(expected, abs=1e-12)


def test_rotation_by_90_of_rectangle():
    # 4x2 vs the same rotated 90 deg: intersection 2x2 = 4, union 8 + 8 - 4 = 12
    a = np.array([box(0, 0, 4, 2)])
    b = np.array([box(0, 0, 4, 2, np.pi / 2)])
    assert rotated_iou_bev(a, b)[0, 0] == pytest.approx(1 / 3, abs=1e-12)


def test_disjoint_touching_and_contained():
    a = np.array([box(0, 0, 1, 1)])
    assert rotated_iou_bev(a, np.array([box(5, 0, 1, 1)]))[0, 0] == 0.0
    assert rotated_iou_bev(a, np.array([box(1.0, 0, 1, 1)]))[0, 0] == pytest.approx(0.0, abs=1e-12)
    assert rotated_iou_bev(a, np.array([box(0, 0, 2, 2, 0.3)]))[0, 0] == pytest.approx(0.25, abs=1e-12)


def test_empty_and_degenerate_and_errors():
    assert rotated_iou_bev(np.zeros((0, 7)), np.array([box(0, 0, 1, 1)])).shape == (0, 1)
    assert rotated_iou_bev(np.array([box(0, 0, 0, 0)]), np.array([box(0, 0, 1, 1)]))[0, 0] == 0.0
    with pytest.raises(V2VLCError):
        rotated_iou_bev(np.zeros((3, 6)), np.zeros((1, 7)))
    with pytest.raises(V2VLCError):
        rotated_iou_bev(np.full((1, 7), np.nan), np.zeros((1, 7)))


def random_boxes(rng, n, spread=6.0):
    xy = rng.uniform(-spread, spread, (n, 2))
    lw = rng.uniform(0.5, 5.0, (n, 2))
    yaw = rng.uniform(-np.pi, np.pi, n)
    return np.column_stack([xy, np.zeros(n), lw, np.ones(n), yaw])


def test_against_shapely_random():
    shapely = pytest.importorskip("shapely")
    from shapely.geometry import Polygon

    rng = np.random.default_rng(0)
    a = random_boxes(rng, 40)
    b = random_boxes(rng, 30)
    ours = rotated_iou_bev(a, b)
    pa = [Polygon(c) for c in box_corners_bev(a)]
    pb = [Polygon(c) for c in box_corners_bev(b)]
    ref = np.array([[p.intersection(q).area / p.union(q).area for q in pb] for p in pa])
    assert shapely is not None
    assert (ref > 0).sum() > 100  # many overlapping pairs are checked
    np.testing.assert_allclose(ours, ref, atol=1e-9)


def test_symmetry_and_yaw_period():
    rng = np.random.default_rng(1)
    a = random_boxes(rng, 20, 3)
    b = random_boxes(rng, 25, 3)
    np.testing.assert_allclose(rotated_iou_bev(a, b), rotated_iou_bev(b, a).T, atol=1e-12)
    a2 = a.copy()
    a2[:, 6] += np.pi  # a box is the same polygon after a half turn
    np.testing.assert_allclose(rotated_iou_bev(a2, b), rotated_iou_bev(a, b), atol=1e-9)


def test_nms_hand_case():
    boxes = np.array([box(0, 0, 4, 2), box(0.2, 0, 4, 2), box(10, 0, 4, 2), box(0, 0, 4, 2, np.pi / 2)])
    scores = np.array([0.5, 0.9, 0.3, 0.8])
    # 1 (0.9) kept; 0 overlaps 1 (IoU 3.8*2/(8+8-7.6)=0.905) -> suppressed; 3 overlaps 1 with
    # IoU 1/3 -> kept at threshold 0.5, suppressed at 0.3; 2 is far away.
    assert nms_bev(boxes, scores, 0.5).tolist() == [1, 3, 2]
    assert nms_bev(boxes, scores, 0.3).tolist() == [1, 2]
    assert nms_bev(boxes, scores, 0.5, max_boxes=2).tolist() == [1, 3]
    assert nms_bev(np.zeros((0, 7)), np.zeros(0), 0.5).tolist() == []


def test_nms_threshold_is_strict_and_ties_stable():
    a = np.array([box(0, 0, 1, 1), box(0.5, 0, 1, 1)])  # IoU exactly 1/3
    assert nms_bev(a, [1.0, 1.0], 1 / 3 + 1e-12).tolist() == [0, 1]
    assert nms_bev(a, [1.0, 1.0], 0.3).tolist() == [0]


@pytest.mark.parametrize("spread", [8.0, 80.0])  # dense clusters / sparse scene: both code paths
def test_nms_matches_bruteforce(spread):
    rng = np.random.default_rng(3)
    boxes = random_boxes(rng, 150, spread)
    scores = rng.random(150)
    keep = nms_bev(boxes, scores, 0.2)
    iou = rotated_iou_bev(boxes, boxes)
    order = np.argsort(-scores, kind="stable")
    ref, dead = [], np.zeros(150, bool)
    for i in order:
        if dead[i]:
            continue
        ref.append(i)
        dead |= iou[i] > 0.2
    assert keep.tolist() == ref


def test_nearest_bev_iou():
    a = np.array([box(0, 0, 4, 2, 0.1), box(0, 0, 4, 2, np.pi / 2 - 0.1), box(0, 0, 4, 2, -3.0)])
    b = np.array([box(0, 0, 4, 2, 0.0), box(1, 0, 4, 2, 0.0)])
    iou = nearest_bev_iou(a, b)
    # first and third are treated as yaw 0, the second as yaw 90 deg (2x4)
    np.testing.assert_allclose(iou[:, 0], [1.0, 1 / 3, 1.0])
    np.testing.assert_allclose(iou[0, 1], 6 / 10)
    t = nearest_bev_iou(torch.tensor(a, dtype=torch.float32), torch.tensor(b, dtype=torch.float32))
    assert t.dtype == torch.float32 and t.shape == (3, 2)
    np.testing.assert_allclose(t.numpy(), iou, atol=1e-6)
