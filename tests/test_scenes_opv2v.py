"""OPV2V reader/writer: layout, timeline, RSU order, and errors that name the file; cooperative
frames: range, max_cav, own-point removal, GT de-duplication, projection into the ego frame."""

import numpy as np
import pytest

from v2vlc_core.errors import SceneFormatError
from v2vlc_core.geometry.poses import pose_to_matrix
from v2vlc_core.scenes.cooperative import build_cooperative_frame
from v2vlc_core.scenes.opv2v import Scenario, list_scenarios, write_cav_frame, write_data_protocol


def _veh(x, y, yaw=0.0):
    return {"location": [x, y, 0.0], "center": [0.0, 0.0, 0.8], "extent": [2.0, 0.9, 0.8],
            "angle": [0.0, yaw, 0.0], "speed": 10.0}


def _scene(d, poses, vehicles=None, ts=(68, 70), pts=None):
    for cav, pose in poses.items():
        for t in ts:
            p = pts[cav] if pts else np.array([[5.0, 5.0, 0.0, 0.5]], np.float32)
            write_cav_frame(d, cav, t, p, {"lidar_pose": pose,
                                           "vehicles": (vehicles or {}).get(cav, {})})
    write_data_protocol(d, {"town": "unit"})
    return Scenario(d)


def test_layout_timeline_and_rsu_order(tmp_path):
    sc = _scene(tmp_path / "s", {12: [0] * 6, 3: [1, 0, 0, 0, 0, 0], -1: [2, 0, 0, 0, 0, 0]},
                {3: {7: _veh(4, 5, 30)}})
    (tmp_path / "s" / "3" / "000068_additional.yaml").write_text("junk: [")
    (tmp_path / "s" / "notes").mkdir()  # non-numeric folders are not CAVs
    sc = Scenario(tmp_path / "s")
    assert sc.cav_ids == [3, 12, -1] and sc.timestamps == ["000068", "000070"]
    assert sc.protocol == {"town": "unit"}
    f = sc.read(3, 68)
    assert f.timestamp == "000068" and f.points.shape == (1, 4) and f.points.dtype == np.float32
    assert list(f.vehicles) == [7] and np.allclose(f.vehicles[7].angle, [0, 30, 0])
    assert np.allclose(f.lidar_pose, [1, 0, 0, 0, 0, 0])
    assert [s.name for s in list_scenarios(tmp_path)] == ["s"]


def test_missing_pcd_names_the_file(tmp_path):
    _scene(tmp_path / "s", {1: [0] * 6})
    (tmp_path / "s" / "1" / "000070.pcd").unlink()
    with pytest.raises(SceneFormatError, match=r"1/000070\.pcd"):
        Scenario(tmp_path / "s")


def test_mismatched_timestamps_name_folder_and_stamps(tmp_path):
    _scene(tmp_path / "s", {1: [0] * 6, 2: [0] * 6})
    write_cav_frame(tmp_path / "s", 2, 72, np.zeros((1, 4), np.float32), {"lidar_pose": [0] * 6})
    with pytest.raises(SceneFormatError, match=r"s/2: timestamps differ.*000072"):
        Scenario(tmp_path / "s")


def test_corrupt_yaml_and_pcd_name_the_file(tmp_path):
    sc = _scene(tmp_path / "s", {1: [0] * 6})
    (tmp_path / "s" / "1" / "000068.yaml").write_text("lidar_pose: [1, 2\nvehicles: {")
    with pytest.raises(SceneFormatError, match=r"1/000068\.yaml.*corrupt"):
        sc.read(1, 68)
    (tmp_path / "s" / "1" / "000070.pcd").write_text("VERSION 0.7\nFIELDS x y\nDATA ascii\n")
    with pytest.raises(SceneFormatError, match=r"1/000070\.pcd"):
        sc.read(1, "000070")
    (tmp_path / "s" / "1" / "000068.yaml").write_text("vehicles: {}\n")
    with pytest.raises(SceneFormatError, match=r"000068\.yaml: no 'lidar_pose'"):
        sc.read(1, 68)
    with pytest.raises(SceneFormatError, match="no scenario folders"):
        list_scenarios(tmp_path / "s" / "1")


