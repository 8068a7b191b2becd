"""`v2vlc up` front end and supervisor life cycle: bad scenario files are refused with a clear
error before anything starts; after a normal run and after SIGINT mid-run no process the
supervisor started (pids.json) is left."""

import json
import os
import signal
import subprocess
import time

import pytest
from runtime_util import ROOT, free_port, read_json, ros_env_or_skip, small_scene, unique_domains, wait_for

from v2vlc_core.cli.up import load_scenario
from v2vlc_core.errors import ConfigError


@pytest.fixture()
def files(tmp_path):
    bag = tmp_path / "scene.mcap"
    bag.write_bytes(b"not read by the front end")
    ckpt = tmp_path / "model.pt"
    ckpt.write_bytes(b"x")
    return tmp_path, bag, ckpt


def _write(tmp, text: str):
    p = tmp / "sc.yaml"
    p.write_text(text)
    return p


BAD = [
    ("typo_key", "bag: scene.mcap\ncheckpoint: model.pt\ndeadline: 0.1\n", "unknown key(s) ['deadline']"),
    ("no_source", "checkpoint: model.pt\n", "exactly one of 'bag'"),
    ("both_sources", "bag: scene.mcap\nscene: .\ncheckpoint: model.pt\n", "exactly one of 'bag'"),
    ("missing_bag", "bag: nope.mcap\ncheckpoint: model.pt\n", "bag: file 'nope.mcap' not found"),
    ("missing_scene", "scene: no_such_dir\ncheckpoint: model.pt\n", "scene: folder 'no_such_dir' not found"),
    ("missing_ckpt", "bag: scene.mcap\n", "'checkpoint' is required"),
    ("bad_mode", "bag: scene.mcap\ncheckpoint: model.pt\nchannel: {mode: lossless}\n", "channel.mode must be"),
    ("bad_channel_key", "bag: scene.mcap\ncheckpoint: model.pt\nchannel: {mode: packet, loss: 0.1}\n",
     "channel.loss: unknown key"),
    ("bad_per", "bag: scene.mcap\ncheckpoint: model.pt\nchannel: {mode: packet, per: 1.5}\n",
     "channel.per must be in [0, 1]"),
    ("bad_loss_model", "bag: scene.mcap\ncheckpoint: model.pt\nchannel: {mode: packet, loss_model: markov}\n",
     "channel.loss_model must be one of"),
    ("bad_mtu", "bag: scene.mcap\ncheckpoint: model.pt\nchannel: {mode: packet, mtu: 10}\n", "channel.mtu must be"),
    ("bad_partial", "bag: scene.mcap\ncheckpoint: model.pt\nchannel: {mode: packet, partial: keep}\n",
     "channel.partial must be"),
    ("bad_delay", "bag: scene.mcap\ncheckpoint: model.pt\nchannel: {mode: ideal, delay_ms: -5}\n",
     "channel.delay_ms must be >= 0"),
    ("channel_not_map", "bag: scene.mcap\ncheckpoint: model.pt\nchannel: ideal\n", "channel: expected dict"),
    ("per_as_text", "bag: scene.mcap\ncheckpoint: model.pt\nchannel: {mode: packet, per: lots}\n",
     "channel.per: expected float"),
    ("strict_as_text", "bag: scene.mcap\ncheckpoint: model.pt\nstrict: maybe\n", "strict: expected bool"),
    ("frames_float", "bag: scene.mcap\ncheckpoint: model.pt\nframes: 2.5\n", "frames: expected int"),
    ("rate_bool", "bag: scene.mcap\ncheckpoint: model.pt\nrate: true\n", "rate: expected float, got a boolean"),
    ("bad_domains", "bag: scene.mcap\ncheckpoint: model.pt\ndomains: [1, 500]\n", "domains must be integers"),
    ("negative_deadline", "bag: scene.mcap\ncheckpoint: model.pt\ndeadline_s: -1\n", "deadline_s must be >= 0"),
    ("bad_codec", "bag: scene.mcap\ncheckpoint: model.pt\ncodec: jpeg\n", "codec must be one of"),
    ("not_mapping", "- bag: scene.mcap\n", "must be a mapping"),
    ("bad_yaml", "bag: [unclosed\n", "not valid YAML"),
]


@pytest.mark.parametrize("name,text,msg", BAD, ids=[b[0] for b in BAD])
def test_bad_scenario_rejected_with_named_key(files, name, text, msg):
    tmp, _, _ = files
    path = _write(tmp, text)
    with pytest.raises(ConfigError) as err:
        load_scenario(path)
    assert msg in str(err.value) and str(path) in str(err.value)


