"""The whole scenario graph in real processes (one ROS domain per vehicle, Zenoh between them):
ideal channel == offline `v2vlc eval`, total packet loss == the ego alone, a killed CAV does not
stop the ego, malformed features are rejected and counted by a running ego node."""

import json
import os
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch
from runtime_util import (
    NETNS_SKIP,
    ROOT,
    Procs,
    free_port,
    netns_ready,
    process_alive,
    read_json,
    ros_env_or_skip,
    small_scene,
    unique_domains,
    wait_for,
)

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A 3-frame, 3-vehicle twin scene (16 beams), its bag, and the shipped default checkpoint."""
    from v2vlc_core.checkpoint import load_model

    tmp = tmp_path_factory.mktemp("graph")
    scene, bag = small_scene(tmp, frames=3, cavs=3)
    # the runtime's shipped default (trained V2VAM + LCRN, CPU real-time scale): real detections,
    # so decode + NMS are exercised
    ckpt = ROOT / "v2vlc_core" / "checkpoints" / "cpu_rt_v2vam_lcrn__lossy.pt"
    model, cfg, _ = load_model(ckpt)
    return {"tmp": tmp, "scene": scene, "split": tmp / "scn" / "test", "ckpt": ckpt,
            "bag": bag, "model": model, "cfg": cfg}


def _up(world, name, channel, strict=True, deadline=0.1, frames=None, kill=None, timeout=120, loop=1, **extra):
    """Run the supervisor on the scene (its own unique domains/port); returns the result JSON."""
    from v2vlc_core.cli.up import load_scenario

    tmp = world["tmp"]
    doms = unique_domains(3)
    yml = tmp / f"{name}.yaml"
    yml.write_text(json.dumps({"scene": str(world["scene"]), "checkpoint": str(world["ckpt"]),
                               "channel": channel, "strict": strict, "deadline_s": deadline,
                               "give_up_s": 20.0, "domains": doms, "zenoh_port": free_port(), **extra}))
    sc = load_scenario(yml, frames=frames)
    out = tmp / name
    out.mkdir(exist_ok=True)
    sc.update(json=str(out / "result.json"), record=str(out / "ego.mcap"), out_dir=str(out), progress=True,
              loop=loop)
    (out / "resolved.json").write_text(json.dumps(sc))
    env = ros_env_or_skip(doms[0])
    log = open(out / "up.log", "w")
    p = subprocess.Popen([str(ROOT / ".venv" / "bin" / "python"),
                          "-m", "v2vlc_core.graph.supervisor", "--resolved", str(out / "resolved.json")],
                         env=env, stdout=log, stderr=subprocess.STDOUT, cwd=str(ROOT))
    try:
        if kill is not None:
            kill(out)
        rc = p.wait(timeout=timeout)
    finally:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
            p.wait(timeout=20)
    text = (out / "up.log").read_text()
    return rc, read_json(out / "result.json"), text, out


def _canon(boxes, scores):
    """Boxes/scores in a canonical row order: tied scores may come out of NMS in either order."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    # distinct boxes sit on the anchor grid (>= 1 m apart or another anchor yaw): sort by place
    idx = np.lexsort((np.round(b[:, 6], 1), np.round(b[:, 1], 1), np.round(b[:, 0], 1)))
    return b[idx], s[idx]


def _offline(world):
    from v2vlc_core.eval.evaluate import evaluate_checkpoint, frames_to_json
    from v2vlc_core.graph.params import CavParams

    # the same codec as the graph's CAV nodes (encoded and decoded between the vehicles)
    res, frames = evaluate_checkpoint(world["ckpt"], world["split"], progress=False, codec=CavParams.codec)
    return res, {f["timestamp"]: f for f in frames_to_json(frames)}, frames


def _assert_equals_offline(world, res):
    """Every frame's boxes, scores and ground truth and the AP are the offline eval's."""
    off_res, off, _ = _offline(world)
    assert res["frames_out"] == 3 and len(res["frames"]) == 3
    for fr in res["frames"]:
        o = off[fr["timestamp"]]
        assert fr["cav_ids"] == o["cav_ids"] and fr["missing_ids"] == []
        a, sa = _canon(fr["pred_boxes_full"], fr["pred_scores_full"])
        b, sb = _canon(o["pred_boxes"], o["pred_scores"])
        assert a.shape == b.shape and len(a) > 0
        np.testing.assert_allclose(a, b, atol=1e-4)
        np.testing.assert_allclose(sa, sb, atol=1e-4)
        np.testing.assert_allclose(np.asarray(fr["gt_boxes"]).reshape(-1, 7),
                                   np.asarray(o["gt_boxes"]).reshape(-1, 7), atol=1e-5)
    for k in ("ap_30", "ap_50", "ap_70"):
        assert res["ap"][k] == pytest.approx(off_res[k], abs=1e-9)


