"""MCAP scene bags: written by to-bag, read back by our reader, by the independent `rosbags`
package and by mcap-ros2-support's decoder; plus stats/show on a synthetic scene."""

import json
from pathlib import Path

import numpy as np
import pytest

from v2vlc_core.cli.main import main as cli_main
from v2vlc_core.errors import BagFormatError
from v2vlc_core.geometry.poses import pose_to_matrix
from v2vlc_core.msg_types import CLOCK, DETECTIONS, POINTCLOUD2, TF_MESSAGE, VEHICLE_META
from v2vlc_core.scenes.bag import (
    msg_definition,
    open_scene_bag,
    read_scene_bag,
    ros_boxes,
    ros_pose_from_carla,
    type_hash,
)
from v2vlc_core.scenes.bag_check import transform_matrix
from v2vlc_core.scenes.cooperative import labels_to_boxes
from v2vlc_core.scenes.opv2v import Scenario, write_cav_frame, write_data_protocol
from v2vlc_core.topics import vehicle_of

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    d = tmp_path_factory.mktemp("bag") / "2021_01_01_00_00_00"
    rng = np.random.default_rng(3)
    poses = {7: [10.0, 2.0, 1.9, 1.0, 15.0, -2.0], 9: [30.0, -8.0, 1.95, -0.5, 200.0, 1.0],
             -1: [20.0, 20.0, 4.0, 0.0, -90.0, 0.0]}
    for k, ts in enumerate((68, 70, 72)):
        for j, (cav, pose) in enumerate(poses.items()):
            pts = (rng.normal(size=(300 + 10 * j, 4)) * 20).astype(np.float32)
            pts[:, 3] = rng.integers(0, 256, len(pts)) / 255
            veh = {100 + m: {"location": [m * 4.0 + k, 3.0 * j, 0.1], "center": [0, 0, 0.8],
                             "extent": [2.2, 0.95, 0.8], "angle": [0.5, 33.0 * m, -1.0],
                             "speed": 5.0} for m in range(3)}
            meta = {"lidar_pose": [v + 0.1 * k for v in pose], "vehicles": veh}
            if cav >= 0:   # vehicles have a body pose; the road-side unit (-1) has only its LiDAR's
                meta["true_ego_pos"] = [pose[0] - 0.5 + 0.1 * k, pose[1], 0.0, 0.0, pose[4] + 1.0, 0.0]
            write_cav_frame(d, cav, ts, pts, meta)
    write_data_protocol(d, {"town": "unit"})
    out = d.parent / "scene.mcap"
    assert cli_main(["scenes", "to-bag", str(d), "--out", str(out)]) == 0
    return Scenario(d), out


def test_own_reader_gives_back_the_scene(scene):
    sc, bag_path = scene
    bag = read_scene_bag(bag_path)
    assert bag.name == sc.name and bag.cav_ids == sc.cav_ids and bag.timestamps == sc.timestamps
    assert bag.ego_id == 7 and len(bag.frames) == len(sc.cav_ids) * len(sc.timestamps)
    for (cav, ts), fr in bag.frames.items():
        ref = sc.read(cav, ts)
        assert fr.points.dtype == np.float32 and np.array_equal(fr.points, ref.points)
        assert np.array_equal(fr.lidar_pose, ref.lidar_pose)
        boxes, ids = labels_to_boxes(ref.vehicles, np.linalg.inv(pose_to_matrix(ref.lidar_pose)))
        assert np.array_equal(fr.gt_ids, ids) and np.allclose(fr.gt_boxes, boxes, atol=1e-12)
        assert fr.is_ego == (cav == 7)
        assert fr.stamp_ns == 1_600_000_000 * 10**9 + sc.timestamps.index(ts) * 100_000_000


