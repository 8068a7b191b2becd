"""/tf and /tf_static published live by the bag replay into every vehicle domain, received by plain
rclpy subscribers in separate processes (tests/tf_peer.py): every scan's frame has its transform
from world at the scan's stamp, equal to the scene's ground-truth pose; the fixed transforms are
latched; each domain carries only its own vehicles."""

import json
from pathlib import Path

import numpy as np
import pytest
from runtime_util import Procs, read_json, small_scene, unique_domains

from v2vlc_core.geometry.poses import pose_to_matrix
from v2vlc_core.scenes.bag import MIRROR_Y, PERIOD_NS, T0_NS, ros_pose_from_carla

pytestmark = pytest.mark.ros
PEER = str(Path(__file__).parent / "tf_peer.py")
FRAMES = 3
MIRROR4 = np.eye(4)
MIRROR4[:3, :3] = MIRROR_Y   # the y mirror between CARLA and ROS frames, on 4x4 poses


def _matrix(translation, rotation) -> np.ndarray:
    x, y, z, w = rotation
    m = np.eye(4)
    m[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    m[:3, 3] = translation
    return m


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A 3-frame, 3-vehicle twin scene (16 beams) and its bag."""
    from v2vlc_core.scenes.opv2v import Scenario

    tmp = tmp_path_factory.mktemp("tf")
    scene, bag = small_scene(tmp, frames=FRAMES, cavs=3)
    return {"tmp": tmp, "scenario": Scenario(scene), "bag": bag}


def test_replay_publishes_tf_of_every_scan_and_latched_tf_static(world, tmp_path):
    from rosbags.typesys import Stores, get_typestore

    sc = world["scenario"]
    a, b, c = (str(v) for v in sc.cav_ids)
    doms = unique_domains(2)
    domain_of = {a: doms[0], b: doms[0], c: doms[1]}   # two vehicles share a domain, one has its own
    procs = Procs(tmp_path)
    try:
        peers = {d: procs.start(f"peer_{d}", [PEER, str(tmp_path / f"{d}.json"), str(FRAMES),
                                              *[f"/cav_{v}/lidar/points" for v, dv in domain_of.items() if dv == d]], d)
                 for d in doms}
        # every peer's clouds and /tf matched before the first frame: no scan can be missed
        replay = procs.module("replay", "v2vlc_ros.bag_replay", doms[0], params={
            "bag": str(world["bag"]), "vehicles": f"['{a}','{b}','{c}']",
            "domains": f"[{domain_of[a]},{domain_of[b]},{domain_of[c]}]", "rate": 0.0,
            "barrier_counts": "['/tf=1']", "barrier_strict": True, "linger": 8.0})
        for d, p in peers.items():
            assert p.wait(timeout=90) == 0, (procs.log(f"peer_{d}"), procs.log("replay"))
        # a subscriber that joins after the fixed transforms went out still gets them (latched)
        late = procs.start("late", [PEER, str(tmp_path / "late.json"), "0"], doms[1])
        assert late.wait(timeout=60) == 0, (procs.log("late"), procs.log("replay"))
        assert replay.wait(timeout=60) == 0, procs.log("replay")
    finally:
        procs.stop()
    done = json.loads(procs.log("replay").split("BAG_REPLAY_DONE ", 1)[1].splitlines()[0])
    assert done["messages"]["/tf"] == FRAMES * 2 and done["messages"]["/tf_static"] == 2

    upstream = get_typestore(Stores.ROS2_JAZZY).hash_rihs01("tf2_msgs/msg/TFMessage")
    stamps = [T0_NS + i * PERIOD_NS for i in range(FRAMES)]
    for d in doms:
        got = read_json(tmp_path / f"{d}.json")
        mine = {f"cav_{v}_{f}" for v, dv in domain_of.items() if dv == d for f in ("base_link", "lidar")}
        tf = {}
        for msg in got["tf"]:
            # one message per scan: all of the domain's vehicles, at one stamp
            assert {x["child"] for x in msg} == mine and len({x["stamp_ns"] for x in msg}) == 1, msg
            for x in msg:
                assert x["parent"] == ("world" if x["child"].endswith("_base_link")
                                       else x["child"].replace("_lidar", "_base_link"))
                tf[(x["stamp_ns"], x["child"])] = x
        assert sorted({s for s, _ in tf}) == stamps
        for topic, clouds in got["clouds"].items():
            vehicle = topic.split("/")[1].removeprefix("cav_")
            assert [m["stamp_ns"] for m in clouds] == stamps and all(m["points"] > 0 for m in clouds)
            for m in clouds:
                assert m["frame_id"] == f"cav_{vehicle}_lidar"
                mount = tf[(m["stamp_ns"], m["frame_id"])]   # the scan's frame, at the scan's stamp
                base = tf[(m["stamp_ns"], mount["parent"])]
                fr = sc.read(int(vehicle), sc.timestamps[(m["stamp_ns"] - T0_NS) // PERIOD_NS])
                ros = ros_pose_from_carla(fr.true_ego_pos)   # the scene's vehicle pose, in ROS frames
                assert base["translation"] == [ros["position"][k] for k in "xyz"]
                assert base["rotation"] == [ros["orientation"][k] for k in "xyzw"]
                # REP 103: world -> base_link -> lidar is the CARLA LiDAR pose mirrored in y (S T S),
                # as the clouds are
                chain = _matrix(base["translation"], base["rotation"]) @ _matrix(mount["translation"], mount["rotation"])
                np.testing.assert_allclose(chain, MIRROR4 @ pose_to_matrix(fr.lidar_pose) @ MIRROR4, atol=1e-9)
        (static,) = got["tf_static"]
        assert static == [{"stamp_ns": stamps[0], "parent": "world", "child": "map",
                           "translation": [0.0, 0.0, 0.0], "rotation": [0.0, 0.0, 0.0, 1.0]}]
        pubs = got["publishers"]
        assert [p["type_hash"] for p in pubs["/tf"]] == [upstream], pubs   # our TFMessage is upstream's
        assert [p["durability"] for p in pubs["/tf_static"]] == ["TRANSIENT_LOCAL"], pubs
        assert [p["durability"] for p in pubs["/tf"]] == ["VOLATILE"], pubs
    assert read_json(tmp_path / "late.json")["tf_static"] == read_json(tmp_path / f"{doms[1]}.json")["tf_static"]