def test_ideal_strict_graph_equals_offline_eval(world):
    rc, res, log, out = _up(world, "ideal", {"mode": "ideal"}, offline_control=True)
    assert rc == 0, log
    _assert_equals_offline(world, res)
    # the summary's own offline control of the same frames agrees: no difference at all
    off = res["offline_control"]
    assert off["frames"] == 3 and off["codec"] == "fp16" and "the same 3 frames offline" in log
    for k in ("ap_30", "ap_50", "ap_70"):
        assert off["ap"][k] == pytest.approx(res["ap"][k], abs=1e-9)
        assert off["graph_minus_offline"][k]["lo"] == off["graph_minus_offline"][k]["hi"] == pytest.approx(0.0, abs=1e-9)
    # the cooperation control through the graph: the ego node's ego-only output is the offline one
    from v2vlc_core.eval.evaluate import evaluate_checkpoint

    alone, _ = evaluate_checkpoint(world["ckpt"], world["split"], ego_only=True, progress=False)
    for k in ("ap_30", "ap_50", "ap_70"):
        assert res["ap_ego_only"][k] == pytest.approx(alone[k], abs=1e-6)
        g = res["cooperation_gain"][k]
        assert g["value"] == pytest.approx(res["ap"][k] - alone[k], abs=1e-6) and g["lo"] <= g["value"] <= g["hi"]
    assert "cooperation gain AP@0.5" in log
    # where the time went: every hop of a CAV feature's path and of the ego's own, measured
    from v2vlc_core.runtime.hops import CAV_SEGMENTS, EGO_SEGMENTS

    assert list(res["hops_ms"]["cav"]) == [n for n, _, _ in CAV_SEGMENTS]
    assert list(res["hops_ms"]["ego"]) == [n for n, _, _ in EGO_SEGMENTS]
    assert all(v["n"] == 6 for v in res["hops_ms"]["cav"].values())   # 3 frames x 2 CAVs
    assert res["hops_ms"]["cav"]["encode"]["p50"] > 0 and "where the time goes (p50 ms)" in log
    # the run's Fast DDS profile: the CAVs' feature readers free each sample once taken
    profile = (out / "fastdds_profiles.xml").read_text()
    assert all(f'profile_name="/cav_{c}/feature"' in profile for c in res["cav_ids"])
    # the recorder wrote a readable ros2 MCAP with every detection message
    from mcap.reader import make_reader

    with open(res["record"], "rb") as f:
        r = make_reader(f)
        assert r.get_header().profile == "ros2"
        n = sum(1 for _s, ch, _m in r.iter_messages() if ch.topic.endswith("/detections"))
    assert n == 3
    assert all(c == 0 for k, c in res["exit_codes"].items() if k != "bag_replay")


def test_total_packet_loss_gives_ego_only_output_every_frame(world):
    from v2vlc_core.data.batch import make_batch
    from v2vlc_core.scenes.cooperative import build_cooperative_frame
    from v2vlc_core.scenes.opv2v import Scenario

    rc, res, log, out = _up(world, "loss", {"mode": "packet", "per": 1.0, "mtu": 1000}, strict=False,
                            deadline=0.3)
    assert rc == 0, log
    assert res["frames_out"] == 3
    model, cfg = world["model"], world["cfg"]
    sc = Scenario(world["scene"])
    for fr in res["frames"]:
        assert fr["fused_ids"] == [str(fr["ego_id"])] and len(fr["missing_ids"]) == 2
        cf = build_cooperative_frame(sc, fr["timestamp"], max_cav=cfg.data.max_cav, comm_range=cfg.data.comm_range)
        with torch.no_grad():
            boxes, scores = model.decode(model(make_batch([cf.points_ego[:1]], [cf.gt_boxes], cfg, train=False)))[0]
        np.testing.assert_allclose(_canon(fr["pred_boxes_full"], fr["pred_scores_full"])[0],
                                   _canon(boxes, scores)[0], atol=1e-4)
    links = res["links"][str(res["ego_id"])]["rx"]
    assert all(v.get("delivered", 0) == 0 and v["lost"] == v["received"] >= 3 for v in links.values())