def _matrix_from_ros_pose(pose: dict) -> np.ndarray:
    """ROS Pose dict -> 4x4 right-handed matrix (the quaternion formula, independent of the bag code)."""
    o = pose["orientation"]
    x, y, z, w = o["x"], o["y"], o["z"], o["w"]
    m = np.eye(4)
    m[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    p = pose["position"]
    m[:3, 3] = (p["x"], p["y"], p["z"])
    return m


def test_ros_pose_is_y_mirrored_carla_pose():
    pose = [3.0, -4.0, 1.9, 5.0, 40.0, -7.0]
    s = np.diag([1.0, -1.0, 1.0, 1.0])
    m_ros = _matrix_from_ros_pose(ros_pose_from_carla(pose))
    assert np.allclose(m_ros, s @ pose_to_matrix(pose) @ s, atol=1e-12)
    assert np.isclose(np.linalg.det(m_ros[:3, :3]), 1.0)
    # yaw 90 (CARLA: x to +y = right) is -90 in ROS (x to -y = right).
    q = ros_pose_from_carla([0, 0, 0, 0, 90, 0])["orientation"]
    assert np.allclose([q["z"], q["w"]], [-np.sqrt(0.5), np.sqrt(0.5)])


def test_mcap_layout_and_rosbag2_records(scene):
    from mcap.reader import make_reader

    _, bag_path = scene
    with open(bag_path, "rb") as f:
        r = make_reader(f)
        header = r.get_header()
        summary = r.get_summary()
        meta = {m.name: m.metadata for m in r.iter_metadata()}
    assert header.profile == "ros2"
    # per CAV points, pose, ground truth; /tf and /clock once a frame; /tf_static once
    assert summary.statistics.message_count == 34 and len(summary.channels) == 12
    for ch in summary.channels.values():
        schema = summary.schemas[ch.schema_id]
        assert ch.message_encoding == "cdr" and schema.encoding == "ros2msg"
        assert "reliability: reliable" in ch.metadata["offered_qos_profiles"]
        assert ch.metadata["topic_type_hash"].startswith("RIHS01_")
    names = {summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert names == {POINTCLOUD2, VEHICLE_META, DETECTIONS, TF_MESSAGE, CLOCK}
    assert "=" * 80 + "\nMSG: std_msgs/msg/Header" in msg_definition(VEHICLE_META)
    info = meta["rosbag2"]["serialized_metadata"]
    assert "rosbag2_bagfile_information" in info and "message_count: 34" in info
    assert json.loads(meta["v2vlc_scene"]["timestamps"]) == ["000068", "000070", "000072"]


def test_type_hashes_match_ros_generated_descriptions():
    for t in (POINTCLOUD2, VEHICLE_META, DETECTIONS):
        pkg, _, name = t.split("/")
        cands = [REPO / "install" / pkg / "share" / pkg / "msg" / f"{name}.json",
                 REPO / ".venv" / "share" / pkg / "msg" / f"{name}.json"]
        path = next((p for p in cands if p.exists()), None)
        if path is None:
            pytest.skip(f"no ROS-generated type description for {t}")
        want = json.loads(path.read_text())["type_hashes"][0]["hash_string"]
        assert type_hash(t, {t: msg_definition(t)}) == want


def test_rosbags_and_mcap_ros2_read_the_same(scene):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    sc, bag_path = scene
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for p in sorted((REPO / "msgs" / "msg").glob("*.msg")):
        types.update(get_types_from_msg(p.read_text(), f"v2vlc_msgs/msg/{p.stem}"))
    store.register(types)
    via_rosbags = {}
    with AnyReader([bag_path], default_typestore=store) as reader:
        for conn, t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            via_rosbags[(conn.topic, t)] = msg
    via_mcap = {}
    with open(bag_path, "rb") as f:
        for _s, ch, m, msg in make_reader(f, decoder_factories=[DecoderFactory()]) \
                .iter_decoded_messages():
            via_mcap[(ch.topic, m.log_time)] = msg
    assert via_rosbags.keys() == via_mcap.keys() and len(via_mcap) == 34
    t0 = 1_600_000_000 * 10**9
    n_tf = ref_pts = None
    for (topic, t), a in via_rosbags.items():
        b = via_mcap[(topic, t)]
        ts = sc.timestamps[(t - t0) // 100_000_000]
        if topic == "/tf_static":   # once, at the first frame: world -> map, the identity
            assert t == t0 and [(x.header.frame_id, x.child_frame_id) for x in a.transforms] == [("world", "map")]
            assert [x.child_frame_id for x in b.transforms] == ["map"]
            continue
        if topic in ("/tf", "/clock"):
            assert (a.clock.sec * 10**9 + a.clock.nanosec == t) if topic == "/clock" else \
                [(x.header.frame_id, x.child_frame_id) for x in a.transforms] == [
                    pair for c in sc.cav_ids for pair in (("world", f"cav_{c}_base_link"),
                                                          (f"cav_{c}_base_link", f"cav_{c}_lidar"))]
            if topic == "/tf":   # world -> base_link is true_ego_pos; the chain to the LiDAR its pose
                mirror = np.diag([1.0, -1.0, 1.0, 1.0])
                n_tf = len(a.transforms)
                for base, lidar in zip(a.transforms[::2], a.transforms[1::2]):
                    fr = sc.read(int(base.child_frame_id[4:-10]), ts)
                    m_base, m_lidar = (transform_matrix(x.transform) for x in (base, lidar))
                    body = fr.yaml.get("true_ego_pos", fr.lidar_pose)   # none: base_link is the LiDAR
                    assert np.allclose(m_base, mirror @ pose_to_matrix(body) @ mirror, atol=1e-9)
                    assert np.allclose(m_base @ m_lidar, mirror @ pose_to_matrix(fr.lidar_pose) @ mirror, atol=1e-9)
                    mounted = 1.8 < m_lidar[2, 3] < 4.1 and not np.allclose(m_lidar, np.eye(4))
                    assert mounted == ("true_ego_pos" in fr.yaml)
            continue
        cav = int(topic.split("/")[1][4:])
        ref = sc.read(cav, ts)
        if topic.endswith("/lidar/points"):
            pa = np.frombuffer(a.data.tobytes(), "<f4").reshape(-1, 4)
            pb = np.frombuffer(bytes(b.data), "<f4").reshape(-1, 4)
            ref_pts = ref.points * np.array([1, -1, 1, 1], np.float32)   # ROS frame: y mirrored
            assert np.array_equal(pa, ref_pts) and np.array_equal(pb, ref_pts)
            assert a.header.frame_id == b.header.frame_id == f"cav_{cav}_lidar"
            assert [fl.name for fl in a.fields] == ["x", "y", "z", "intensity"]
        elif topic.endswith("/pose"):
            assert np.array_equal(np.asarray(a.lidar_pose), ref.lidar_pose)
            assert np.array_equal(np.asarray(b.lidar_pose), ref.lidar_pose)
            assert a.pose.orientation.w == b.pose.orientation.w
            assert a.header.stamp.sec * 10**9 + a.header.stamp.nanosec == t
        else:
            assert [d.object_id for d in a.detections] == [d.object_id for d in b.detections] \
                == sorted(ref.vehicles)
            assert [d.yaw for d in a.detections] == [d.yaw for d in b.detections]
            want = ros_boxes(labels_to_boxes(ref.vehicles, np.linalg.inv(pose_to_matrix(ref.lidar_pose)))[0])
            assert np.array_equal([[d.center.y, d.yaw] for d in a.detections], want[:, [1, 6]].reshape(-1, 2))
    assert n_tf is not None and ref_pts is not None


def test_not_a_scene_bag(tmp_path):
    (tmp_path / "x.mcap").write_bytes(b"not an mcap file")
    with pytest.raises(BagFormatError, match="x.mcap"):
        read_scene_bag(tmp_path / "x.mcap")


def test_a_bag_of_another_message_definition_is_refused(scene, tmp_path):
    """A bag whose VehicleMeta lacks a field of this version's (written before it) is one clear
    error, not messages that decode wrong in the nodes; a comment-only difference is accepted."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    sc, bag_path = scene

    def rewrite(out, edit):
        with open(bag_path, "rb") as f:
            reader = make_reader(f)
            summary, meta = reader.get_summary(), list(reader.iter_metadata())
            with open(out, "wb") as g:
                w = Writer(g)
                w.start(profile="ros2", library="test")
                sid = {i: w.register_schema(schema.name, schema.encoding, edit(schema.name, bytes(schema.data)))
                       for i, schema in summary.schemas.items()}
                cid = {i: w.register_channel(ch.topic, ch.message_encoding, sid[ch.schema_id], dict(ch.metadata))
                       for i, ch in summary.channels.items()}
                for _s, ch, m in reader.iter_messages():
                    w.add_message(cid[ch.id], log_time=m.log_time, publish_time=m.publish_time, data=m.data)
                for md in meta:
                    w.add_metadata(md.name, dict(md.metadata))
                w.finish()
        return out

    def drop_field(name, data):   # the VehicleMeta of a version without true_ego_pos
        return data.replace(b"float64[6] true_ego_pos\n", b"") if name == VEHICLE_META else data

    def add_comment(name, data):
        return b"# a comment of another version\n" + data if name == VEHICLE_META else data

    with pytest.raises(BagFormatError, match="another definition of v2vlc_msgs/msg/VehicleMeta.*to-bag"):
        open_scene_bag(rewrite(tmp_path / "old.mcap", drop_field))
    assert open_scene_bag(rewrite(tmp_path / "commented.mcap", add_comment)).cav_ids == sc.cav_ids


def test_stats_and_show_commands(scene, tmp_path, capsys):
    sc, _ = scene
    assert cli_main(["scenes", "stats", str(sc.path), "--json"]) == 0
    st = json.loads(capsys.readouterr().out)
    assert st["frames"] == 3 and st["cavs_per_frame"]["mean"] == 3
    assert st["ranges"]["eval"]["range"] == [-57.6, -28.8, 57.6, 28.8]
    a = st["ranges"]["paper"]
    assert a["ego_visible"] + a["hidden_seen_by_other"] + a["unseen_by_all"] == a["gt"]
    out = tmp_path / "f.png"
    assert cli_main(["scenes", "show", str(sc.path.parent), "--frame", "2", "--out",
                     str(out)]) == 0
    assert out.read_bytes()[:4] == b"\x89PNG"
    assert cli_main(["scenes", "show", str(sc.path), "--frame", "5"]) == 2


def test_replay_plan_of_a_scene_bag(scene):
    """runtime.replay: the bag's frames in time order (pose, ground truth, then points), the
    raw CDR stamp of every message = its frame, the vehicles and their domains, pacing."""
    from v2vlc_core.runtime import replay
    from v2vlc_core.scenes.bag import cdr_header_stamp_ns

    sc, bag_path = scene
    stream = replay.BagStream(bag_path)
    frames = list(stream.frames())
    assert "v2vlc_scene" in stream.meta and len(frames) == 3
    assert [t for t, _ in frames] == sorted(t for t, _ in frames)
    for i, (log_time, items) in enumerate(frames):
        # /tf and /clock (and, at the first frame, /tf_static): no vehicle, not replayed
        assert [t for t, _, _ in items if vehicle_of(t) is None] == ["/clock", "/tf"] + ["/tf_static"] * (i == 0)
        items = [it for it in items if vehicle_of(it[0]) is not None]
        kinds = ["/".join(t.strip("/").split("/")[1:]) for t, _, _ in items]
        assert kinds == ["pose"] * 3 + ["ground_truth"] * 3 + ["lidar/points"] * 3
        assert all(cdr_header_stamp_ns(data) == log_time for _, _, data in items)
    assert cdr_header_stamp_ns(b"\x00\x00\x00") is None and cdr_header_stamp_ns(b"\x00\x00" + b"\x00" * 12) is None
    assert replay.vehicles_in(stream.topics) == ["-1", "7", "9"] and vehicle_of("/tf") is None and vehicle_of("/cav_7/pose") == "7"
    assert replay.plan_domains([], [], ["7", "9"], 5) == {"7": 5, "9": 5}
    assert replay.plan_domains(["9"], [41], ["7", "9"], 5) == {"9": 41}
    with pytest.raises(ValueError, match=r"vehicles \['3'\] not in"):
        replay.plan_domains(["3"], [], ["7", "9"], 0)
    with pytest.raises(ValueError, match="2 domains for 1 vehicles"):
        replay.plan_domains(["7"], [1, 2], ["7", "9"], 0)
    fr, dom = replay.plan(str(bag_path), ["7", "9"], [40, 41], 0)
    assert dom == {"7": 40, "9": 41} and len(list(fr.frames())) == 3
    with pytest.raises(ValueError, match="must name an MCAP file"):
        replay.plan(str(bag_path) + ".missing", [], [], 0)
    topics = replay.topics_of(stream.topics, {"7": 40})
    assert topics == {"/cav_7/pose": (VEHICLE_META, "7"), "/cav_7/ground_truth": (DETECTIONS, "7"),
                      "/cav_7/lidar/points": (POINTCLOUD2, "7")}
    subs = {"/cav_7/lidar/points": 1, "/cav_7/pose": 0, "/cav_9/lidar/points": 2}
    counts = replay.parse_counts(["", "/cav_9/lidar/points=3"])
    assert counts == {"/cav_9/lidar/points": 3}
    assert replay.barrier_short(subs, ["lidar/points"], counts, 1) == ["/cav_9/lidar/points"]
    assert replay.barrier_short(subs, ["lidar/points", "pose"], {}, 1) == ["/cav_7/pose"]
    assert list(stream.frames(1, 1)) == frames[1:2] and list(stream.frames(0, 0)) == frames
    assert replay.rate_wait(10.0, 0, 500_000_000, 2.0, 10.1) == pytest.approx(0.15)
    assert replay.rate_wait(10.0, 0, 500_000_000, 2.0, 11.0) == 0.0
    assert replay.rate_wait(10.0, 0, 500_000_000, 0.0, 10.0) == 0.0


def test_mirror_y_and_cloud_layouts():
    from types import SimpleNamespace

    from v2vlc_core.scenes.bag import MIRROR_Y, decode_cloud, mirror_y, ros_boxes

    pts = np.array([[1.0, 2.0, 3.0], [-4.0, -5.0, 6.0]])
    assert np.array_equal(mirror_y(pts), [[1.0, -2.0, 3.0], [-4.0, 5.0, 6.0]])
    assert np.array_equal(mirror_y(mirror_y(pts)), pts) and np.array_equal(pts[:, 1], [2.0, -5.0])
    pose = [3.0, 4.0, 1.0, 2.0, 30.0, -1.0]
    ros = ros_pose_from_carla(pose)
    m = pose_to_matrix(pose)
    assert [ros["position"][k] for k in "xyz"] == list(mirror_y(m[:3, 3]))
    assert np.array_equal(MIRROR_Y @ pts[0], mirror_y(pts[0]))
    # any field order / offsets / extra fields; float32 little endian
    xyzi = np.arange(12, dtype=np.float32).reshape(3, 4)
    rec = np.zeros(3, dtype=[("intensity", "<f4"), ("ring", "<u2"), ("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    rec["x"], rec["y"], rec["z"], rec["intensity"] = xyzi.T
    fields = [SimpleNamespace(name=n, offset=rec.dtype.fields[n][1], datatype=7 if n != "ring" else 4)
              for n in rec.dtype.names]
    cloud = SimpleNamespace(fields=fields, point_step=rec.itemsize, width=3, height=1, is_bigendian=False,
                            data=rec.tobytes())
    # decoded from the ROS frame into the core's CARLA convention: y mirrored back
    assert np.array_equal(decode_cloud(cloud), xyzi * np.array([1, -1, 1, 1], np.float32))
    assert np.array_equal(ros_boxes(ros_boxes([[1, 2, 3, 4, 5, 6, 0.5]])), [[1, 2, 3, 4, 5, 6, 0.5]])
    assert np.array_equal(ros_boxes([[1, 2, 3, 4, 5, 6, 0.5]]), [[1, -2, 3, 4, 5, 6, -0.5]])
    cloud.is_bigendian = True
    with pytest.raises(BagFormatError, match="little-endian"):
        decode_cloud(cloud, "here")