def test_cooperative_range_max_cav_and_gt_dedup(tmp_path):
    poses = {1: [0, 0, 1.9, 0, 0, 0], 2: [30, 40, 1.9, 0, 90, 0],  # 50 m: in range
             3: [60, 40, 1.9, 0, 0, 0],  # 72.1 m: out of range
             4: [-20, 0, 1.9, 0, 180, 0], 5: [0, 10, 1.9, 0, 0, 0], 6: [0, -10, 1.9, 0, 0, 0]}
    vehicles = {1: {50: _veh(10, 0), 2: _veh(30, 40, 90)}, 2: {50: _veh(10, 0), 51: _veh(35, 40),
                                                                1: _veh(0, 0)},
                3: {99: _veh(60, 50)}}
    sc = _scene(tmp_path / "s", poses, vehicles)
    f = build_cooperative_frame(sc, 68, max_cav=4)
    assert f.ego_id == 1 and f.cav_ids == [1, 2, 4, 5]  # 3 out of range, 6 over max_cav
    assert f.lidar_poses.shape == (4, 6) and len(f.points_ego) == 4
    assert sorted(f.gt_ids.tolist()) == [1, 2, 50, 51]  # de-duplicated; 99 from CAV 3 not used
    b = dict(zip(f.gt_ids.tolist(), f.gt_boxes))
    # world (10, 0, 0.8) -> ego LiDAR at z=1.9: (10, 0, -1.1)
    assert np.allclose(b[50], [10, 0, -1.1, 4.0, 1.8, 1.6, 0.0])
    assert np.isclose(b[2][6], np.pi / 2)
    f2 = build_cooperative_frame(sc, 68, comm_range=25.0, ego_id=2)
    assert f2.cav_ids == [2] and f2.ego_id == 2
    with pytest.raises(SceneFormatError, match="ego 9"):
        build_cooperative_frame(sc, 68, ego_id=9)


def test_projection_and_own_point_removal(tmp_path):
    ego_pose = [100.0, -20.0, 1.9, 1.5, 30.0, -2.0]
    cav_pose = [130.0, 5.0, 2.0, -3.0, 200.0, 4.0]
    w = np.array([[110.0, -5.0, 0.5], [125.0, 10.0, 1.0]])
    t_c = pose_to_matrix(cav_pose)
    in_cav = (np.linalg.inv(t_c)[:3, :3] @ w.T).T + np.linalg.inv(t_c)[:3, 3]
    own = np.array([[0.0, 0.0, -1.0, 0.2], [2.9, -1.05, 0.0, 0.2]], np.float32)  # on the car
    keep_edge = np.array([[3.0, 0.0, 0.0, 0.2], [0.0, 1.2, 0.0, 0.2]], np.float32)
    cav_pts = np.vstack([np.c_[in_cav, [0.4, 0.6]].astype(np.float32), own, keep_edge])
    pts = {1: np.vstack([own, keep_edge]), 2: cav_pts}
    sc = _scene(tmp_path / "s", {1: ego_pose, 2: cav_pose}, pts=pts)
    f = build_cooperative_frame(sc, 70)
    assert f.cav_ids == [1, 2]
    assert len(f.points_ego[0]) == 2 and len(f.points_ego[1]) == 4  # own-car points removed
    t_e = pose_to_matrix(ego_pose)
    expect = (np.linalg.inv(t_e)[:3, :3] @ w.T).T + np.linalg.inv(t_e)[:3, 3]
    got = f.points_ego[1][:2]
    assert got.dtype == np.float32
    assert np.allclose(got[:, :3], expect, atol=1e-4)
    assert np.allclose(got[:, 3], np.round(np.array([0.4, 0.6]) * 255) / 255)
