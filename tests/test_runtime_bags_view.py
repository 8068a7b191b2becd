"""The ROS 2 ecosystem view of a run: one frame convention with TF, bags on the scene's time base,
the live view. The scene bag and a recorded bag of the graph are opened with the independent
``rosbags`` reader; a WebSocket client subscribes to ``v2vlc up --foxglove`` and decodes."""

import asyncio
import json
import signal
import struct
import subprocess
import threading
from collections import defaultdict

import numpy as np
import pytest
from runtime_util import ROOT, free_port, read_json, ros_env_or_skip, unique_domains, wait_for

from v2vlc_core.geometry.boxes import points_in_boxes
from v2vlc_core.geometry.iou import rotated_iou_bev
from v2vlc_core.runtime.frames import Cdr
from v2vlc_core.scenes.bag import PERIOD_NS, T0_NS


def _matrix(tf) -> np.ndarray:
    """geometry_msgs/Transform (attributes) -> 4x4."""
    q, t = tf.rotation, tf.translation
    x, y, z, w = q.x, q.y, q.z, q.w
    m = np.eye(4)
    m[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    m[:3, 3] = [t.x, t.y, t.z]
    return m


def _to_world(tf: dict, frame: str, stamp: int) -> np.ndarray:
    """The transform world <- ``frame`` at ``stamp`` by walking the TF tree ``tf[(stamp, child)] =
    (parent, 4x4)`` up to ``world``; AssertionError when there is no path."""
    m, seen = np.eye(4), set()
    while frame != "world":
        assert (stamp, frame) in tf and frame not in seen, f"no TF path from {frame} to world at {stamp}"
        seen.add(frame)
        parent, t = tf[(stamp, frame)]
        m, frame = t @ m, parent
    return m


def _boxes(msg) -> np.ndarray:
    return np.array([[d.center.x, d.center.y, d.center.z, d.size.x, d.size.y, d.size.z, d.yaw]
                     for d in msg.detections], dtype=np.float64).reshape(-1, 7)


def _boxes_to_world(boxes, m) -> np.ndarray:
    out = boxes.copy()
    out[:, :3] = boxes[:, :3] @ m[:3, :3].T + m[:3, 3]
    out[:, 6] = boxes[:, 6] + np.arctan2(m[1, 0], m[0, 0])
    return out


def _read(path):
    """Every message of a bag through rosbags: [(topic, log_time, message)]."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for p in sorted((ROOT / "msgs" / "msg").glob("*.msg")):
        types.update(get_types_from_msg(p.read_text(), f"v2vlc_msgs/msg/{p.stem}"))
    store.register(types)
    with AnyReader([path], default_typestore=store) as reader:
        return [(c.topic, t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages()]


def _tf_tree(msgs) -> dict:
    tf = {}
    for topic, _t, m in msgs:
        if topic == "/tf":
            for x in m.transforms:
                stamp = x.header.stamp.sec * 10**9 + x.header.stamp.nanosec
                tf[(stamp, x.child_frame_id)] = (x.header.frame_id, _matrix(x.transform))
    return tf


def _stamp_frame(m):
    """(stamp ns, frame id) of a stamped message (a MarkerArray: its first marker); None: unstamped."""
    h = getattr(m, "header", None)
    if h is None and getattr(m, "markers", None):
        h = m.markers[0].header
    return None if h is None else (h.stamp.sec * 10**9 + h.stamp.nanosec, h.frame_id)


def _share_with_points(msgs, tf, gt_topics, cloud_topic_of, matched_to=None) -> tuple[int, int]:
    """(GT boxes with >= 1 LiDAR point after the TF transform to world, GT boxes counted); with
    ``matched_to`` (a detections topic) only the GT boxes a detection overlaps (BEV IoU > 0.1)."""
    by = defaultdict(dict)
    for topic, t, m in msgs:
        by[t][topic] = m
    hit = total = 0
    for t, got in by.items():
        clouds = []
        for topic, m in got.items():
            if topic in cloud_topic_of.values():   # the ROS frame's points as they are in the bag
                pts = np.frombuffer(m.data.tobytes(), "<f4").reshape(-1, 4)
                w = _to_world(tf, m.header.frame_id, t)
                clouds.append(pts[:, :3] @ w[:3, :3].T + w[:3, 3])
        world_pts = np.concatenate(clouds) if clouds else np.zeros((0, 3))
        for gt_topic in gt_topics:
            if gt_topic not in got:
                continue
            gt = _boxes(got[gt_topic])
            if matched_to is not None:
                det = _boxes(got[matched_to]) if matched_to in got else np.zeros((0, 7))
                gt = gt[(rotated_iou_bev(gt, det) > 0.1).any(1)] if len(det) else gt[:0]
            w = _to_world(tf, got[gt_topic].header.frame_id, t)
            inside = points_in_boxes(world_pts, _boxes_to_world(gt, w))
            hit += int(inside.any(0).sum())
            total += len(gt)
    return hit, total


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A 3-frame, 3-vehicle twin scene (16 beams) and its bag, the shipped default checkpoint."""
    from v2vlc_core.cli.main import main as cli
    from v2vlc_core.scenes.bag import scene_to_bag

    tmp = tmp_path_factory.mktemp("view")
    assert cli(["scenes", "generate", "--out", str(tmp / "scn"), "--split", "test", "--scenes", "1",
                "--frames", "3", "--cavs", "3", "--seed", "7", "--beams", "16",
                "--azimuth-resolution", "0.8"]) == 0
    scene = next(p for p in (tmp / "scn" / "test").iterdir() if p.is_dir())
    scene_to_bag(scene, tmp / "scene.mcap")
    return {"tmp": tmp, "scene": scene, "bag": tmp / "scene.mcap",
            "ckpt": ROOT / "v2vlc_core" / "checkpoints" / "cpu_rt_v2vam_lcrn__lossy.pt"}


def test_scene_bag_frames_agree_across_vehicles_through_tf(world):
    """Every CAV's cloud, moved to world by /tf, lands in the ground-truth boxes of the others."""
    from v2vlc_core.scenes.opv2v import Scenario

    msgs = _read(world["bag"])
    tf = _tf_tree(msgs)
    cavs = Scenario(world["scene"]).cav_ids
    for topic, _t, m in msgs:
        if (sf := _stamp_frame(m)) is not None and topic != "/clock":
            _to_world(tf, sf[1], sf[0])
    clock = [(t, m.clock.sec * 10**9 + m.clock.nanosec) for topic, t, m in msgs if topic == "/clock"]
    assert clock == [(T0_NS + i * PERIOD_NS,) * 2 for i in range(3)]
    hit, total = _share_with_points(msgs, tf, [f"/cav_{c}/ground_truth" for c in cavs],
                                    {c: f"/cav_{c}/lidar/points" for c in cavs})
    assert total > 10 and hit >= 0.9 * total, (hit, total)


def _client(port: int, stop: threading.Event, got: list, subscribed: threading.Event) -> None:
    """A Foxglove WebSocket client: subscribes to every advertised channel, keeps what arrives."""
    import websockets

    async def run():
        async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"],
                                      max_size=None) as ws:
            channels = {}
            while not channels:
                m = json.loads(await ws.recv())
                if m["op"] == "advertise":
                    channels = {c["id"]: c for c in m["channels"]}
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": cid, "channelId": cid} for cid in channels]}))
            subscribed.set()
            while not stop.is_set():
                try:
                    b = await asyncio.wait_for(ws.recv(), 0.2)
                except TimeoutError:
                    continue
                except websockets.ConnectionClosed:   # the run ended: the server stopped
                    return
                if isinstance(b, bytes) and b[0] == 1:
                    _op, sub, log_time = struct.unpack_from("<BIQ", b)
                    c = channels[sub]
                    got.append((c["topic"], c["schemaName"], log_time, b[13:]))

    asyncio.run(run())


