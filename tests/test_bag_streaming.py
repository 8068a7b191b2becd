"""Scene bags are streamed: the replay (runtime.replay.BagStream) and the supervisor's reader
(scenes.bag.open_scene_bag / iter_scene_frames) hold one frame at a time, so their memory does not
grow with the bag's length; looped passes are re-stamped (in the CDR bytes too); a truncated bag is
one clear error; `scenes to-bag` writes atomically."""

import json
import struct
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from v2vlc_core.cli.main import main as cli_main
from v2vlc_core.errors import BagFormatError
from v2vlc_core.msg_types import POINTCLOUD2, VEHICLE_META
from v2vlc_core.runtime import replay
from v2vlc_core.scenes import bag as scene_bag
from v2vlc_core.scenes.bag import (
    GROUND_TRUTH_KINDS,
    PERIOD_NS,
    T0_NS,
    cdr_header_stamp_ns,
    iter_scene_frames,
    open_scene_bag,
    read_scene_bag,
    scene_to_bag,
)

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "tests" / "fixtures" / "twin_small" / "test" / "2021_08_16_10_21_13"
POINTS = 1 << 16   # 1 MiB of cloud per frame


def _long_bag(path: Path, n_frames: int, seed: int = 0) -> Path:
    """A one-vehicle scene bag of ``n_frames`` frames of incompressible 1 MiB clouds (+ poses)."""
    from mcap.writer import Writer
    from mcap_ros2._dynamic import serialize_dynamic

    rng = np.random.default_rng(seed)
    defs = {t: scene_bag.msg_definition(t) for t in (POINTCLOUD2, VEHICLE_META)}
    enc = {t: serialize_dynamic(t, d)[t] for t, d in defs.items()}
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        sid = {t: w.register_schema(t, "ros2msg", d.encode()) for t, d in defs.items()}
        ch_pts = w.register_channel("/cav_1/lidar/points", "cdr", sid[POINTCLOUD2])
        ch_pose = w.register_channel("/cav_1/pose", "cdr", sid[VEHICLE_META])
        for i in range(n_frames):
            t = T0_NS + i * PERIOD_NS
            pts = rng.random((POINTS, 4), dtype=np.float32)
            w.add_message(ch_pts, log_time=t, publish_time=t,
                          data=enc[POINTCLOUD2](scene_bag._cloud_msg(pts, t, "cav_1_lidar")))
            w.add_message(ch_pose, log_time=t, publish_time=t, data=enc[VEHICLE_META](
                {"header": {"stamp": scene_bag._stamp(t), "frame_id": "world"}, "vehicle_id": "1", "is_ego": True,
                 "lidar_pose": [float(i), 0.0, 1.9, 0.0, 0.0, 0.0],
                 "pose": scene_bag.ros_pose_from_carla([float(i), 0.0, 1.9, 0.0, 0.0, 0.0]),
                 "true_ego_pos": [float(i), 0.0, 0.0, 0.0, 0.0, 0.0]}))
        w.add_metadata("v2vlc_scene", {"scenario": "long", "ego_id": "1", "cav_ids": "[1]",
                                       "timestamps": json.dumps([f"{i:06d}" for i in range(n_frames)]),
                                       "t0_ns": str(T0_NS), "period_ns": str(PERIOD_NS)})
        w.finish()
    return path


def _peak(consume) -> int:
    """Peak traced allocation (bytes) while ``consume()`` runs."""
    tracemalloc.start()
    try:
        consume()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("long")
    return {n: _long_bag(tmp / f"b{n}.mcap", n) for n in (6, 24)}


def test_replay_streams_with_memory_independent_of_the_bags_length(bags):
    def play(path):
        n = 0
        for _t, items in replay.BagStream(path).frames():
            n += 1
            assert [t for t, _, _ in items] == ["/cav_1/pose", "/cav_1/lidar/points"]
        assert n == int(path.stem[1:])

    short, long_ = _peak(lambda: play(bags[6])), _peak(lambda: play(bags[24]))
    assert long_ < 1.5 * short, (short, long_)
    assert long_ < 24 * POINTS * 16 / 3   # far below the whole bag's clouds


def test_reader_streams_frames_and_ground_truth_reads_no_cloud(bags, monkeypatch):
    def read(path):
        for frame in iter_scene_frames(path):
            assert frame[1].points.shape == (POINTS, 4)

    short, long_ = _peak(lambda: read(bags[6])), _peak(lambda: read(bags[24]))
    assert long_ < 1.5 * short, (short, long_)
    desc = open_scene_bag(bags[24])
    assert desc.frames == {} and desc.timestamps[-1] == "000023" and desc.message_counts["/cav_1/pose"] == 24

    def no_cloud(*a, **k):
        raise AssertionError("a point cloud was decoded")

    monkeypatch.setattr(scene_bag, "decode_cloud", no_cloud)
    poses = [fr[1].lidar_pose[0] for fr in iter_scene_frames(bags[24], kinds=GROUND_TRUTH_KINDS)]
    assert poses == [float(i) for i in range(24)]


