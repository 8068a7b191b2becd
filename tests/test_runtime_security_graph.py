"""Signed V2V in real processes: a running ego node (keyring) and a signing CAV node in one ROS
domain, an attacker beside them sending spoofed copies under the CAV's id (unsigned and signed
with another key) and replays of the CAV's captured features before each frame: every hostile
message is rejected and counted by reason, and the genuine CAV is fused in every frame."""

import json
from pathlib import Path

import pytest
from runtime_util import ROOT, Procs, read_json, small_scene, unique_domains, wait_for

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    from v2vlc_core.scenes.bag import read_scene_bag
    from v2vlc_core.security import make_keys

    tmp = tmp_path_factory.mktemp("signed")
    small_scene(tmp, frames=4, cavs=2)
    b = read_scene_bag(tmp / "scene.mcap")
    ego, cav = str(b.ego_id), str([c for c in b.cav_ids if c != b.ego_id][0])
    make_keys(tmp / "keys", [ego, cav])
    make_keys(tmp / "attacker", [cav])
    return {"tmp": tmp, "bag": tmp / "scene.mcap", "ego": ego, "cav": cav, "n": len(b.timestamps),
            "ckpt": ROOT / "v2vlc_core" / "checkpoints" / "cpu_rt_v2vam_lcrn__lossy.pt"}


def test_spoofed_and_replayed_features_rejected_while_the_genuine_cav_is_fused(world, tmp_path):
    from v2vlc_core.security import keyring_path, private_key_path

    (dom,) = unique_domains(1)
    procs = Procs(tmp_path)
    ego, cav, keys = world["ego"], world["cav"], world["tmp"] / "keys"
    try:
        procs.module("ego", "v2vlc_ros.ego_node", dom, params={
            "vehicle_id": f"'{ego}'", "cav_ids": f"['{cav}']", "checkpoint": str(world["ckpt"]),
            "strict": "true", "give_up_s": 20.0, "keyring": str(keyring_path(keys)),
            "status_out": str(tmp_path / "ego.json")})
        procs.module("cav", "v2vlc_ros.cav_node", dom, params={
            "vehicle_id": f"'{cav}'", "ego_id": f"'{ego}'", "checkpoint": str(world["ckpt"]),
            "private_key": str(private_key_path(keys, cav)), "status_out": str(tmp_path / "cav.json")})
        assert wait_for(lambda: read_json(tmp_path / "ego.json") and read_json(tmp_path / "cav.json"), 60), \
            procs.log("ego") + procs.log("cav")
        peer = procs.start("peer", [str(Path(__file__).parent / "runtime_spoof_features.py"), str(world["bag"]), ego,
                                    cav, str(private_key_path(world["tmp"] / "attacker", cav)),
                                    str(tmp_path / "seen.json")], dom)
        assert peer.wait(timeout=120) == 0, procs.log("peer")
        out = read_json(tmp_path / "seen.json")
        assert sorted(int(s) for s in out["seen"]) == out["stamps"], (out, procs.log("ego"))   # every scan answered
        assert all(ids == [ego, cav] for ids in out["seen"].values()), out["seen"]   # the genuine CAV always fused
        sent = out["sent"]
        assert sent["unsigned"] >= 6 and sent["forged"] >= 6 and sent["replayed"] >= 3
        st = wait_for(lambda: (s := read_json(tmp_path / "ego.json")) and s["frames"] == world["n"] and s, 5)
        m = st["messages"]
        assert m["rejected_unsigned"] == sent["unsigned"] and m["rejected_bad_signature"] == sent["forged"]
        assert m["rejected_duplicate_seq"] == sent["replayed"], m
        assert m["accepted"] == world["n"] and st["signed"] is True and "signed" in st["security"]
        assert st["bytes_in"] == {cav: st["bytes_in"][cav]}
        assert procs.procs[0][1].poll() is None
    finally:
        procs.stop()
    assert "features signed" in procs.log("ego") and "signed" in procs.log("cav")


def _up_signed(world, name, channel, tmp_path):
    """`v2vlc up` (the supervisor) on the scene with ``keys``: every CAV signs, the ego verifies."""
    import subprocess

    from runtime_util import free_port, ros_env_or_skip

    from v2vlc_core.cli.up import load_scenario

    doms = unique_domains(2)
    yml = tmp_path / f"{name}.yaml"
    yml.write_text(json.dumps({"bag": str(world["bag"]), "checkpoint": str(world["ckpt"]), "channel": channel,
                               "strict": True, "give_up_s": 20.0, "domains": doms, "zenoh_port": free_port(),
                               "keys": str(world["tmp"] / "keys")}))
    sc = load_scenario(yml)
    sc.update(json=str(tmp_path / "result.json"), record=str(tmp_path / "ego.mcap"), out_dir=str(tmp_path),
              progress=True)
    (tmp_path / "resolved.json").write_text(json.dumps(sc))
    with open(tmp_path / "up.log", "w") as log:
        rc = subprocess.run([str(ROOT / ".venv" / "bin" / "python"), "-m", "v2vlc_core.graph.supervisor",
                             "--resolved", str(tmp_path / "resolved.json")], env=ros_env_or_skip(doms[0]),
                            stdout=log, stderr=subprocess.STDOUT, cwd=str(ROOT), timeout=240).returncode
    return rc, read_json(tmp_path / "result.json"), (tmp_path / "up.log").read_text()


def test_signed_graph_through_the_link_fuses_every_frame(world, tmp_path):
    """The link passes epoch, digests and signature through: signed ideal = the same boxes as the
    unsigned ego would give (every message accepted, nothing rejected)."""
    rc, res, log = _up_signed(world, "ideal", {"mode": "ideal"}, tmp_path)
    assert rc == 0, log
    assert res["frames_out"] == world["n"] and all(fr["missing_ids"] == [] for fr in res["frames"]), log
    st = res["nodes"]["ego_node"]
    assert st["signed"] and st["messages"]["accepted"] == world["n"] and st["messages"]["rejected_total"] == 0
    assert res["nodes"][f"cav_node_{world['cav']}"]["signed"]


def test_signed_partial_deliveries_verify_with_erasures(world, tmp_path):
    """Packet loss with partial delivery: the lost fragments' chunks are erased, the rest verifies
    (no message rejected for its signature)."""
    rc, res, log = _up_signed(world, "packet", {"mode": "packet", "per": 0.05, "mtu": 1200, "partial": "deliver",
                                                "seed": 3}, tmp_path)
    assert rc == 0, log
    st = res["nodes"]["ego_node"]
    m = st["messages"]
    assert res["frames_out"] == world["n"] and m["rejected_bad_signature"] == 0 and m["rejected_unsigned"] == 0, m
    assert m["accepted"] >= 1, m
    recs = [json.loads(line) for line in (tmp_path / "ego_results.jsonl").read_text().splitlines()]
    fused = [r["cavs"][world["cav"]] for r in recs if world["cav"] in r["fused_ids"]]
    assert any(c["missing_bytes"] > 0 for c in fused), recs   # a partial message, verified and fused
