"""Occlusion share of scene_stats on a hand-made frame with known visibility."""

import numpy as np

from v2vlc_core.scenes.opv2v import write_cav_frame
from v2vlc_core.scenes.stats import format_stats, scene_stats


def _veh(x, y):
    return {"location": [x, y, 0.0], "center": [0, 0, 0.8], "extent": [2.0, 1.0, 0.8],
            "angle": [0, 0, 0], "speed": 0.0}


def test_hidden_share_counts_ego_unseen_but_cav_seen(tmp_path):
    d = tmp_path / "split" / "s"
    # ego at origin (LiDAR z = 1.9), CAV 2 at (20, 10). Vehicles: A at (10, 0) seen by ego,
    # B at (20, 5) seen only by CAV 2, C at (30, -10) seen by nobody, D at (100, 0) outside the
    # eval range; the ego's own box (id 1, labelled by CAV 2) is excluded.
    ego_pts = np.array([[10.0, 0.0, -1.1, 0.5]], np.float32)  # inside A (ego frame)
    cav_pts = np.array([[0.0, -5.0, -1.1, 0.5], [-10.0, -10.0, -1.1, 0.5]], np.float32)  # B, A
    veh = {10: _veh(10, 0), 11: _veh(20, 5), 12: _veh(30, -10), 13: _veh(100, 0)}
    write_cav_frame(d, 1, 0, ego_pts, {"lidar_pose": [0, 0, 1.9, 0, 0, 0], "vehicles": veh})
    write_cav_frame(d, 2, 0, cav_pts, {"lidar_pose": [20, 10, 1.9, 0, 0, 0],
                                       "vehicles": {**veh, 1: _veh(0, 0)}})
    st = scene_stats(tmp_path / "split", eval_range=(-48, -24, 48, 24))
    a = st["ranges"]["eval"]
    assert (a["gt"], a["ego_visible"], a["hidden_seen_by_other"], a["unseen_by_all"]) == (3, 1, 1, 1)
    assert np.isclose(a["share_hidden_seen_by_other"], 1 / 3)
    assert st["ranges"]["paper"]["gt"] == 4 and st["boxes_per_frame"]["mean"] == 5
    assert "33.3%" in format_stats(st)


def test_twin_generated_scene_through_reader_stats_and_bag(tmp_path):
    from v2vlc_core.cli.main import main as cli_main
    from v2vlc_core.scenes.bag import read_scene_bag
    from v2vlc_core.scenes.opv2v import list_scenarios

    assert cli_main(["scenes", "generate", "--out", str(tmp_path), "--split", "test", "--scenes",
                     "1", "--frames", "2", "--seed", "5", "--cavs", "2", "--beams", "8"]) == 0
    (sc,) = list_scenarios(tmp_path / "test")
    assert len(sc.cav_ids) == 2 and len(sc.timestamps) == 2
    st = scene_stats(tmp_path / "test")
    assert st["frames"] == 2 and st["boxes_per_frame"]["mean"] > 0
    assert cli_main(["scenes", "to-bag", str(sc.path), "--out", str(tmp_path / "t.mcap")]) == 0
    bag = read_scene_bag(tmp_path / "t.mcap")
    ref = sc.read(sc.cav_ids[1], sc.timestamps[1])
    assert np.array_equal(bag.frames[(ref.cav_id, ref.timestamp)].points, ref.points)