def test_channel_override_checked_too(files):
    tmp, _, _ = files
    path = _write(tmp, "bag: scene.mcap\ncheckpoint: model.pt\n")
    assert load_scenario(path)["channel"] == {"mode": "ideal"}
    assert load_scenario(path, channel="packet:per=0.2,mtu=1200")["channel"] == {"mode": "packet", "per": 0.2,
                                                                                "mtu": 1200}
    for bad, msg in (("packet:per=2", "channel.per"), ("packet:mtu=abc", "not a int"),
                     ("packet:fragment_overhead=28", "unknown key"), ("radio", "channel.mode")):
        with pytest.raises(ConfigError, match=msg):
            load_scenario(path, channel=bad)


def test_cli_refuses_before_starting_anything(files, monkeypatch, capsys):
    from v2vlc_core.cli.main import main as cli

    tmp, _, _ = files
    path = _write(tmp, "bag: scene.mcap\ncheckpoint: model.pt\nchannel: {mode: packet, per: -0.1}\n")

    def no_process(*a, **k):
        raise AssertionError("a process was started for a bad scenario")

    monkeypatch.setattr(subprocess, "Popen", no_process)
    out = tmp / "run" / "result.json"
    rc = cli(["up", str(path), "--json", str(out)])
    assert rc == 2
    err = capsys.readouterr().err
    assert "channel.per must be in [0, 1]" in err and str(path) in err
    assert not out.parent.exists()   # not even the output folder
    good = _write(tmp, "bag: scene.mcap\ncheckpoint: model.pt\n")
    assert cli(["up", str(good), "--json", str(out), "--loop", "0"]) == 2
    assert "--loop must be >= 1, got 0" in capsys.readouterr().err and not out.parent.exists()


# ---------------------------------------------------------------------------- the real graph

@pytest.fixture(scope="module")
def small_world(tmp_path_factory):
    """A 4-frame, 2-vehicle twin scene (16 beams) as a bag, and a seeded random checkpoint."""
    import torch

    from v2vlc_core.checkpoint import save_checkpoint
    from v2vlc_core.config import load_config
    from v2vlc_core.models.detector import CooperativeDetector

    tmp = tmp_path_factory.mktemp("up")
    _scene, bag = small_scene(tmp, frames=4, cavs=2)
    cfg = load_config("cpu_v2vam_lcrn")
    torch.manual_seed(0)
    save_checkpoint(tmp / "rand.pt", CooperativeDetector(cfg).eval(), cfg)
    return {"tmp": tmp, "bag": bag, "ckpt": tmp / "rand.pt"}


def _start(world, name, rate, loop=1, give_up_s=10.0):
    tmp = world["tmp"]
    doms = unique_domains(2)
    assert max(doms) <= 101
    yml = tmp / f"{name}.yaml"
    yml.write_text(json.dumps({"bag": str(world["bag"]), "checkpoint": str(world["ckpt"]), "strict": True,
                               "give_up_s": give_up_s, "rate": rate, "domains": doms, "zenoh_port": free_port()}))
    sc = load_scenario(yml)
    out = tmp / name
    out.mkdir()
    sc.update(json=str(out / "result.json"), record=str(out / "ego.mcap"), out_dir=str(out), progress=True,
              loop=loop)
    (out / "resolved.json").write_text(json.dumps(sc))
    env = ros_env_or_skip(doms[0])
    log = open(out / "up.log", "w")
    p = subprocess.Popen([str(ROOT / ".venv" / "bin" / "python"), "-m", "v2vlc_core.graph.supervisor", "--resolved",
                          str(out / "resolved.json")], env=env, stdout=log, stderr=subprocess.STDOUT, cwd=str(ROOT))
    return p, out


def _alive(pid: int) -> bool:
    """The process or anything left in its process group (each node is a group leader)."""
    for fn in (os.kill, os.killpg):
        try:
            fn(pid, 0)
            return True
        except ProcessLookupError:
            pass
        except PermissionError:
            return True
    return False


def _finish(p, timeout):
    try:
        return p.wait(timeout=timeout)
    finally:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
            p.wait(timeout=20)


@pytest.mark.ros
def test_normal_run_leaves_no_processes(small_world):
    p, out = _start(small_world, "normal", rate=0.0)
    rc = _finish(p, 40)
    log = (out / "up.log").read_text()
    assert rc == 0, log
    pids = read_json(out / "pids.json")
    kinds = sorted(n.rsplit("_", 1)[0] if n.startswith(("v2v_link_", "cav_node_", "ego_node_")) else n
                   for n in pids)
    # per vehicle a link and a node, plus recorder and replay
    assert kinds == ["bag_replay", "cav_node", "ego_node", "recorder", "v2v_link", "v2v_link"], pids
    assert not [n for n, pid in pids.items() if _alive(pid)]
    assert read_json(out / "result.json")["frames_out"] == 4


