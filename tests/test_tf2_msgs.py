"""The project's own tf2_msgs (ros2_ws/src/tf2_msgs, built where the ROS wheels have none) is
upstream's TFMessage: the same type name and RIHS01 type hash; and the TF the replay publishes
(runtime.frames.ReplayTf), without ROS."""

import json

import numpy as np
import pytest
from runtime_util import ROOT

from v2vlc_core.geometry.poses import pose_to_matrix
from v2vlc_core.msg_types import TF_MESSAGE, VEHICLE_META
from v2vlc_core.runtime.frames import Cdr, ReplayTf, static_transforms
from v2vlc_core.scenes.bag import msg_definition, ros_pose_from_carla, type_hash
from v2vlc_core.scenes.bag_check import transform_matrix

OURS = ROOT / "ros2_ws" / "src" / "tf2_msgs" / "msg" / "TFMessage.msg"


def _hash_of(text: str) -> str:
    """RIHS01 of ``tf2_msgs/msg/TFMessage`` defined by ``text``, its dependencies (geometry_msgs,
    std_msgs, builtin_interfaces) from rosbags' Jazzy store - not its tf2_msgs."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    jazzy = get_typestore(Stores.ROS2_JAZZY)
    store = get_typestore(Stores.EMPTY)
    store.register({k: v for k, v in jazzy.fielddefs.items() if not k.startswith("tf2_msgs/")})
    store.register(get_types_from_msg(text, TF_MESSAGE))
    return store.hash_rihs01(TF_MESSAGE)


def test_our_tf_message_has_upstreams_type_hash():
    from rosbags.typesys import Stores, get_typestore

    upstream = get_typestore(Stores.ROS2_JAZZY).hash_rihs01(TF_MESSAGE)
    assert _hash_of(OURS.read_text()) == upstream
    # the hash sees the definition: a renamed field is another type
    assert _hash_of(OURS.read_text().replace(" transforms", " transform")) != upstream
    # the bags' schemas and hashes (scenes.bag) agree
    assert type_hash(TF_MESSAGE, {TF_MESSAGE: msg_definition(TF_MESSAGE)}) == upstream


def test_built_tf2_msgs_has_upstreams_type_hash():
    """What rosidl generated for the built package (and the type support advertises on the graph)."""
    from rosbags.typesys import Stores, get_typestore

    built = ROOT / "install" / "tf2_msgs" / "share" / "tf2_msgs" / "msg" / "TFMessage.json"
    if not built.exists():
        pytest.skip("tf2_msgs not built in install/ (make setup; or a tf2_msgs of a full ROS install is used)")
    hashes = {h["type_name"]: h["hash_string"] for h in json.loads(built.read_text())["type_hashes"]}
    assert hashes[TF_MESSAGE] == get_typestore(Stores.ROS2_JAZZY).hash_rihs01(TF_MESSAGE)


def _pose(cdr, vid, ns, pose6):
    return cdr.encode(VEHICLE_META, {"header": {"stamp": {"sec": ns // 10**9, "nanosec": ns % 10**9},
                                                "frame_id": "world"},
                                     "vehicle_id": vid, "lidar_pose": list(pose6), "pose": ros_pose_from_carla(pose6),
                                     "true_ego_pos": [*pose6[:2], 0.0, *pose6[3:]]})   # the LiDAR straight above


def test_replay_tf_groups_the_scan_poses_by_domain():
    cdr = Cdr()
    tf = ReplayTf({"1": 40, "2": 40, "3": 41}, cdr)
    ns = 5 * 10**9 + 7
    poses = {"1": (1.0, 2.0, 1.9, 0.0, 10.0, 0.0), "2": (-3.0, 4.0, 1.9, 1.0, 200.0, -2.0),
             "3": (0.5, 0.5, 1.7, 0.0, -90.0, 0.0), "9": (9.0, 9.0, 9.0, 0.0, 0.0, 0.0)}
    items = [(f"/cav_{v}/pose", VEHICLE_META, _pose(cdr, v, ns, p)) for v, p in poses.items()]
    items.append(("/cav_1/lidar/points", "sensor_msgs/msg/PointCloud2", b"\x00\x01\x00\x00"))
    out = {d: cdr.decode(TF_MESSAGE, data).transforms for d, data in tf.frame(items).items()}
    assert {d: [x.child_frame_id for x in xs] for d, xs in out.items()} == {
        40: ["cav_1_base_link", "cav_1_lidar", "cav_2_base_link", "cav_2_lidar"],
        41: ["cav_3_base_link", "cav_3_lidar"]}   # vehicle 9 is not replayed
    for xs in out.values():
        for base, mount in zip(xs[::2], xs[1::2]):
            pose6 = poses[base.child_frame_id.split("_")[1]]
            ros = ros_pose_from_carla([*pose6[:2], 0.0, *pose6[3:]])
            assert base.header.frame_id == "world" and mount.header.frame_id == base.child_frame_id
            for x in (base, mount):
                assert x.header.stamp.sec == 5 and x.header.stamp.nanosec == 7
            assert [getattr(base.transform.translation, k) for k in "xyz"] == [ros["position"][k] for k in "xyz"]
            assert [getattr(base.transform.rotation, k) for k in "xyzw"] == [ros["orientation"][k] for k in "xyzw"]
            # the chain world -> base_link -> lidar is the LiDAR's pose
            chain = transform_matrix(base.transform) @ transform_matrix(mount.transform)
            mirror = np.diag([1.0, -1.0, 1.0, 1.0])
            assert np.allclose(chain, mirror @ pose_to_matrix(pose6) @ mirror, atol=1e-9)
    assert tf.frame(items[-1:]) == {}
    (st,) = cdr.decode(TF_MESSAGE, tf.static(ns)).transforms
    assert (st.header.frame_id, st.child_frame_id, st.header.stamp.sec) == ("world", "map", 5)
    assert static_transforms(ns)[0]["transform"]["rotation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