def test_looped_passes_are_restamped_in_the_messages_too():
    stream = replay.BagStream(_scene_bag())
    one = list(stream.frames())
    three = list(stream.frames(loop=3))
    assert len(one) == 3 and len(three) == 9
    times = [t for t, _ in three]
    assert times == [T0_NS + i * PERIOD_NS for i in range(9)]   # one period after the last, every pass
    tf_type = "tf2_msgs/msg/TFMessage"   # its stamps sit in each transform, not at the front

    def stamp_of(type_name, data):
        if type_name == tf_type:   # the first transform's header
            sec, nsec = struct.unpack_from("<iI", data, 8)
            return sec * 1_000_000_000 + nsec
        return cdr_header_stamp_ns(data)

    for t, items in three:
        assert all(stamp_of(tp, data) == t for _, tp, data in items)
    shift = three[6][0] - one[0][0]
    for (_, a), (_, b) in zip(one, three[6:]):   # the same content, only the stamps moved
        assert [(tp, len(d)) for tp, _, d in a] == [(tp, len(d)) for tp, _, d in b]
        assert all(replay.restamp(y[2], "tf", -shift) == x[2] if x[1] == tf_type else x[2][12:] == y[2][12:]
                   for x, y in zip(a, b))
    assert [t for t, _ in stream.frames(1, 1, loop=2)] == [T0_NS + PERIOD_NS, T0_NS + 2 * PERIOD_NS]


def test_restamp_of_tf_and_unknown_types():
    from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic

    tf_def = ("geometry_msgs/TransformStamped[] transforms\n" + "=" * 80 + "\nMSG: geometry_msgs/TransformStamped\n"
              "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n" + "=" * 80 +
              "\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n" + "=" * 80 +
              "\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n" + "=" * 80 +
              "\nMSG: geometry_msgs/Transform\ngeometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n"
              + "=" * 80 + "\nMSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n" + "=" * 80 +
              "\nMSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w\n")
    t = replay.TF_TYPE
    tfs = [{"header": {"stamp": {"sec": 5, "nanosec": 999_999_000 - i}, "frame_id": "w" * (i + 1)},
            "child_frame_id": "c" * (3 - i), "transform": {"translation": {"x": 1.0 * i, "y": 2.0, "z": 3.0},
                                                           "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}}
           for i in range(3)]
    data = serialize_dynamic(t, tf_def)[t]({"transforms": tfs})
    assert replay.stamp_rule(t, tf_def) == "tf"
    dec = generate_dynamic(t, tf_def)[t](replay.restamp(data, "tf", 2_000))
    assert [(x.header.stamp.sec, x.header.stamp.nanosec) for x in dec.transforms] == [
        (6, 1_000 - i) for i in range(3)]
    assert [x.transform.translation.x for x in dec.transforms] == [0.0, 1.0, 2.0]
    assert replay.stamp_rule(POINTCLOUD2, "std_msgs/Header header\nuint32 height\n") == "header"
    assert replay.stamp_rule("x/msg/Clock", "# c\nbuiltin_interfaces/Time clock\n") == "header"
    assert replay.stamp_rule("x/msg/Plain", "float64 value\n") is None
    assert replay.restamp(b"\x00\x01\x00\x00" + bytes(12), None, 5) == b"\x00\x01\x00\x00" + bytes(12)


_BAG = {}


def _scene_bag() -> Path:
    if "p" not in _BAG:
        import tempfile

        _BAG["p"] = scene_to_bag(SCENE, Path(tempfile.mkdtemp()) / "s.mcap")["path"]
    return Path(_BAG["p"])


@pytest.mark.parametrize("cut", [0.5, 0.98])
def test_a_truncated_bag_is_one_clear_error(tmp_path, cut):
    data = _scene_bag().read_bytes()
    bad = tmp_path / "cut.mcap"
    bad.write_bytes(data[: int(len(data) * cut)])
    for read in (open_scene_bag, read_scene_bag, replay.BagStream, lambda p: list(iter_scene_frames(p))):
        with pytest.raises(BagFormatError, match=r"cut.mcap: the bag is truncated \(\d+ bytes, no MCAP footer"):
            read(bad)
    with pytest.raises(BagFormatError, match="not an MCAP file"):
        (tmp_path / "x.mcap").write_bytes(b"no bag here at all")
        replay.BagStream(tmp_path / "x.mcap")


def test_supervisor_refuses_a_truncated_bag_in_one_line(tmp_path, capsys):
    from v2vlc_core.cli.up import load_scenario
    from v2vlc_core.graph.supervisor import Supervisor

    data = _scene_bag().read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    (tmp_path / "sc.yaml").write_text(json.dumps({"bag": str(tmp_path / "cut.mcap"),
                                                  "checkpoint": str(ROOT / "v2vlc_core" / "checkpoints" /
                                                                    "cpu_rt_v2vam_lcrn__lossy.pt")}))
    sc = load_scenario(tmp_path / "sc.yaml")
    sc.update(json=str(tmp_path / "r.json"), record=str(tmp_path / "e.mcap"), out_dir=str(tmp_path / "o"))
    assert Supervisor(sc).run() == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("v2vlc up: error: ") and "the bag is truncated" in err


def test_to_bag_writes_atomically(tmp_path, monkeypatch):
    from v2vlc_core.scenes import opv2v

    out = tmp_path / "scene.mcap"
    out.write_bytes(b"the previous bag")
    real = opv2v.Scenario.read
    calls = []

    def failing(self, cav, ts):
        calls.append(ts)
        if len(calls) > 4:
            raise opv2v.SceneFormatError(f"{ts}.pcd: broken")
        return real(self, cav, ts)

    monkeypatch.setattr(opv2v.Scenario, "read", failing)
    assert cli_main(["scenes", "to-bag", str(SCENE), "--out", str(out)]) == 2
    assert out.read_bytes() == b"the previous bag"   # untouched, and no partial file beside it
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.mcap"]
    monkeypatch.setattr(opv2v.Scenario, "read", real)
    assert cli_main(["scenes", "to-bag", str(SCENE), "--out", str(out)]) == 0
    assert len(open_scene_bag(out).timestamps) == 3 and sorted(p.name for p in tmp_path.iterdir()) == ["scene.mcap"]
