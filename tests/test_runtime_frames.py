"""runtime.frames (stamps and TF of CDR messages, no ROS) and viz.live (the Foxglove WebSocket
live view) with a WebSocket client that subscribes and decodes."""

import asyncio
import json
import struct

import numpy as np
import pytest
import yaml

from v2vlc_core.msg_types import (
    CLOCK,
    DIAGNOSTICS,
    FEATURE_MAP,
    MARKERS,
    POINTCLOUD2,
    TF_MESSAGE,
    VEHICLE_META,
)
from v2vlc_core.runtime.frames import Cdr, StampReader, TfFromPoses, message_stamp, starts_with_header
from v2vlc_core.scenes.bag import cdr_header_stamp_ns, qos_yaml, ros_pose_from_carla

S = 1_000_000_000


def _hdr(ns, frame="f"):
    return {"stamp": {"sec": ns // S, "nanosec": ns % S}, "frame_id": frame}


def _pose_msg(cdr, ns, vid="3", pose6=(10.0, 20.0, 1.5, 0.0, 30.0, 0.0), body6=(9.0, 20.0, 0.0, 0.0, 30.0, 0.0)):
    return cdr.encode(VEHICLE_META, {"header": _hdr(ns, "world"), "vehicle_id": vid, "lidar_pose": list(pose6),
                                     "pose": ros_pose_from_carla(pose6), "true_ego_pos": list(body6)})


def test_stamps_of_every_graph_type():
    cdr = Cdr()
    read = StampReader(cdr)
    markers = cdr.encode(MARKERS, {"markers": [{"header": _hdr(5 * S + 7)}, {"header": _hdr(5 * S + 7)}]})
    # a MarkerArray starts with its length: its first bytes are no stamp (the old recorder's bug)
    assert cdr_header_stamp_ns(markers) != 5 * S + 7 and read(MARKERS, markers) == 5 * S + 7
    assert read(MARKERS, cdr.encode(MARKERS, {"markers": []})) is None
    cloud = cdr.encode(POINTCLOUD2, {"header": _hdr(2 * S + 1), "height": 1, "width": 0})
    assert read(POINTCLOUD2, cloud) == 2 * S + 1
    assert read(DIAGNOSTICS, cdr.encode(DIAGNOSTICS, {"header": _hdr(3 * S)})) == 3 * S
    assert read(CLOCK, cdr.encode(CLOCK, {"clock": {"sec": 4, "nanosec": 2}})) == 4 * S + 2
    tf = cdr.encode(TF_MESSAGE, {"transforms": [{"header": _hdr(6 * S), "child_frame_id": "c"}]})
    assert read(TF_MESSAGE, tf) == 6 * S and message_stamp(cdr.decode(TF_MESSAGE, tf)) == 6 * S
    assert starts_with_header(cdr.definition(POINTCLOUD2)) and starts_with_header("# c\nHeader header\n")
    assert not starts_with_header(cdr.definition(MARKERS)) and not starts_with_header(cdr.definition(CLOCK))


def test_tf_from_the_poses_of_vehicle_meta_and_feature_map():
    cdr = Cdr()
    tf_of = TfFromPoses(cdr)
    pose6 = (10.0, 20.0, 1.5, 0.0, 30.0, 0.0)
    body6 = (10.0 - np.cos(np.radians(30)), 20.0 - np.sin(np.radians(30)), 0.0, 0.0, 30.0, 0.0)
    tf = cdr.decode(TF_MESSAGE, tf_of(VEHICLE_META, _pose_msg(cdr, 7 * S, "3", pose6, body6)))
    x, mount = tf.transforms
    ros = ros_pose_from_carla(body6)
    assert (x.header.frame_id, x.child_frame_id) == ("world", "cav_3_base_link")
    assert (mount.header.frame_id, mount.child_frame_id) == ("cav_3_base_link", "cav_3_lidar")
    assert x.header.stamp.sec == mount.header.stamp.sec == 7
    assert x.transform.translation.y == ros["position"]["y"] == -body6[1]
    assert [getattr(x.transform.rotation, k) for k in "xyzw"] == [ros["orientation"][k] for k in "xyzw"]
    # the LiDAR 1 m ahead (along the 30 deg heading: same yaw) and 1.5 m above the vehicle's origin
    t = mount.transform.translation
    assert np.allclose([t.x, t.y, t.z], [1.0, 0.0, 1.5], atol=1e-9)
    assert np.isclose(mount.transform.rotation.w, 1.0)
    feat = cdr.encode(FEATURE_MAP, {"header": _hdr(8 * S, "cav_1_lidar"), "sender_id": "4",
                                    "sender_pose": ros_pose_from_carla(pose6)})
    (y,) = cdr.decode(TF_MESSAGE, tf_of(FEATURE_MAP, feat)).transforms
    assert y.child_frame_id == "cav_4_lidar" and y.header.stamp.sec == 8
    assert tf_of(MARKERS, b"") is None and TfFromPoses.carries_pose(FEATURE_MAP)
    assert TfFromPoses.carries_pose(VEHICLE_META) and not TfFromPoses.carries_pose(POINTCLOUD2)


def test_qos_yaml_is_rosbag2s_format():
    (q,) = yaml.safe_load(qos_yaml([{"history": "keep_last", "depth": 5, "reliability": "best_effort",
                                     "durability": "volatile", "deadline": 1_500_000_000}]))
    assert (q["history"], q["depth"], q["reliability"], q["liveliness"]) == ("keep_last", 5, "best_effort",
                                                                             "automatic")
    assert q["deadline"] == {"sec": 1, "nsec": 500_000_000} and q["lifespan"] == {"sec": 0, "nsec": 0}
    assert qos_yaml([]) == ""


def test_live_view_serves_cdr_and_tf_to_a_websocket_client():
    pytest.importorskip("foxglove")
    websockets = pytest.importorskip("websockets")
    from v2vlc_core.viz.live import LiveView

    cdr = Cdr()
    view = LiveView({"/cav_3/pose": VEHICLE_META, "/cav_3/markers": MARKERS}, port=0, tf_types=(FEATURE_MAP,))

    async def client():
        async with websockets.connect(f"ws://127.0.0.1:{view.port}", subprotocols=["foxglove.sdk.v1"]) as ws:
            channels = {}
            while not channels:
                m = json.loads(await ws.recv())
                if m["op"] == "advertise":
                    channels = {c["id"]: c for c in m["channels"]}
            assert {c["topic"]: (c["schemaName"], c["encoding"], c["schemaEncoding"]) for c in channels.values()} \
                == {"/cav_3/pose": (VEHICLE_META, "cdr", "ros2msg"), "/cav_3/markers": (MARKERS, "cdr", "ros2msg"),
                    "/tf": (TF_MESSAGE, "cdr", "ros2msg")}
            assert not view.fully_subscribed()
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 10 + c, "channelId": c}
                                                                            for c in channels]}))
            for _ in range(100):
                if view.fully_subscribed():
                    break
                await asyncio.sleep(0.02)
            assert view.fully_subscribed()
            view.log("/cav_3/pose", VEHICLE_META, _pose_msg(cdr, 9 * S + 1))
            view.log("/cav_3/markers", MARKERS, cdr.encode(MARKERS, {"markers": [{"header": _hdr(9 * S + 1)}]}))
            got = {}
            for _ in range(3):
                b = await asyncio.wait_for(ws.recv(), 10)
                op, sub, log_time = struct.unpack_from("<BIQ", b)
                c = channels[sub - 10]
                assert op == 1 and log_time == 9 * S + 1   # the message's stamp, not the wall clock
                got[c["topic"]] = cdr.decode(c["schemaName"], b[13:])
            return got

    try:
        got = asyncio.run(client())
    finally:
        view.close()
    assert [x.child_frame_id for x in got["/tf"].transforms] == ["cav_3_base_link", "cav_3_lidar"]
    assert got["/cav_3/pose"].vehicle_id == "3" and len(got["/cav_3/markers"].markers) == 1
    assert np.isclose(got["/tf"].transforms[0].transform.translation.x, 9.0)   # the vehicle's origin


