"""CARLA pose convention (degrees, left-handed, [x, y, z, roll, yaw, pitch]) against the notes."""

import numpy as np

from v2vlc_core.geometry.poses import pose_to_matrix, transform_points, x1_to_x2


def _notes_formula(pose):
    x, y, z, r, yw, p = pose
    r, yw, p = np.radians([r, yw, p])
    cr, sr, cy, sy, cp, sp = np.cos(r), np.sin(r), np.cos(yw), np.sin(yw), np.cos(p), np.sin(p)
    m = np.eye(4)
    m[:3, :3] = [[cp * cy, cy * sp * sr - sy * cr, -cy * sp * cr - sy * sr],
                 [sy * cp, sy * sp * sr + cy * cr, -sy * sp * cr + cy * sr],
                 [sp, -cp * sr, cp * cr]]
    m[:3, 3] = (x, y, z)
    return m


def test_matches_notes_formula_with_roll_and_pitch():
    for pose in ([1.0, -2.0, 3.0, 7.0, 35.0, -11.0], [10, 5, 1.9, -3.5, -120.0, 4.0]):
        assert np.allclose(pose_to_matrix(pose), _notes_formula(pose), atol=1e-12)
        r = pose_to_matrix(pose)[:3, :3]
        assert np.allclose(r @ r.T, np.eye(3)) and np.isclose(np.linalg.det(r), 1.0)


def test_known_rotations():
    # yaw 90 maps x to +y
    assert np.allclose(pose_to_matrix([0, 0, 0, 0, 90, 0])[:3, 0], [0, 1, 0], atol=1e-12)
    # pitch rotates x towards +z (nose up)
    assert np.allclose(pose_to_matrix([0, 0, 0, 0, 0, 90])[:3, 0], [0, 0, 1], atol=1e-12)
    # roll: the y axis tilts towards -z (CARLA's left-handed roll)
    assert np.allclose(pose_to_matrix([0, 0, 0, 90, 0, 0])[:3, 1], [0, 0, -1], atol=1e-12)
    # roll = yaw = pitch = 0 and a translation
    expect = np.eye(4)
    expect[:3, 3] = (1, 2, 3)
    assert np.allclose(pose_to_matrix([1, 2, 3, 0, 0, 0]), expect)


def test_rotation_composes_yaw_pitch_roll_in_order():
    # R = Rz(yaw) @ Ry'(pitch) @ Rx'(roll) with CARLA's signs: build explicitly.
    roll, yaw, pitch = np.radians([12.0, 40.0, -8.0])
    rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    ry = np.array([[np.cos(pitch), 0, -np.sin(pitch)], [0, 1, 0], [np.sin(pitch), 0, np.cos(pitch)]])
    rx = np.array([[1, 0, 0], [0, np.cos(roll), np.sin(roll)], [0, -np.sin(roll), np.cos(roll)]])
    assert np.allclose(pose_to_matrix([0, 0, 0, 12.0, 40.0, -8.0])[:3, :3], rz @ ry @ rx)


def test_x1_to_x2_against_explicit_matrices():
    a, b = [5.0, 1.0, 1.9, 2.0, 30.0, -3.0], [-4.0, 8.0, 2.1, -1.0, 200.0, 1.5]
    ta, tb = _notes_formula(a), _notes_formula(b)
    assert np.allclose(x1_to_x2(a, b), np.linalg.inv(tb) @ ta)
    # A world point seen from a, moved to b, equals the world point seen from b.
    w = np.array([3.0, -7.0, 0.5, 1.0])
    in_a = (np.linalg.inv(ta) @ w)[:3]
    got = transform_points(x1_to_x2(a, b), np.array([[*in_a, 0.3]]))
    assert np.allclose(got[0, :3], (np.linalg.inv(tb) @ w)[:3]) and got[0, 3] == 0.3
    assert np.allclose(x1_to_x2(a, b) @ x1_to_x2(b, a), np.eye(4))


def test_transform_boxes_matches_refit_corners():
    """A box moved by a pose change keeps its size; its corners are the moved corners."""
    from v2vlc_core.geometry.boxes import box_corners_3d, transform_boxes
    from v2vlc_core.geometry.poses import transform_points, x1_to_x2

    boxes = np.array([[3.0, -2.0, 0.5, 4.5, 1.9, 1.6, 0.3], [-10.0, 7.0, 0.2, 4.0, 2.0, 1.5, -2.9]])
    T = x1_to_x2([5.0, 1.0, 1.8, 0.0, 40.0, 0.0], [-3.0, 2.0, 1.7, 0.0, -75.0, 0.0])
    moved = transform_boxes(boxes, T)
    assert np.allclose(moved[:, 3:6], boxes[:, 3:6])
    corners = box_corners_3d(boxes).reshape(-1, 3)
    want = transform_points(T, np.c_[corners, np.zeros(len(corners))])[:, :3].reshape(2, 8, 3)
    got = box_corners_3d(moved)
    # same corner set (the order may rotate with the yaw wrap)
    for g, w in zip(got, want):
        d = np.linalg.norm(g[:, None] - w[None], axis=-1).min(1)
        assert d.max() < 1e-9


def test_cavs_in_range_rule():
    """Range first, then the max_cav cap in stacking order; far or pose-less CAVs are dropped."""
    from v2vlc_core.scenes.cooperative import cavs_in_range

    ego = [0.0, 0.0, 0, 0, 0, 0]
    cands = [(1, [10.0, 0.0]), (2, [100.0, 0.0]), (3, [0.0, 69.9]), (4, [float("inf"), 0.0]), (5, [1.0, 1.0])]
    assert cavs_in_range(ego, cands, max_cav=5, comm_range=70.0) == ([1, 3, 5], [2, 4])
    assert cavs_in_range(ego, cands, max_cav=3, comm_range=70.0) == ([1, 3], [2, 4, 5])
    assert cavs_in_range(ego, [], max_cav=5, comm_range=70.0) == ([], [])
