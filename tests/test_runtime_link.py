"""The Zenoh V2V link between two ROS 2 domains: bit-exact delivery, 100 % packet loss,
malformed input rejected and counted (real processes, real Zenoh sessions on loopback)."""

import hashlib
import json
import math

import numpy as np
import pytest
from runtime_util import Procs, free_port, link_params, read_json, unique_domains, wait_for

from v2vlc_core.channel.packet import HEADER_SIZE

pytestmark = pytest.mark.ros
FEAT = "v2vlc_msgs/msg/FeatureMap"


def _pair(procs, tmp, topic, sender="1", rx_extra=None):
    da, db = unique_domains(2)
    port = free_port()
    procs.module("link_a", "v2vlc_ros.zenoh_link", da, params=link_params(
        sender, forward=[topic], listen=[f"tcp/127.0.0.1:{port}"], stats=tmp / "a.json"))
    rx_port = free_port()
    procs.module("link_b", "v2vlc_ros.zenoh_link", db, params=link_params(
        "0", receive=[f"{topic}={FEAT}"], connect=[f"tcp/127.0.0.1:{port}"],
        listen=[f"tcp/127.0.0.1:{rx_port}"], stats=tmp / "b.json", **(rx_extra or {})))
    return da, db, rx_port


def _probe_pub(procs, domain, topic, count, shape="[16,20,30]", seed=3, sender="1"):
    return procs.module("pub", "v2vlc_ros.feature_probe", domain, params={
        "mode": "publish", "topic": topic, "count": count, "shape": shape, "seed": seed,
        "sender_id": f"'{sender}'", "period": 0.1, "duration": 20.0})


def _echo(procs, domain, topic, count, out, duration=20.0):
    return procs.module("echo", "v2vlc_ros.feature_probe", domain, params={
        "mode": "echo", "topic": topic, "count": count, "duration": duration, "out": str(out)})


def test_feature_crosses_link_bit_exact(tmp_path):
    procs = Procs(tmp_path)
    try:
        da, db, _ = _pair(procs, tmp_path, "/cav_1/feature")
        echo = _echo(procs, db, "/cav_1/feature", 2, tmp_path / "echo.txt")
        _probe_pub(procs, da, "/cav_1/feature", 40)  # a 4 s window covers discovery under load
        assert echo.wait(timeout=25) == 0, procs.log("echo") + procs.log("link_b")
        want = hashlib.sha256(np.random.default_rng(3).standard_normal((16, 20, 30), dtype=np.float32)
                              .astype("<f4").tobytes()).hexdigest()
        lines = [json.loads(x.split(" ", 1)[1]) for x in (tmp_path / "echo.txt").read_text().splitlines()]
        assert len(lines) == 2
        for s in lines:
            assert s["sha256"] == want and s["shape"] == [16, 20, 30] and s["missing_ranges"] == []
            assert s["sender_id"] == "1"
        stats = wait_for(lambda: (st := read_json(tmp_path / "b.json")) and st["rx"].get(
            "1/cav_1/feature", {}).get("delivered", 0) >= 2 and st, 5)
        assert stats["rx"]["1/cav_1/feature"]["delivered"] >= 2 and not stats["rejected"]
    finally:
        procs.stop()


def test_packet_channel_full_loss_delivers_nothing_and_counts(tmp_path):
    procs = Procs(tmp_path)
    try:
        da, db, _ = _pair(procs, tmp_path, "/cav_1/feature",
                          rx_extra={"channel": "packet", "per": 1.0, "mtu": 1000})
        _echo(procs, db, "/cav_1/feature", 1, tmp_path / "echo.txt", duration=20.0)
        assert wait_for(lambda: (read_json(tmp_path / "b.json") or {}).get("peers", 0) >= 1, 15)
        # the Zenoh peers connect and DDS discovers asynchronously, seconds on a loaded 2-core
        # machine: a 4 s window of messages leaves enough after discovery
        pub = _probe_pub(procs, da, "/cav_1/feature", 40)
        assert pub.wait(timeout=30) == 0
        st = wait_for(lambda: (s := read_json(tmp_path / "b.json")) and s["rx"].get("1/cav_1/feature", {})
                      .get("received", 0) >= 5 and s, 8)
        assert st, read_json(tmp_path / "b.json")
        rx = st["rx"]["1/cav_1/feature"]
        assert rx["lost"] == rx["received"] >= 5
        assert rx.get("delivered", 0) == 0
        # 38.4 KB data + CDR header, 1000-byte fragments of which the core's header takes 26
        size = rx["bytes_in"] / rx["received"]
        assert size > 38_400 and size == int(size)
        assert rx["fragments_lost"] == rx["fragments"] == rx["received"] * math.ceil(size / (1000 - HEADER_SIZE))
        assert not (tmp_path / "echo.txt").exists() or (tmp_path / "echo.txt").read_text() == ""
    finally:
        procs.stop()


def test_malformed_samples_rejected_and_link_survives(tmp_path):
    import zenoh

    procs = Procs(tmp_path)
    session = None
    try:
        da, db, rx_port = _pair(procs, tmp_path, "/cav_1/feature")
        assert wait_for(lambda: read_json(tmp_path / "b.json"), 15)
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{rx_port}"]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        session = zenoh.open(conf)
        pub = session.declare_publisher("v2v/7/cav_1/feature", reliability=zenoh.Reliability.RELIABLE,
                                        congestion_control=zenoh.CongestionControl.BLOCK)
        good_att = json.dumps({"v": 1, "type": FEAT, "seq": 0, "t": 0}).encode()

        def sent_all():
            pub.put(b"\x00\x01\x00\x00garbage" * 3, attachment=good_att)    # malformed CDR
            pub.put(b"\x00\x01\x00\x00" + b"\xff" * 64, attachment=good_att)  # huge lengths
            pub.put(b"whatever")                                            # no attachment
            pub.put(b"x", attachment=b"{not json")
            pub.put(b"x", attachment=json.dumps({"v": 1, "type": "std_msgs/msg/String", "seq": 1}).encode())
            s = read_json(tmp_path / "b.json") or {}
            rej = s.get("rejected", {})
            return rej.get("malformed", 0) >= 2 and rej.get("bad_attachment", 0) >= 3 and s

        st = wait_for(sent_all, 15, step=0.5)
        assert st, read_json(tmp_path / "b.json")
        # the link is still alive and delivers a valid feature afterwards
        echo = _echo(procs, db, "/cav_1/feature", 1, tmp_path / "echo.txt")
        # a 4 s window of messages: DDS discovery of the new echo (domain B) and probe (domain A)
        # takes seconds on a loaded 2-core machine, and what is sent before it is not delivered
        _probe_pub(procs, da, "/cav_1/feature", 40)
        assert echo.wait(timeout=25) == 0, procs.log("link_b")
        assert procs.procs[1][1].poll() is None
    finally:
        if session is not None:
            session.close()
        procs.stop()
    assert "V2V_LINK_STATS" in procs.log("link_b")
