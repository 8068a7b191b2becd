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

import pytest
from runtime_util import ROOT, free_port, read_json, ros_env_or_skip, small_scene, unique_domains, wait_for

from v2vlc_core.runtime.frames import Cdr
from v2vlc_core.scenes.bag import PERIOD_NS, T0_NS
from v2vlc_core.scenes.bag_check import (
    boxes_with_points,
    check_recorded_bag,
    read_bag,
    stamp_frame,
    tf_tree,
    to_world,
)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A 3-frame, 3-vehicle twin scene (16 beams) and its bag, the shipped default checkpoint."""
    tmp = tmp_path_factory.mktemp("view")
    scene, bag = small_scene(tmp, frames=3, cavs=3)
    return {"tmp": tmp, "scene": scene, "bag": bag,
            "ckpt": ROOT / "v2vlc_core" / "checkpoints" / "cpu_rt_v2vam_lcrn__lossy.pt"}


def test_scene_bag_frames_agree_across_vehicles_through_tf(world):
    """Every CAV's cloud, moved to world by /tf, lands in the ground-truth boxes of the others."""
    from v2vlc_core.scenes.opv2v import Scenario

    msgs = read_bag(world["bag"])
    tf = tf_tree(msgs)
    cavs = Scenario(world["scene"]).cav_ids
    for topic, _t, m in msgs:
        if (sf := stamp_frame(m)) is not None and topic != "/clock":
            assert to_world(tf, sf[1], sf[0]) is not None, (topic, sf)
    clock = [(t, m.clock.sec * 10**9 + m.clock.nanosec) for topic, t, m in msgs if topic == "/clock"]
    assert clock == [(T0_NS + i * PERIOD_NS,) * 2 for i in range(3)]
    # the fixed frames once, latched: world -> map, the identity
    (static,) = [(t, m) for topic, t, m in msgs if topic == "/tf_static"]
    (x,) = static[1].transforms
    assert static[0] == T0_NS and (x.header.frame_id, x.child_frame_id) == ("world", "map")
    assert (x.transform.translation.x, x.transform.rotation.w) == (0.0, 1.0)
    from mcap.reader import make_reader

    with open(world["bag"], "rb") as f:
        qos = {ch.topic: ch.metadata["offered_qos_profiles"] for _s, ch, _m in make_reader(f).iter_messages()}
    assert "durability: transient_local" in qos["/tf_static"] and "durability: volatile" in qos["/tf"]
    hit, total = boxes_with_points(msgs, tf, [f"/cav_{c}/ground_truth" for c in cavs],
                                   [f"/cav_{c}/lidar/points" for c in cavs])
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
            tf_children.update((x.header.frame_id, x.child_frame_id) for x in msg.transforms)
        elif topic.endswith("/lidar/points"):
            assert msg.header.frame_id == f"cav_{ego}_lidar" and msg.width > 0
    for topic in ("/tf", f"/cav_{ego}/lidar/points", f"/cav_{ego}/detections"):
        assert seen[topic] >= set(stamps), (topic, sorted(seen[topic]))
    # the ego under its vehicle frame (REP 105); the CAVs are placed too (their feature messages'
    # LiDAR poses): the cooperative scene in one view
    assert tf_children == {("world", f"cav_{ego}_base_link"), (f"cav_{ego}_base_link", f"cav_{ego}_lidar"),
                           *(("world", f"cav_{v}_lidar") for v in res["cav_ids"])}

    # the recorded bag, opened with rosbags (`v2vlc scenes check-bag`): on the scene's time base,
    # every stamped frame under world, boxes and the points of the cars they enclose agree after the
    # TF transform, publish times monotone within a frame
    rep = check_recorded_bag(out / "ego.mcap", ego)
    cli = subprocess.run([str(ROOT / ".venv" / "bin" / "v2vlc"), "scenes", "check-bag", str(out / "ego.mcap")],
                         capture_output=True, text=True, timeout=120)
    assert cli.returncode == 0 and f"ego {ego}" in cli.stdout and "ok" in cli.stdout.splitlines()[-1], cli.stdout
    bad = out / "truncated.mcap"
    bad.write_bytes((out / "ego.mcap").read_bytes()[:2000])
    cli = subprocess.run([str(ROOT / ".venv" / "bin" / "v2vlc"), "scenes", "check-bag", str(bad)],
                         capture_output=True, text=True, timeout=120)
    assert cli.returncode == 2 and "not a readable ROS 2 bag" in cli.stderr and "Traceback" not in cli.stderr
    assert {f"/cav_{ego}/lidar/points", f"/cav_{ego}/ground_truth", f"/cav_{ego}/detections",
            f"/cav_{ego}/markers", "/diagnostics", "/tf", "/tf_static"} <= set(rep["topics"])
    assert rep["frames"] == 3 and not rep["no_tf_path"] and not rep["off_stamp"] and not rep["publish_order"], rep
    assert rep["gt_matched"] > 0 and rep["gt_with_points_share"] >= 0.9 and rep["ok"], rep
    msgs = read_bag(out / "ego.mcap")
    assert {t for _, t, _ in msgs} == set(stamps)   # log time = the scene bag's stamps
    # detections and ground truth in one frame: the mirrored convention holds for both
    dets = [m for topic, _, m in msgs if topic == f"/cav_{ego}/detections"]
    assert len(dets) == 3 and all(m.header.frame_id == f"cav_{ego}_lidar" for m in dets)
    from mcap.reader import make_reader

    with open(out / "ego.mcap", "rb") as f:
        qos = {ch.topic: ch.metadata["offered_qos_profiles"] for _s, ch, _m in make_reader(f).iter_messages()}
    assert "reliability: reliable" in qos[f"/cav_{ego}/markers"]
