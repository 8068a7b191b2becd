"""The supervisor's life cycle without ROS: ``python -m v2vlc_core.graph.supervisor`` runs a
stand-in ``v2vlc_ros`` package (every node writes its ready file; the ego writes one result per
frame, the replay its send times), so the plan, the process group, the results and the summary
run for real. A normal run, a SIGINT while SIGINT was inherited as ignored, a node that dies in
start-up, and a scenario that does not fit its bag. The real graph: test_runtime_up.py."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from runtime_util import NETNS_SKIP, netns_ready, process_alive

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "tests" / "fixtures" / "twin_small" / "test" / "2021_08_16_10_21_13"
CKPT = ROOT / "v2vlc_core" / "checkpoints" / "cpu_rt_v2vam_lcrn__lossy.pt"

COMMON = '''
import json, os, sys, time
P = {k: v.strip("'") for k, v in (a.partition(":=")[::2] for a in sys.argv[1:] if ":=" in a)}
if os.environ.get("FAKE_FAIL") == P["__node"]:
    print("cannot start", flush=True)
    sys.exit(4)

def write(key, data):
    if P.get(key):
        with open(P[key], "w") as f:
            json.dump(data, f)

def idle():
    try:
        while True:
            time.sleep(0.05)
    except KeyboardInterrupt:
        sys.exit(0)
'''
NODES = {
    "zenoh_link": "write('stats_out', {'peers': 9}); idle()",
    # a CAV node whose '<status>.die' file exists exits at once after start-up (each restart too)
    "cav_node": """write('status_out', {'ready': True})
if os.path.exists(P['status_out'] + '.die'):
    sys.exit(1)
idle()""",
    "recorder": "open(P['out'], 'wb').close(); write('status_out', {'ready': True}); idle()",
    # one result per frame once the replay has started (its send times are written first)
    "ego_node": """write('status_out', {'ready': True})
import re
from v2vlc_core.scenes.bag import PERIOD_NS, T0_NS
cavs = re.findall("'([^']*)'", P['cav_ids'])
timings = os.path.join(os.path.dirname(P['results_out']), 'replay_timings.json')
while not os.path.exists(timings):
    time.sleep(0.05)
with open(P['results_out'], 'w') as f:
    for i in range(int(os.environ.get('FAKE_FRAMES', '0'))):
        stamp = T0_NS + i * PERIOD_NS
        f.write(json.dumps({'stamp_ns': stamp, 't_pub_ns': time.time_ns(), 'pred_boxes': [], 'pred_scores': [],
                            'fused_ids': [P['vehicle_id'], *cavs], 'missing_ids': [], 'reason': 'complete',
                            'timings_ms': {'scan_to_publish_ms': 1.0}, 'ego_only_boxes': [],
                            'ego_only_scores': []}) + chr(10))
        f.flush()
        time.sleep(float(os.environ.get('FAKE_PERIOD', '0')))
idle()""",
    "bag_replay": """from v2vlc_core.scenes.bag import PERIOD_NS, T0_NS
write('timings_out', [{'stamp_ns': T0_NS + i * PERIOD_NS, 't_pub_ns': time.time_ns()} for i in range(3)])
if os.environ.get('FAKE_REPLAY_FAIL'):
    time.sleep(1.0)
    sys.exit(5)