def test_killed_cav_does_not_stop_the_ego(world):
    def kill(out):
        # after the first result, SIGKILL one CAV node (found by the supervisor's pid file)
        assert wait_for(lambda: (out / "ego_results.jsonl").exists()
                        and (out / "ego_results.jsonl").read_text().strip(), 90, 0.05)
        pids = read_json(out / "pids.json")
        os.kill(pids[next(k for k in pids if k.startswith("cav_node_"))], signal.SIGKILL)

    rc, res, log, out = _up(world, "kill", {"mode": "ideal"}, strict=False, deadline=0.3, kill=kill)
    assert rc == 3, log   # the run went on, and its exit status says a process died (issue 14)
    assert res["frames_out"] == 3
    assert any(fr["missing_ids"] for fr in res["frames"][1:]), res["frames"]
    (ex,) = res["process_exits"]
    assert ex["process"].startswith("cav_node_") and ex["code"] == -9 and ex["action"] == "restart"
    assert f"process {ex['process']} exited (exit code -9)" in log


def test_malformed_features_rejected_and_counted_by_running_ego(world, tmp_path):
    (dom,) = unique_domains(1)
    procs = Procs(tmp_path)
    bag = world["bag"]
    from v2vlc_core.scenes.bag import read_scene_bag

    b = read_scene_bag(bag)
    ego, cav = str(b.ego_id), str([c for c in b.cav_ids if c != b.ego_id][0])
    try:
        procs.module("ego", "v2vlc_ros.ego_node", dom, params={
            "vehicle_id": f"'{ego}'", "cav_ids": f"['{cav}']", "checkpoint": str(world["ckpt"]),
            "deadline_s": 0.2, "status_out": str(tmp_path / "ego.json")})
        assert wait_for(lambda: read_json(tmp_path / "ego.json"), 40), procs.log("ego")
        shape = ",".join(str(v) for v in world["cfg"].feature_shape)
        peer = procs.start("peer", [str(Path(__file__).parent / "runtime_bad_features.py"), str(bag), ego, cav,
                                    shape, str(tmp_path / "seen.json")], dom)
        assert peer.wait(timeout=60) == 0, procs.log("peer")
        seen = read_json(tmp_path / "seen.json")
        assert seen["seen"] == seen["stamps"], (seen, procs.log("ego"))  # a result for every scan
        st = wait_for(lambda: (s := read_json(tmp_path / "ego.json")) and s["messages"]["rejected_total"] >= 8
                      and s, 5)
        assert st, read_json(tmp_path / "ego.json")
        m = st["messages"]
        for reason in ("wrong_shape", "wrong_dtype", "wrong_size", "nan_or_inf", "unknown_sender",
                       "stale_stamp", "wrong_ego", "bad_codec"):
            assert m[f"rejected_{reason}"] == 1, (reason, m)
        assert m["accepted"] == 0
        assert procs.procs[0][1].poll() is None   # still running
    finally:
        procs.stop()
    assert "EGO_NODE_STATS" in procs.log("ego")



@pytest.mark.skipif(not netns_ready(), reason=NETNS_SKIP)
def test_vehicles_as_hosts_without_loss_equal_offline_eval(world):
    """Each vehicle in its own network namespace (the V2V link over the emulated radio, one replay
    per vehicle in step): with no loss the boxes are exactly the offline ones, and nothing is left."""
    from v2vlc_core.radio.medium import namespaces

    before = set(namespaces())
    rc, res, log, out = _up(world, "netns", {"mode": "ideal"}, netns=True, rate=0.5)
    assert rc == 0, log
    assert "vehicles as hosts: {" in log and "network namespaces removed" in log
    _assert_equals_offline(world, res)
    pids = read_json(out / "pids.json")
    assert len([n for n in pids if n.startswith("bag_replay_")]) == 3, pids   # each vehicle replays its own
    assert set(namespaces()) <= before                                         # every namespace removed
    assert not [n for n, pid in pids.items() if process_alive(pid)]