def test_scene_clock_keeps_the_replays_time_base():
    from v2vlc_core.runtime.frames import SceneClock

    clock = SceneClock()
    assert clock.log_time("/diagnostics", 1_797_000_000 * S) is None   # nothing replayed yet: held
    t0 = 1_600_000_000 * S
    assert clock.log_time("/cav_1/lidar/points", t0) == t0 and clock.now == t0
    assert clock.log_time("/cav_1/detections", t0) == t0                 # a frame's output: its stamp
    assert clock.log_time("/cav_2/feature", t0 + S // 10) == t0 + S // 10  # near the clock: its own
    assert clock.log_time("/diagnostics", 1_797_000_000 * S) == t0          # a link's wall clock: the scene's
    assert clock.log_time("/cav_1/markers", None) == t0
    assert clock.log_time("/cav_1/pose", t0 - S) == t0 - S and clock.now == t0   # the clock never goes back


def test_up_foxglove_option():
    import argparse

    from v2vlc_core.cli import up

    ap = argparse.ArgumentParser()
    up.register(ap.add_subparsers())
    base = ["up", "s.yaml", "--json", "r.json"]
    assert ap.parse_args(base).foxglove is None
    assert ap.parse_args(base + ["--foxglove"]).foxglove == 8765
    assert ap.parse_args(base + ["--foxglove", "9001"]).foxglove == 9001
