"""Signed V2V through the scenario file and the plan (no ROS): ``keys: DIR`` reaches every CAV
node as its private key and the ego node as the keyring; a missing key folder is refused first."""

import pytest

from v2vlc_core.cli.up import load_scenario
from v2vlc_core.errors import ConfigError
from v2vlc_core.graph.params import CavParams, EgoParams, ros_args
from v2vlc_core.graph.plan import make_plan
from v2vlc_core.security import keyring_path, make_keys, private_key_path


def _files(tmp_path, extra=""):
    (tmp_path / "scene.mcap").write_bytes(b"x")
    (tmp_path / "model.pt").write_bytes(b"x")
    p = tmp_path / "sc.yaml"
    p.write_text("bag: scene.mcap\ncheckpoint: model.pt\n" + extra)
    return p


def test_keys_reach_the_nodes(tmp_path):
    make_keys(tmp_path / "keys", ["1", "2", "3"])
    sc = load_scenario(_files(tmp_path, "keys: keys\n"))
    sc.update(record=str(tmp_path / "ego.mcap"), out_dir=str(tmp_path))
    nodes = {s.name: s.params for s in make_plan(sc, ["1", "2", "3"], "1", 3, pid=1).nodes()}
    assert nodes["ego_node_1"].keyring == str(keyring_path(tmp_path / "keys"))
    for v in ("2", "3"):
        assert nodes[f"cav_node_{v}"].private_key == str(private_key_path(tmp_path / "keys", v))
        assert f"private_key:='{private_key_path(tmp_path / 'keys', v)}'" in ros_args(nodes[f"cav_node_{v}"])


def test_without_keys_nothing_is_signed(tmp_path):
    sc = load_scenario(_files(tmp_path))
    sc.update(record=str(tmp_path / "ego.mcap"), out_dir=str(tmp_path))
    nodes = {s.name: s.params for s in make_plan(sc, ["1", "2"], "1", 3, pid=1).nodes()}
    assert nodes["ego_node_1"].keyring == EgoParams.keyring == "" and nodes["cav_node_2"].private_key == ""
    assert CavParams.private_key == ""


@pytest.mark.parametrize("extra,msg", [("keys: nowhere\n", "keys: folder 'nowhere' not found"),
                                       ("keys: empty\n", "keyring.json"), ("keys: 3\n", "keys: expected str")])
def test_bad_keys_refused_before_starting(tmp_path, extra, msg):
    (tmp_path / "empty").mkdir()
    with pytest.raises(ConfigError, match=msg):
        load_scenario(_files(tmp_path, extra))