@pytest.mark.ros
def test_recorded_bag_and_live_view_of_the_graph(world):
    tmp, doms, port = world["tmp"], unique_domains(3), free_port()
    out = tmp / "run"
    out.mkdir(exist_ok=True)
    from v2vlc_core.cli.up import load_scenario

    yml = tmp / "view.yaml"
    yml.write_text(json.dumps({"scene": str(world["scene"]), "checkpoint": str(world["ckpt"]),
                               "channel": {"mode": "ideal"}, "strict": True, "give_up_s": 20.0,
                               "domains": doms, "zenoh_port": free_port()}))
    sc = load_scenario(yml)
    sc.update(json=str(out / "result.json"), record=str(out / "ego.mcap"), out_dir=str(out), progress=True,
              foxglove={"port": port, "wait_subscribed": True})
    (out / "resolved.json").write_text(json.dumps(sc))
    env = ros_env_or_skip(doms[0])
    stop, subscribed, got = threading.Event(), threading.Event(), []
    with open(out / "up.log", "w") as log:
        p = subprocess.Popen([str(ROOT / ".venv" / "bin" / "python"), "-m", "v2vlc_core.graph.supervisor",
                              "--resolved", str(out / "resolved.json")], env=env, stdout=log,
                             stderr=subprocess.STDOUT, cwd=str(ROOT))
        client = None
        try:
            assert wait_for(lambda: (read_json(out / "live_view.status.json") or {}).get("port") == port, 90)
            client = threading.Thread(target=_client, args=(port, stop, got, subscribed), daemon=True)
            client.start()
            assert subscribed.wait(30)
            rc = p.wait(timeout=180)
        finally:
            stop.set()
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                p.wait(timeout=20)
            if client is not None:
                client.join(10)
    text = (out / "up.log").read_text()
    assert rc == 0, text
    res = read_json(out / "result.json")
    ego = str(res["ego_id"])
    stamps = [T0_NS + i * PERIOD_NS for i in range(3)]

    # the live view: TF, the ego's cloud and detections for every frame, decodable CDR
    cdr = Cdr()
    seen, tf_children = defaultdict(set), set()
    for topic, type_name, log_time, data in got:
        msg = cdr.decode(type_name, data)
        seen[topic].add(log_time)
        if topic == "/tf":
            assert {x.child_frame_id for x in msg.transforms} <= {f"cav_{v}_lidar" for v in [ego, *res["cav_ids"]]}
            tf_children.update(x.child_frame_id for x in msg.transforms)
        elif topic.endswith("/lidar/points"):
            assert msg.header.frame_id == f"cav_{ego}_lidar" and msg.width > 0
    for topic in ("/tf", f"/cav_{ego}/lidar/points", f"/cav_{ego}/detections"):
        assert seen[topic] >= set(stamps), (topic, sorted(seen[topic]))
    # the CAVs are placed too (their feature messages' poses): the cooperative scene in one view
    assert tf_children == {f"cav_{v}_lidar" for v in [ego, *res["cav_ids"]]}

    # the recorded bag, opened with rosbags: on the scene's time base, every frame under world
    msgs = _read(out / "ego.mcap")
    tf = _tf_tree(msgs)
    topics = {t for t, _, _ in msgs}
    assert {f"/cav_{ego}/lidar/points", f"/cav_{ego}/ground_truth", f"/cav_{ego}/detections",
            f"/cav_{ego}/markers", "/diagnostics", "/tf"} <= topics
    for topic, t, m in msgs:
        assert t in stamps, (topic, t)   # log time = the scene bag's stamps
        if (sf := _stamp_frame(m)) is not None:
            # at its stamp; only the links' diagnostics carry wall-clock stamps (logged at the scene's time)
            assert sf[0] == t or (topic == "/diagnostics" and m.status[0].name.startswith("v2v_link")), (topic, sf)
            if sf[1]:   # DiagnosticArray has no frame
                _to_world(tf, sf[1], sf[0])
    # boxes and the points of the cars they enclose agree after the TF transform
    hit, total = _share_with_points(msgs, tf, [f"/cav_{ego}/ground_truth"],
                                    {ego: f"/cav_{ego}/lidar/points"}, matched_to=f"/cav_{ego}/detections")
    assert total > 0 and hit >= 0.9 * total, (hit, total)
    # detections and ground truth in one frame: the mirrored convention holds for both
    dets = [m for topic, _, m in msgs if topic == f"/cav_{ego}/detections"]
    assert len(dets) == 3 and all(m.header.frame_id == f"cav_{ego}_lidar" for m in dets)

    # publish times: the stamp, monotone within a frame, in file order
    from mcap.reader import make_reader

    last = {}
    with open(out / "ego.mcap", "rb") as f:
        for _s, ch, m in make_reader(f).iter_messages(log_time_order=False):
            assert m.publish_time == m.log_time and m.publish_time >= last.get(m.log_time, 0)
            last[m.log_time] = m.publish_time
            if ch.topic == f"/cav_{ego}/markers":
                assert "reliability: reliable" in ch.metadata["offered_qos_profiles"]