if os.environ.get('FAKE_PERIOD'):
    idle()""",
}


def _fake_ros(tmp: Path) -> Path:
    pkg = tmp / "fake" / "v2vlc_ros"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    for name, body in NODES.items():
        (pkg / f"{name}.py").write_text(COMMON + body + "\n")
    return pkg.parent



def _start(tmp: Path, env_extra: dict, ignore_sigint: bool = False, loop: int = 1, **sc_extra):
    from v2vlc_core.cli.up import load_scenario

    yml = tmp / "sc.yaml"
    yml.write_text(json.dumps({"scene": str(SCENE), "checkpoint": str(CKPT), "strict": True, "give_up_s": 2.0,
                               "domains": [11, 12, 13], "zenoh_port": 7000, **sc_extra}))
    sc = load_scenario(yml)
    out = tmp / "run"
    out.mkdir()
    sc.update(json=str(out / "result.json"), record=str(out / "ego.mcap"), out_dir=str(out), progress=True, loop=loop)
    (out / "resolved.json").write_text(json.dumps(sc))
    env = dict(os.environ, PYTHONPATH=str(_fake_ros(tmp)), **env_extra)

    def pre():
        if ignore_sigint:   # what a non-interactive shell does to a job it puts in the background
            signal.signal(signal.SIGINT, signal.SIG_IGN)

    p = subprocess.Popen([sys.executable, "-m", "v2vlc_core.graph.supervisor", "--resolved",
                          str(out / "resolved.json")], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, preexec_fn=pre, cwd=str(tmp))
    return p, out


def _left(out: Path) -> list[str]:
    return [n for n, pid in json.loads((out / "pids.json").read_text()).items() if process_alive(pid)]


def test_normal_run(tmp_path):
    p, out = _start(tmp_path, {"FAKE_FRAMES": "3"})
    stdout, stderr = p.communicate(timeout=120)
    assert p.returncode == 0, stdout + stderr
    lines = stdout.splitlines()
    assert lines[0].startswith("[v2vlc up] scenario sc: ego ") and "3 frame(s), zenoh port 7000" in lines[0]
    assert any(line.startswith("[v2vlc up] graph connected in ") for line in lines)
    assert [line for line in lines if "frame 3/3:" in line]
    assert any(line.startswith("[v2vlc up] AP@0.3 0.0000") and "(3 frames)" in line for line in lines)
    assert any("cooperation gain AP@0.5" in line for line in lines)
    assert lines[-1] == f"[v2vlc up] wrote {out / 'result.json'} and {out / 'ego.mcap'}"
    res = json.loads((out / "result.json").read_text())
    assert list(res) == ["scenario", "bag", "checkpoint", "method", "channel", "strict", "deadline_s", "ego_id",
                         "cav_ids", "domains", "frames_expected", "loop", "frames_out", "ap", "ap_ego_only",
                         "cooperation_gain", "definition", "latency_ms", "end_to_end_ms", "hops_ms", "run_s", "record",
                         "nodes", "links", "exit_codes", "process_exits", "ended_by", "frames"]
    assert res["frames_out"] == res["frames_expected"] == 3 and res["bag"] == str(out / "scene.mcap")
    assert len(res["cav_ids"]) == 2 and list(res["domains"].values()) == [11, 12, 13]
    assert res["exit_codes"] == {n: 0 for n in res["exit_codes"]} and len(res["exit_codes"]) == 8
    assert res["process_exits"] == [] and res["ended_by"] is None
    assert set(res["nodes"]) == {"ego_node", "recorder", *(f"cav_node_{c}" for c in res["cav_ids"])}
    assert res["end_to_end_ms"]["n"] == 3 and res["frames"][0]["timings_ms"]["end_to_end_ms"] is not None
    assert len(res["frames"][0]["gt_boxes"]) > 0   # ground truth of the scene folder
    assert not _left(out)
    log = (out / "logs" / f"ego_node_{res['ego_id']}.log")
    assert log.is_file()


def _wait_first_frame(p, out: Path) -> dict:
    """Once the ego wrote its first result: pids.json (name -> pid)."""
    res = out / "ego_results.jsonl"
    deadline = time.monotonic() + 60
    while not (res.exists() and res.read_text().strip()) and time.monotonic() < deadline and p.poll() is None:
        time.sleep(0.05)
    assert p.poll() is None and res.read_text().strip()
    return json.loads((out / "pids.json").read_text())


@pytest.mark.parametrize("kind", ["cav_node", "v2v_link"])
def test_killed_cav_node_or_link_is_reported_restarted_and_rejoins(tmp_path, kind):
    p, out = _start(tmp_path, {"FAKE_FRAMES": "9", "FAKE_PERIOD": "0.4"}, loop=3)   # the scene has 3 frames
    pids = _wait_first_frame(p, out)
    ego = next(n for n in pids if n.startswith("ego_node_")).rsplit("_", 1)[1]
    name = next(n for n in pids if n.startswith(kind + "_") and not n.endswith("_" + ego))
    os.kill(pids[name], signal.SIGKILL)
    stdout, stderr = p.communicate(timeout=60)
    assert p.returncode == 3, stdout + stderr
    assert f"[v2vlc up] process {name} exited (exit code -9)" in stdout and "restarting it (1/3)" in stdout
    vehicle = name.rsplit("_", 1)[1]
    assert f"[v2vlc up] {name} is back (ready) " in stdout
    assert f"[v2vlc up] {name} rejoined: ['{vehicle}'] fused again in frame" in stdout
    assert f"v2vlc up: error: 1 process exit(s) during the run: ['{name}']" in stderr
    res = json.loads((out / "result.json").read_text())
    (ex,) = res["process_exits"]
    assert ex["process"] == name and ex["code"] == -9 and ex["action"] == "restart" and ex["restarts"] == 1
    assert ex["t_s"] <= ex["restarted_s"] and ex["ready_after_s"] >= 0 and ex["rejoined_after_s"] >= 0
    assert ex["rejoin_frame"] > ex["frames_out"]
    assert res["ended_by"] is None and res["frames_out"] == 9   # the run went on to the end
    new = json.loads((out / "pids.json").read_text())
    assert new[name] != pids[name] and res["exit_codes"][name] == 0   # the restarted one, stopped at the end
    assert "--- v2vlc up: restarted ---" in (out / "logs" / f"{name}.log").read_text()
    assert not _left(out)


def test_a_cav_node_that_keeps_dying_is_given_up(tmp_path):
    p, out = _start(tmp_path, {"FAKE_FRAMES": "18", "FAKE_PERIOD": "0.4"}, loop=6)
    pids = _wait_first_frame(p, out)
    name = next(n for n in pids if n.startswith("cav_node_"))
    Path(json.loads((out / "resolved.json").read_text())["out_dir"], f"cav_{name.rsplit('_', 1)[1]}.status.json.die"
         ).write_text("")
    os.kill(pids[name], signal.SIGKILL)
    stdout, stderr = p.communicate(timeout=60)
    assert p.returncode == 3, stdout + stderr
    res = json.loads((out / "result.json").read_text())
    assert [(e["code"], e["action"]) for e in res["process_exits"]] == [(-9, "restart"), (1, "restart"),
                                                                         (1, "restart"), (1, "gave_up")]
    assert "not restarted again (3 restarts used)" in stdout
    assert res["frames_out"] == 18 and res["ended_by"] is None and not _left(out)


@pytest.mark.parametrize("who", ["ego", "replay"])
def test_a_dead_ego_or_replay_ends_the_run_promptly_with_partial_results(tmp_path, who):
    env = {"FAKE_FRAMES": "42", "FAKE_PERIOD": "0.4", **({"FAKE_REPLAY_FAIL": "1"} if who == "replay" else {})}
    p, out = _start(tmp_path, env, loop=14)
    pids = _wait_first_frame(p, out)
    name = next(n for n in pids if n.startswith("ego_node_")) if who == "ego" else "bag_replay"
    t0 = time.monotonic()
    if who == "ego":
        os.kill(pids[name], signal.SIGKILL)
    stdout, stderr = p.communicate(timeout=60)
    took = time.monotonic() - t0
    assert p.returncode == 3, stdout + stderr
    code = -9 if who == "ego" else 5
    assert f"v2vlc up: error: process {name} exited (exit code {code})" in stderr and "ending the run" in stderr
    assert took < 5.0, took
    res = json.loads((out / "result.json").read_text())
    assert res["ended_by"] == name and res["process_exits"][0]["action"] == "end_run"
    assert 1 <= res["frames_out"] < 42 and not _left(out)


def test_sigint_with_sigint_inherited_ignored(tmp_path):
    # a frame every 2 s: still running when interrupted
    p, out = _start(tmp_path, {"FAKE_FRAMES": "3", "FAKE_PERIOD": "2"}, ignore_sigint=True)
    res = out / "ego_results.jsonl"
    deadline = time.monotonic() + 60
    while not (res.exists() and res.read_text().strip()) and time.monotonic() < deadline and p.poll() is None:
        time.sleep(0.05)
    assert res.exists() and p.poll() is None
    p.send_signal(signal.SIGINT)
    stdout, stderr = p.communicate(timeout=30)
    assert p.returncode == 130, stdout + stderr
    assert "[v2vlc up] interrupted: shutting down" in stdout
    assert not _left(out)
    assert 1 <= json.loads((out / "result.json").read_text())["frames_out"] < 3


def test_sigterm_stops_too(tmp_path):
    p, out = _start(tmp_path, {"FAKE_FRAMES": "3", "FAKE_PERIOD": "2"})
    deadline = time.monotonic() + 60
    while not (out / "ego_results.jsonl").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    p.send_signal(signal.SIGTERM)
    stdout, stderr = p.communicate(timeout=30)
    assert p.returncode == 130 and "interrupted: shutting down" in stdout
    assert not _left(out)


def test_node_dying_in_start_up(tmp_path):
    p, out = _start(tmp_path, {"FAKE_FAIL": "recorder"})
    stdout, stderr = p.communicate(timeout=60)
    assert p.returncode == 1
    assert "v2vlc up: error: process recorder exited during start-up:" in stderr and "cannot start" in stderr
    assert "'recorder': 4" in stdout   # the "stopped:" line with every exit code
    assert not _left(out) and not (out / "result.json").exists()


@pytest.mark.parametrize("extra,msg", [({"vehicles": ["1"]}, "v2vlc up: vehicles ['1'] are not in the bag"),
                                       ({"domains": [3]}, "v2vlc up: 1 domains for 3 vehicles")])
def test_scenario_that_does_not_fit_the_bag(tmp_path, extra, msg):
    p, out = _start(tmp_path, {}, **extra)
    stdout, stderr = p.communicate(timeout=60)
    assert p.returncode == 1 and stderr.startswith(msg), stderr
    assert not (out / "pids.json").exists()



@pytest.mark.skipif(not netns_ready(), reason=NETNS_SKIP)
def test_vehicles_as_hosts_run_in_their_namespaces_and_sigterm_removes_them(tmp_path):
    from v2vlc_core.radio.medium import namespaces

    p, out = _start(tmp_path, {"FAKE_FRAMES": "3", "FAKE_PERIOD": "2"}, netns=True)
    res = out / "ego_results.jsonl"
    deadline = time.monotonic() + 60
    while not (res.exists() and res.read_text().strip()) and time.monotonic() < deadline and p.poll() is None:
        time.sleep(0.05)
    ours = namespaces(f"v2vlc-{p.pid}-")
    assert len(ours) == 4, ours   # three vehicles and the medium
    pids = json.loads((out / "pids.json").read_text())
    ego = next(n for n in pids if n.startswith("ego_node_"))
    vid = ego.rsplit("_", 1)[1]
    inside = subprocess.run(["ip", "netns", "pids", f"v2vlc-{p.pid}-{vid}"], capture_output=True, text=True).stdout
    assert str(pids[ego]) in inside.split() and str(pids[f"bag_replay_{vid}"]) in inside.split()
    p.send_signal(signal.SIGTERM)
    stdout, stderr = p.communicate(timeout=30)
    assert p.returncode == 130 and "network namespaces removed" in stdout, stdout + stderr
    assert namespaces(f"v2vlc-{p.pid}-") == [] and not _left(out)


def test_front_end_passes_stop_signals_on_once(tmp_path):
    """`v2vlc up`'s front end runs the supervisor in its own session and passes SIGINT, SIGTERM
    and SIGHUP (as SIGTERM) on to it; a signal to the front end alone stops everything."""
    child = tmp_path / "child.py"
    child.write_text(textwrap.dedent("""
        import signal, sys, time
        got = []
        for s in (signal.SIGINT, signal.SIGTERM):
            signal.signal(s, lambda n, f: got.append(signal.Signals(n).name))
        print("up", flush=True)
        while not got:
            time.sleep(0.01)
        time.sleep(0.3)   # a second forwarded signal would show here
        print(",".join(got), flush=True)
    """))
    front = textwrap.dedent(f"""
        import subprocess, sys
        from v2vlc_core.cli.up import wait_forwarding_signals
        proc = subprocess.Popen([sys.executable, {str(child)!r}], start_new_session=True)
        sys.exit(wait_forwarding_signals(proc))
    """)
    for sig, want in ((signal.SIGINT, "SIGINT"), (signal.SIGTERM, "SIGTERM"), (signal.SIGHUP, "SIGTERM")):
        p = subprocess.Popen([sys.executable, "-c", front], stdout=subprocess.PIPE, text=True, cwd=str(ROOT))
        assert p.stdout.readline().strip() == "up"
        p.send_signal(sig)
        out, _ = p.communicate(timeout=20)
        assert p.returncode == 0 and out.strip() == want, (sig, out)
