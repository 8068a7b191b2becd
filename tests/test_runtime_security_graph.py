"""Signed V2V in real processes: a running ego node (keyring) and a signing CAV node in one ROS
domain, an attacker beside them sending spoofed copies under the CAV's id (unsigned and signed
with another key) and replays of the CAV's captured features before each frame: every hostile
message is rejected and counted by reason, and the genuine CAV is fused in every frame."""

from pathlib import Path

import pytest
from runtime_util import ROOT, Procs, read_json, unique_domains, wait_for

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    from v2vlc_core.cli.main import main as cli
    from v2vlc_core.scenes.bag import read_scene_bag, scene_to_bag
    from v2vlc_core.security import make_keys

    tmp = tmp_path_factory.mktemp("signed")
    assert cli(["scenes", "generate", "--out", str(tmp / "scn"), "--split", "test", "--scenes", "1",
                "--frames", "4", "--cavs", "2", "--seed", "7", "--beams", "16", "--azimuth-resolution", "0.8"]) == 0
    scene = next(p for p in (tmp / "scn" / "test").iterdir() if p.is_dir())
    scene_to_bag(scene, tmp / "scene.mcap")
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