@pytest.mark.ros
def test_sigint_mid_run_stops_every_process(small_world):
    # 0.2 x recorded rate: a frame every 0.5 s, so the run is surely still going after frame 1
    p, out = _start(small_world, "interrupted", rate=0.2)
    try:
        res = out / "ego_results.jsonl"
        assert wait_for(lambda: res.exists() and res.read_text().strip(), 35, 0.05), (out / "up.log").read_text()
        pids = read_json(out / "pids.json")
        assert "bag_replay" in pids and all(_alive(pid) for pid in pids.values())
        t0 = time.monotonic()
        p.send_signal(signal.SIGINT)
        rc = p.wait(timeout=25)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    log = (out / "up.log").read_text()
    assert rc == 130, log
    assert "interrupted: shutting down" in log
    assert time.monotonic() - t0 < 15
    left = [n for n, pid in read_json(out / "pids.json").items() if _alive(pid)]
    assert not left, (left, log)
    # what was produced before the interrupt is still written
    assert 1 <= read_json(out / "result.json")["frames_out"] < 4


# ---------------------------------------------------------------------------- faults in the real graph

def _first_result(p, out) -> dict:
    """pids.json once the ego has published its first frame."""
    res = out / "ego_results.jsonl"
    assert wait_for(lambda: res.exists() and res.read_text().strip(), 60, 0.05), (out / "up.log").read_text()
    assert p.poll() is None
    return read_json(out / "pids.json")


@pytest.mark.ros
def test_sigkilled_ego_ends_the_run_within_5_s_with_partial_results(small_world):
    p, out = _start(small_world, "ego_killed", rate=0.2, loop=10)   # 40 frames, one every 0.5 s
    try:
        pids = _first_result(p, out)
        ego = next(n for n in pids if n.startswith("ego_node_"))
        t0 = time.monotonic()
        os.kill(pids[ego], signal.SIGKILL)
        rc = p.wait(timeout=30)
        took = time.monotonic() - t0
    finally:
        _finish(p, 1)
    log = (out / "up.log").read_text()
    assert rc == 3, log
    assert f"process {ego} exited (exit code -9)" in log and "ending the run" in log
    assert took < 5.0, (took, [line for line in log.splitlines() if "stopped" in line or "DEBUG" in line])
    res = read_json(out / "result.json")
    assert res["ended_by"] == ego and res["exit_codes"][ego] == -9 and 1 <= res["frames_out"] < 40
    assert not [n for n, pid in read_json(out / "pids.json").items() if _alive(pid)]


@pytest.mark.ros
@pytest.mark.parametrize("kind", ["cav_node", "v2v_link"])
def test_sigkilled_cav_node_or_link_is_restarted_and_its_features_flow_again(small_world, kind):
    """Restart and rejoin as far as the supervisor controls them: the exit reported, the process
    back and ready, and the CAV's features delivered to the ego again. A restarted link passes the
    CAV node's seq on unchanged, so its vehicle is fused again. A restarted CAV node starts its seq
    at 0, which the ego's validator rejects as duplicate_seq until the per-start epoch of the
    feature messages lands (issue 14, item 1): the rejoin-within-1-s target depends on it."""
    p, out = _start(small_world, f"{kind}_killed", rate=0.2, loop=8, give_up_s=3.0)   # 32 frames
    try:
        pids = _first_result(p, out)
        ego = next(n for n in pids if n.startswith("ego_node_")).rsplit("_", 1)[1]
        cav = next(n for n in pids if n.startswith("cav_node_")).rsplit("_", 1)[1]
        name = f"{kind}_{cav}"
        stream = f"{cav}/cav_{cav}/feature"
        before = read_json(out / f"link_{ego}.json")["rx"].get(stream, {}).get("delivered", 0)
        os.kill(pids[name], signal.SIGKILL)
        rc = p.wait(timeout=150)
    finally:
        _finish(p, 1)
    log = (out / "up.log").read_text()
    assert rc == 3, log
    assert f"process {name} exited (exit code -9)" in log and "restarting it (1/3)" in log
    assert f"{name} is back (ready)" in log
    res = read_json(out / "result.json")
    (ex,) = res["process_exits"]
    assert ex["process"] == name and ex["action"] == "restart" and ex["restarts"] == 1 and ex["ready_after_s"] > 0
    assert res["ended_by"] is None and res["frames_out"] == 32 and res["exit_codes"][name] == 0
    after = res["links"][ego]["rx"][stream]["delivered"]
    assert after >= before + 3, (before, after)   # the restarted sender's features reach the ego again
    if kind == "v2v_link":
        assert ex["rejoined_after_s"] is not None, log   # fused again
    assert not [n for n, pid in read_json(out / "pids.json").items() if _alive(pid)]


@pytest.mark.ros
def test_bag_replay_refuses_a_truncated_bag_in_one_line(small_world, tmp_path):
    data = small_world["bag"].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    dom = unique_domains(1)[0]
    r = subprocess.run([str(ROOT / ".venv" / "bin" / "python"), "-m", "v2vlc_ros.bag_replay", "--ros-args", "-p",
                        f"bag:='{cut}'"], env=ros_env_or_skip(dom), capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"bag_replay: error: {cut}: the bag is truncated"), r.stderr
