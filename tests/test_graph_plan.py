"""The plan of a scenario run (v2vlc_core.graph.plan): vehicles, domains, port, the processes and
their parameters, readiness - without starting anything."""

import json

import pytest

from v2vlc_core.graph.params import (
    CavParams,
    EgoParams,
    FoxgloveParams,
    LinkParams,
    RecorderParams,
    ReplayParams,
)
from v2vlc_core.graph.plan import (
    PlanError,
    ReadyCheck,
    choose_domains,
    choose_vehicles,
    make_plan,
)
from v2vlc_core.msg_types import FEATURE_MAP


def _sc(tmp_path, **kw):
    sc = {"name": "t", "bag": "/b.mcap", "checkpoint": "/m.pt", "codec": "raw", "channel": {"mode": "ideal"},
          "deadline_s": 0.1, "strict": False, "give_up_s": 10.0, "rate": 0.0, "frames": 0, "domains": "auto",
          "zenoh_port": 7447, "startup_timeout_s": 90.0, "vehicles": "auto", "threads": 1,
          "record": str(tmp_path / "ego.mcap"), "out_dir": str(tmp_path)}
    sc.update(kw)
    return sc


def test_vehicles_ego_first():
    assert choose_vehicles({}, ["1", "2", "3"], "2") == ["2", "1", "3"]
    assert choose_vehicles({"ego": "3", "vehicles": ["1"]}, ["1", "2", "3"], "2") == ["3", "1"]
    assert choose_vehicles({"vehicles": ["3", "1"]}, ["1", "2", "3"], "1") == ["1", "3"]
    with pytest.raises(PlanError, match=r"vehicles \['9'\] are not in the bag \(has \['1', '2'\]\)"):
        choose_vehicles({"vehicles": ["9"]}, ["1", "2"], "1")
    with pytest.raises(PlanError, match="not in the bag"):
        choose_vehicles({"ego": "9"}, ["1", "2"], "1")


def test_domains():
    auto = choose_domains({"domains": "auto"}, ["1", "2", "3"], pid=1234)
    base = 5 + (1234 * 7) % 32
    assert auto == {"1": base, "2": base + 1, "3": base + 2}
    for pid in range(200):   # FastDDS ports: stay well below 101
        d = choose_domains({}, ["a", "b", "c", "d", "e"], pid)
        assert 5 <= min(d.values()) and max(d.values()) < 40 and len(set(d.values())) == 5
    assert choose_domains({"domains": [7, 3]}, ["1", "2"], 0) == {"1": 7, "2": 3}
    with pytest.raises(PlanError, match="1 domains for 2 vehicles"):
        choose_domains({"domains": [7]}, ["1", "2"], 0)


def test_frames_and_port(tmp_path):
    assert make_plan(_sc(tmp_path), ["1"], "1", 5).n_frames == 5
    assert make_plan(_sc(tmp_path, frames=3), ["1"], "1", 5).n_frames == 3
    assert make_plan(_sc(tmp_path, frames=9), ["1"], "1", 5).n_frames == 5
    assert make_plan(_sc(tmp_path), ["1"], "1", 5).port == 7447
    port = make_plan(_sc(tmp_path, zenoh_port="auto"), ["1"], "1", 5).port
    assert isinstance(port, int) and 0 < port < 65536


def test_loop(tmp_path):
    plan = make_plan(_sc(tmp_path, frames=3, loop=4, domains=[4, 5]), ["1", "2"], "1", 5)
    assert (plan.n_frames, plan.pass_frames, plan.loop) == (12, 3, 4)
    rep = plan.replays()[0].params
    assert (rep.frames, rep.loop) == (3, 4)   # the replay plays one pass's frames, 4 times
    assert "12 frame(s) (4 x 3)" in plan.describe()
    assert plan.run_limit_s() == (10.0 + 30.0) * 12 + 60.0
    assert make_plan(_sc(tmp_path), ["1"], "1", 5).loop == 1
    with pytest.raises(PlanError, match="--loop must be >= 1"):
        make_plan(_sc(tmp_path, loop=0), ["1"], "1", 5)