@pytest.mark.skipif(not netns_ready(), reason=NETNS_SKIP)
def test_vehicles_as_hosts_over_a_lossy_radio(world):
    """12 Mbit/s and 10 % datagram loss applied by the kernel: the features cross as best-effort
    datagrams, arrive with lost fragments (missing ranges marked, not retransmitted), are still
    fused, and every scan is answered. The radio scenario's codec, sparse+int8: a lost fragment
    costs the blocks it touches, the rest is decoded and fused."""
    rc, res, log, out = _up(world, "netns_loss", {"mode": "packet", "per": 0.1, "bandwidth_mbps": 12.0},
                            netns=True, rate=0.5, strict=False, deadline=0.4, offline_control=True,
                            codec="sparse+int8")
    assert rc == 0, log
    assert "RadioLink(rate_mbit=12.0, loss=0.1" in log
    assert res["frames_out"] == 3
    ego_link = res["links"][res["ego_id"]]
    rx = [d for name, d in ego_link["rx"].items() if name.endswith("/feature")]
    assert len(rx) == 2 and ego_link["udp"]["datagrams_in"] > 0
    # only the envelope fragments (header, trailer) are sent twice: a few datagrams per message
    sent = sum(d["fragments"] for d in rx)
    assert sent < ego_link["udp"]["datagrams_in"] + sum(d["fragments_lost"] for d in rx) < 1.1 * sent
    assert sum(d.get("fragments_lost", 0) for d in rx) > 0 and sum(d.get("partial", 0) for d in rx) > 0
    assert any(len(fr["fused_ids"]) > 1 for fr in res["frames"])   # partial features are fused
    # the ego's pose crossed the radio as datagrams too (not Zenoh's TCP), each sent twice
    for cav in res["cav_ids"]:
        link = res["links"][cav]
        assert link["udp"]["datagrams_in"] > 0
        assert sum(d["delivered"] for name, d in link["rx"].items() if name.endswith("/pose")) >= 2
    assert "air" in res["hops_ms"]["cav"]
    # next to the same frames offline through the packet channel at the radio's loss (not its rate)
    off = res["offline_control"]
    assert off["frames"] == 3 and off["channel"] == {"mode": "packet", "per": 0.1} and off["codec"] == "sparse+int8"
    assert off["graph_minus_offline"]["ap_50"]["lo"] <= off["graph_minus_offline"]["ap_50"]["value"]


@pytest.mark.skipif(not netns_ready(), reason=NETNS_SKIP)
def test_a_partitioned_vehicle_is_answered_without_and_fused_again_when_it_is_back(world):
    """A fault across namespaces: one CAV's radio cut off the medium for 2 s mid-run (its bridge
    port down, both ways) and joined again. No process exits, every scan is answered (without that
    CAV meanwhile), and its features are fused again after it is back."""
    import ast
    import re
    import time

    from v2vlc_core.radio.medium import RadioMedium, namespaces

    state = {}

    def partition(out):
        log, results = out / "up.log", out / "ego_results.jsonl"
        assert wait_for(lambda: results.is_file() and len(results.read_text().splitlines()) >= 8, 120, 0.05)
        m = re.search(r"vehicles as hosts: (\{.*?\})", log.read_text())
        vehicles = list(ast.literal_eval(m.group(1)))   # in the order of their radio addresses
        (air,) = [n for n in namespaces() if n.endswith("-air")]   # v2vlc-<supervisor pid>-air
        medium = RadioMedium(vehicles, run_id=air.split("-")[1])
        state["cav"] = cav = vehicles[1]
        state["cut_at"] = len(results.read_text().splitlines())
        medium.partition(cav)
        time.sleep(2.0)
        medium.partition(cav, cut=False)
        state["back_at"] = len(results.read_text().splitlines())

    rc, res, log, out = _up(world, "netns_partition", {"mode": "ideal"}, netns=True, rate=0.5, strict=False,
                            deadline=0.3, kill=partition, timeout=240, loop=15)
    assert rc == 0, log   # nothing exited
    assert res["frames_out"] == res["frames_expected"] == 45 and res["process_exits"] == []
    cav = state["cav"]
    fused = [cav in fr["fused_ids"] for fr in res["frames"]]
    print(state, "".join("F" if f else "." for f in fused))
    assert state["back_at"] - state["cut_at"] >= 6   # 2 s at 5 Hz: frames to look at
    # fused before the cut; on a loaded machine a frame may go out on its deadline before the
    # feature came (seen once in CI beside a training), never for another reason
    before = res["frames"][:state["cut_at"] - 1]
    assert all(fr["reason"] == "deadline" for fr, f in zip(before, fused) if not f)
    assert sum(fused[:len(before)]) > len(before) / 2
    assert not any(fused[state["cut_at"] + 1:state["back_at"] - 1])   # answered without it meanwhile
    assert any(fused[state["back_at"] + 2:])                  # and fused again once it is back
