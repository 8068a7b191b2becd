"""Scene generation: OPV2V layout, determinism by seed, the label rule, the cooperation share."""

import filecmp
from pathlib import Path

import numpy as np
import pytest

from v2vlc_core.errors import ConfigError
from v2vlc_core.geometry.boxes import points_in_boxes, vehicle_to_box
from v2vlc_core.geometry.poses import pose_to_matrix
from v2vlc_core.scenes.opv2v import Scenario, list_scenarios
from v2vlc_core.scenes.stats import CPU_EVAL_RANGE
from v2vlc_core.twin import EVAL_RANGES, LidarConfig, cooperation_share_from_frames, generate_split

SMALL = LidarConfig(channels=16, azimuth_resolution=0.8)


@pytest.fixture(scope="module")
def split(tmp_path_factory):
    out = tmp_path_factory.mktemp("twin")
    summary = generate_split(out, "test", n_scenes=2, n_frames=3, seed=7, n_cavs=(2, 3), lidar=SMALL)
    return out, summary


def test_writes_opv2v_layout(split):
    out, summary = split
    split_dir = Path(out) / "test"
    scen_dirs = sorted(p for p in split_dir.iterdir() if p.is_dir())
    assert [p.name for p in scen_dirs] == sorted(summary["scenarios"]) and len(scen_dirs) == 2
    for d in scen_dirs:
        assert len(d.name) == 19 and d.name.count("_") == 5  # YYYY_MM_DD_HH_MM_SS
        assert (d / "data_protocol.yaml").is_file()
        cavs = [p for p in d.iterdir() if p.is_dir()]
        assert 2 <= len(cavs) <= 3 and all(len(p.name) == 4 and p.name.isdigit() for p in cavs)
        stamps = None
        for c in cavs:
            names = sorted(p.name for p in c.iterdir())
            ts = sorted(n[:-5] for n in names if n.endswith(".yaml"))
            assert names == sorted([t + ".pcd" for t in ts] + [t + ".yaml" for t in ts])
            assert all(len(t) == 6 and t.isdigit() for t in ts)
            assert np.all(np.diff([int(t) for t in ts]) == 2)
            stamps = stamps or ts
            assert ts == stamps
            head = (c / f"{ts[0]}.pcd").read_bytes()[:400].decode()
            assert "FIELDS x y z rgb" in head and "DATA ascii" in head
    scen = list_scenarios(split_dir)
    assert len(scen) == 2
    fr = scen[0].read(scen[0].cav_ids[0], scen[0].timestamps[0])
    for key in ("lidar_pose", "true_ego_pos", "predicted_ego_pos", "ego_speed", "plan_trajectory",
                "vehicles"):
        assert key in fr.yaml
    assert fr.points.shape[1] == 4 and len(fr.points) > 1000
    assert np.all((fr.points[:, 3] >= 0) & (fr.points[:, 3] <= 1))
    v = next(iter(fr.vehicles.values()))
    np.testing.assert_allclose(v.center[:2], 0.0)
    np.testing.assert_allclose(v.center[2], v.extent[2])  # location on the ground, centre at h/2
    assert v.location[2] == 0.0
    assert summary["cav_frames"] == sum(len(s.cav_ids) * len(s.timestamps) for s in scen)


def test_label_rule_matches_points(split):
    """Labelled vehicles have >= 1 point of that CAV in their box; vehicles labelled by another CAV
    but not by this one have none; the CAV itself is never in its own labels."""
    out, _ = split
    checked = 0
    for scen in list_scenarios(Path(out) / "test"):
        for ts in scen.timestamps:
            frames = {c: scen.read(c, ts) for c in scen.cav_ids}
            union = {}
            for f in frames.values():
                union.update(f.vehicles)
            for c, f in frames.items():
                assert c not in f.vehicles
                world_to_lidar = np.linalg.inv(pose_to_matrix(f.lidar_pose))
                ids = [i for i in union if i != c]
                boxes = np.array([vehicle_to_box(union[i].location, union[i].center, union[i].extent,
                                                 union[i].angle, world_to_lidar) for i in ids])
                counts = points_in_boxes(f.points, boxes).sum(axis=0)
                for i, n in zip(ids, counts):
                    if i in f.vehicles:
                        assert n >= 1, (scen.name, ts, c, i)
                    else:
                        assert n == 0, (scen.name, ts, c, i)
                    checked += 1
    assert checked > 50


def test_same_seed_same_files_other_seed_differs(tmp_path, split):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    for d, seed in ((a, 3), (b, 3), (c, 4)):
        generate_split(d, "train", n_scenes=1, n_frames=2, seed=seed, n_cavs=2, lidar=SMALL)
    files_a = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    files_b = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    assert files_a == files_b and len(files_a) == 1 + 2 * 2 * 2
    for rel in files_a:
        assert filecmp.cmp(a / rel, b / rel, shallow=False), rel
    files_c = sorted(p.relative_to(c) for p in c.rglob("*") if p.is_file())
    assert files_c != files_a


def test_heldout_uses_other_style_and_bad_args(tmp_path):
    s = generate_split(tmp_path, "test_heldout", n_scenes=1, n_frames=1, seed=0, n_cavs=2, lidar=SMALL)
    assert s["town_style"] == "suburb"
    scen = Scenario(Path(s["split_dir"]) / s["scenarios"][0])
    assert scen.protocol["town_style"] == "suburb" and len(scen.cav_ids) == 2
    with pytest.raises(ConfigError, match="already exists"):  # never mixes with an older run
        generate_split(tmp_path, "test_heldout", n_scenes=1, n_frames=1, seed=0, n_cavs=2, lidar=SMALL)
    with pytest.raises(ConfigError):
        generate_split(tmp_path, "nope", 1, 1, 0)
    with pytest.raises(ConfigError):
        generate_split(tmp_path, "train", 1, 1, 0, town_style="mars")
    with pytest.raises(ConfigError):
        generate_split(tmp_path, "train", 1, 1, 0, n_cavs=(4, 2))


def test_cooperation_share_counts():
    def veh(x, y):
        return {"location": [x, y, 0.0], "center": [0, 0, 0.75], "extent": [2.0, 1.0, 0.75],
                "angle": [0, 0, 0], "speed": 0.0}
    ego_pose = np.array([0.0, 0.0, 1.9, 0, 0, 0])
    frame = {
        1000: (ego_pose, {5: veh(10, 0), 1001: veh(30, 0)}),
        1001: (np.array([30.0, 0, 1.9, 0, 180, 0]), {5: veh(10, 0), 6: veh(40, 20), 7: veh(56.5, 3),
                                                      1000: veh(0, 0)}),
        1002: (np.array([500.0, 0, 1.9, 0, 0, 0]), {8: veh(20, 0)}),  # out of comm range
    }
    r = cooperation_share_from_frames([frame])
    # paper range: 5, 1001 (ego sees), 6, 7 (coop only); the ego itself and far CAV's 8 not counted
    assert r["paper"] == {"share": 0.5, "coop_only": 2, "total": 4}
    # CPU range (cpu_base.yaml: x +-57.6, y +-28.8): 6 at y=20 is in, 7 at x=56.5 has corners beyond 57.6
    assert EVAL_RANGES["cpu"] == (CPU_EVAL_RANGE[0], CPU_EVAL_RANGE[2], CPU_EVAL_RANGE[1], CPU_EVAL_RANGE[3])
    assert r["cpu"] == {"share": 1 / 3, "coop_only": 1, "total": 3}