def test_processes_and_parameters(tmp_path):
    ch = {"mode": "packet", "per": 0.2}
    sc = _sc(tmp_path, channel=ch, domains=[4, 5, 6], strict=True, threads=2, codec="fp16")
    plan = make_plan(sc, ["1", "2", "3"], "2", 4)
    assert (plan.ego, plan.cavs) == ("2", ["1", "3"])
    specs = plan.nodes()
    assert [s.name for s in specs] == ["v2v_link_2", "v2v_link_1", "v2v_link_3", "cav_node_1", "cav_node_3",
                                       "ego_node_2", "recorder"]
    assert [s.domain for s in specs] == [4, 5, 6, 5, 6, 4, 4]
    ego_link, cav_link = specs[0].params, specs[1].params
    assert isinstance(ego_link, LinkParams) and ego_link.listen == ("tcp/127.0.0.1:7447",) and not ego_link.connect
    assert ego_link.forward == ("/cav_2/pose=v2vlc_msgs/msg/VehicleMeta",)
    assert ego_link.receive == ("/cav_1/feature=v2vlc_msgs/msg/FeatureMap", "/cav_3/feature=v2vlc_msgs/msg/FeatureMap")
    assert ego_link.channel == {"channel": "packet", "per": 0.2}   # the channel acts on the ego's side
    assert cav_link.connect == ("tcp/127.0.0.1:7447",) and cav_link.channel == {}
    assert cav_link.forward == ("/cav_1/feature=v2vlc_msgs/msg/FeatureMap",)
    assert ego_link.diag_period == 0.25 and ego_link.stats_out == str(tmp_path / "link_2.json")
    assert ego_link.hops_out == str(tmp_path / "hops_v2v_link_2.jsonl")
    assert specs[3].params == CavParams(vehicle_id="1", ego_id="2", checkpoint="/m.pt", codec="fp16", threads=2,
                                        status_out=str(tmp_path / "cav_1.status.json"),
                                        hops_out=str(tmp_path / "hops_cav_node_1.jsonl"))
    ego = specs[5].params
    assert ego == EgoParams(vehicle_id="2", checkpoint="/m.pt", cav_ids=("1", "3"), deadline_s=0.1, strict=True,
                            give_up_s=10.0, threads=2, results_out=str(tmp_path / "ego_results.jsonl"),
                            status_out=str(tmp_path / "ego.status.json"))
    rec = specs[6].params
    assert isinstance(rec, RecorderParams) and rec.out == str(tmp_path / "ego.mcap")
    # the ego's scan, pose and ground truth with its outputs: one bag shows the scene (clouds, boxes, TF)
    assert [t.split("=")[0] for t in rec.topics] == ["/cav_2/lidar/points", "/cav_2/pose", "/cav_2/ground_truth",
                                                    "/cav_2/detections", "/cav_2/markers", "/diagnostics"]
    cmd = specs[5].command("PY")
    assert cmd[:6] == ["PY", "-m", "v2vlc_ros.ego_node", "--ros-args", "-r", "__node:=ego_node_2"]
    assert "cav_ids:=['1','3']" in cmd and "strict:=true" in cmd and "vehicle_id:='2'" in cmd


def test_replay_paced_on_the_egos_last_output(tmp_path):
    sc = _sc(tmp_path, strict=True, give_up_s=7.0, domains=[4, 5])
    plan = make_plan(sc, ["1", "2"], "1", 4)
    rep = plan.replays()[0]
    assert rep.name == "bag_replay" and rep.domain == 4 and isinstance(rep.params, ReplayParams)
    p = rep.params
    assert (p.vehicles, p.domains, p.frames, p.rate) == (("1", "2"), (4, 5), 4, 0.0)
    assert (p.pace_topic, p.pace_type, p.pace_domain) == ("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", 4)
    assert p.pace_timeout == 37.0   # strict: the give-up + one frame's compute
    # the ego node and the ego's link take the pose, the ego node the scan; the recorder all three and /tf
    assert p.barrier_counts == ("/cav_1/pose=3", "/cav_1/lidar/points=2", "/tf=1", "/cav_1/ground_truth=1")
    assert p.barrier_strict and p.linger == 0.5
    # --foxglove: the live view in the ego's domain, one more subscriber of each sensor topic
    view = make_plan({**sc, "foxglove": {"port": 9000}}, ["1", "2"], "1", 4)
    (lv,) = [s for s in view.nodes() if s.name == "live_view"]
    assert isinstance(lv.params, FoxgloveParams) and lv.domain == 4 and lv.params.port == 9000
    assert lv.params.topics == view.viewed_topics() and lv.params.tf_topics == ("/cav_2/feature=" + FEATURE_MAP,)
    assert "live_view" in view.node_status() and "live_view" not in plan.node_status()
    assert view.replays()[0].params.barrier_counts == ("/cav_1/pose=4", "/cav_1/lidar/points=3", "/tf=1",
                                                       "/cav_1/ground_truth=2")
    loose = make_plan(_sc(tmp_path, deadline_s=0.2, domains=[4, 5]), ["1", "2"], "1", 4).replays()[0].params
    assert loose.pace_timeout == pytest.approx(30.2)
    timed = make_plan(_sc(tmp_path, rate=1.0, domains=[4, 5]), ["1", "2"], "1", 4).replays()[0].params
    assert timed.rate == 1.0 and timed.pace_topic == "" and timed.pace_domain == -1


def test_ready_checks(tmp_path):
    plan = make_plan(_sc(tmp_path, domains=[4, 5, 6]), ["1", "2", "3"], "1", 4)
    checks = plan.ready_checks()
    assert [c.name for c in checks] == ["v2v_link_1", "v2v_link_2", "v2v_link_3", "cav_node_2", "cav_node_3",
                                        "ego_node", "recorder"]
    assert [c.min_peers for c in checks] == [2, 1, 1, None, None, None, None]
    assert list(plan.node_status()) == ["cav_node_2", "cav_node_3", "ego_node", "recorder"]
    link, node = checks[0], checks[-1]
    assert not link.satisfied() and not node.satisfied()      # no file yet
    link.path.write_text('{"peers": 1')                        # half written
    node.path.write_text(json.dumps({"ready": False}))
    assert not link.satisfied() and not node.satisfied()
    link.path.write_text(json.dumps({"peers": 1}))
    assert not link.satisfied()                                # the ego link waits for every CAV
    link.path.write_text(json.dumps({"peers": 2}))
    node.path.write_text(json.dumps({"ready": True}))
    assert link.satisfied() and node.satisfied()
    assert ReadyCheck("x", tmp_path / "x.json").satisfied() is False


def test_describe_and_limits(tmp_path):
    plan = make_plan(_sc(tmp_path, domains=[4, 5], give_up_s=10.0), ["1", "2"], "1", 3)
    assert plan.describe() == ("scenario t: ego 1, CAVs ['2'], domains {'1': 4, '2': 5}, channel {'mode': 'ideal'}"
                               ", 3 frame(s), zenoh port 7447")
    assert plan.run_limit_s() == (10.0 + 30.0) * 3 + 60.0


def test_vehicles_as_hosts(tmp_path):
    """On hosts: every process in its vehicle's namespace, the ego link on the ego's radio
    address, one replay per vehicle at a common start, and the link simulates only what the
    kernel does not (the packet loss and the rate are the radio's)."""
    from dataclasses import replace

    from v2vlc_core.graph.plan import Hosts

    channel = {"mode": "packet", "per": 0.1, "mtu": 1200, "bandwidth_mbps": 12.0}
    plan = make_plan(_sc(tmp_path, domains=[4, 5, 6], channel=channel), ["1", "2", "3"], "1", 4)
    hosts = Hosts({v: ("ip", "netns", "exec", f"ns{v}") for v in "123"}, {v: f"10.77.0.{v}" for v in "123"})
    on = replace(plan, hosts=hosts)
    for spec in on.nodes():
        v = spec.name.rsplit("_", 1)[-1] if spec.name != "recorder" else "1"
        assert spec.command("PY")[:4] == ["ip", "netns", "exec", f"ns{v}"], spec.name
        assert spec.command("PY")[4:6] == ["PY", "-m"]
    links = {s.name: s.params for s in on.nodes() if isinstance(s.params, LinkParams)}
    assert links["v2v_link_1"].listen == ("tcp/10.77.0.1:7447",)
    assert links["v2v_link_2"].connect == ("tcp/10.77.0.1:7447",)
    assert links["v2v_link_1"].channel == {"channel": "packet", "mtu": 1200}   # per / rate: the kernel's
    assert {s.name: s.params for s in plan.nodes()}["v2v_link_1"].channel["per"] == 0.1   # one host: the link's
    reps = on.replays()
    assert [r.name for r in reps] == ["bag_replay_1", "bag_replay_2", "bag_replay_3"]
    assert [r.params.vehicles for r in reps] == [("1",), ("2",), ("3",)]
    assert [r.params.domains for r in reps] == [(4,), (5,), (6,)]
    assert {r.params.sync_dir for r in reps} == {str(tmp_path / "replay_sync")} and {r.params.sync_count for r in reps} == {3}
    assert {r.params.rate for r in reps} == {1.0}
    # every replay writes its publish times: the ego's for the e2e latency, a CAV's to compare
    assert [r.params.timings_out for r in reps] == [str(tmp_path / "replay_timings.json"),
                                                    str(tmp_path / "replay_timings_2.json"),
                                                    str(tmp_path / "replay_timings_3.json")]
    assert reps[0].params.barrier_counts == ("/cav_1/pose=3", "/cav_1/lidar/points=2", "/tf=1", "/cav_1/ground_truth=1")
    assert reps[1].params.barrier_counts == ()
    assert all(r.params.pace_topic == "" for r in reps)   # no pacing across hosts
    assert reps[2].command("PY")[:4] == ["ip", "netns", "exec", "ns3"]


def test_messages_travel_as_datagrams_between_hosts(tmp_path):
    from dataclasses import replace

    from v2vlc_core.graph.plan import Hosts

    plan = make_plan(_sc(tmp_path, domains=[4, 5]), ["1", "2"], "1", 4)
    links = {s.name: s.params for s in plan.nodes() if isinstance(s.params, LinkParams)}
    assert links["v2v_link_1"].udp_listen == "" and links["v2v_link_2"].udp_send == ()   # one host: Zenoh
    hosts = Hosts({v: () for v in "12"}, {"1": "10.77.0.1", "2": "10.77.0.2"})
    links = {s.name: s.params for s in replace(plan, hosts=hosts).nodes() if isinstance(s.params, LinkParams)}
    assert links["v2v_link_1"].udp_listen == "10.77.0.1:7448"
    assert links["v2v_link_2"].udp_send == ("10.77.0.1:7448",)   # the features, to the ego
    # the ego's pose, to each CAV's own radio address (not over Zenoh's TCP)
    assert links["v2v_link_1"].udp_send == ("10.77.0.2:7448",)
    assert links["v2v_link_2"].udp_listen == "10.77.0.2:7448"
