"""The process group (v2vlc_core.graph.processes) with real processes but no ROS: a stand-in node
module that writes its status file and reacts (or not) to signals. Logs, pids.json, the ROS
domain, readiness, and the SIGINT -> SIGTERM -> SIGKILL stop that leaves no process behind."""

import json
import os
import signal
import sys
import time
from dataclasses import dataclass
from typing import ClassVar

import pytest

from v2vlc_core.graph.plan import ProcessSpec, ReadyCheck
from v2vlc_core.graph.processes import SPARE_DELAY_S, ProcessGroup, Watch, wait_ready

FAKE = '''
import json, os, signal, subprocess, sys, time
args = dict(a.partition(":=")[::2] for a in sys.argv[1:] if ":=" in a)
mode = args["mode"].strip("'")
print("domain", os.environ["ROS_DOMAIN_ID"], "node", args["__node"], flush=True)
trigger = args.get("standby_trigger", "").strip("'")
if trigger:   # a warm spare: waits, then goes on as the node
    print("standby", flush=True)
    while not os.path.exists(trigger):
        time.sleep(0.01)
    print("taking over", flush=True)
if "sigint" in mode:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
if "sigterm" in mode:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
if mode == "exit":
    print("bad parameter", flush=True)
    sys.exit(3)
if mode == "child":   # a grandchild in the same process group
    kid = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    open(args["status"].strip("'") + ".kid", "w").write(str(kid.pid))
time.sleep(float(args["delay"]))
open(args["status"].strip("'"), "w").write(json.dumps({"ready": True}))
try:
    while True:
        time.sleep(0.05)
except KeyboardInterrupt:
    sys.exit(0)
'''


@dataclass(frozen=True)
class FakeParams:
    MODULE: ClassVar[str] = "fake_node"
    mode: str
    status: str
    delay: float = 0.0
    standby_trigger: str = ""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:   # a zombie (exited, not yet reaped by its parent) is not running
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


@pytest.fixture()
def group(tmp_path):
    (tmp_path / "fake_node.py").write_text(FAKE)
    env = dict(os.environ, PYTHONPATH=str(tmp_path))
    g = ProcessGroup(tmp_path / "logs", tmp_path / "pids.json", env=env)
    yield g
    g.stop_all(steps=((signal.SIGKILL, 2.0),))


def _spec(tmp_path, name, mode, domain=7, delay=0.0):
    return ProcessSpec(name, domain, FakeParams(mode=mode, status=str(tmp_path / f"{name}.json"), delay=delay))


def test_start_logs_domain_pids_and_ready(group, tmp_path):
    specs = [_spec(tmp_path, "a", "plain", 7), _spec(tmp_path, "b", "plain", 9, delay=0.5)]
    procs = [group.start(s) for s in specs]
    assert json.loads((tmp_path / "pids.json").read_text()) == {p.name: p.p.pid for p in procs}
    said = []
    wait_ready(group, [ReadyCheck(s.name, tmp_path / f"{s.name}.json") for s in specs], 20.0, said.append)
    assert said[0] in ("waiting for: a, b", "waiting for: b") and said[-1] == "waiting for: b"
    assert len(said) == len(set(said))   # said again only when it changes
    assert "domain 7 node a" in (tmp_path / "logs" / "a.log").read_text()
    assert "domain 9 node b" in (tmp_path / "logs" / "b.log").read_text()
    assert group.stop_all() == {"a": 0, "b": 0}
    assert not any(_alive(p.p.pid) for p in procs)


def test_dead_process_fails_start_up_with_its_log(group, tmp_path):
    group.start(_spec(tmp_path, "ok", "plain"))
    group.start(_spec(tmp_path, "bad", "exit"))
    checks = [ReadyCheck(n, tmp_path / f"{n}.json") for n in ("ok", "bad")]
    with pytest.raises(RuntimeError, match=r"process bad exited during start-up:\n(.|\n)*bad parameter"):
        wait_ready(group, checks, 20.0, lambda s: None)
    assert group.stop_all()["bad"] == 3


def test_start_up_timeout(group, tmp_path):
    group.start(_spec(tmp_path, "slow", "plain", delay=30.0))
    t0 = time.monotonic()
    with pytest.raises(RuntimeError, match="graph did not connect within 0.5 s: slow"):
        wait_ready(group, [ReadyCheck("slow", tmp_path / "slow.json")], 0.5, lambda s: None)
    assert time.monotonic() - t0 < 5


def test_stop_escalates_and_reaps_the_group(group, tmp_path):
    procs = [group.start(_spec(tmp_path, n, m)) for n, m in
             (("polite", "plain"), ("deaf", "sigint"), ("deafer", "sigint+sigterm"), ("parent", "child"))]
    wait_ready(group, [ReadyCheck(p.name, tmp_path / f"{p.name}.json") for p in procs], 20.0, lambda s: None)
    kid = int((tmp_path / "parent.json.kid").read_text())
    t0 = time.monotonic()
    codes = group.stop_all(steps=((signal.SIGINT, 2.0), (signal.SIGTERM, 1.0), (signal.SIGKILL, 1.0)))
    assert time.monotonic() - t0 < 4.5
    assert codes == {"polite": 0, "deaf": -signal.SIGTERM, "deafer": -signal.SIGKILL, "parent": 0}
    assert not any(_alive(p.p.pid) for p in procs)
    deadline = time.monotonic() + 5   # the grandchild (SIGINT, then the last SIGKILL to the group)
    while _alive(kid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(kid)


def test_command_line(tmp_path):
    spec = _spec(tmp_path, "n", "plain", delay=1)
    assert spec.module == "fake_node"
    assert spec.command() == [sys.executable, "-m", "fake_node", "--ros-args", "-r", "__node:=n", "-p",
                              "mode:='plain'", "-p", f"status:='{tmp_path / 'n.json'}'", "-p", "delay:=1.0",
                              "-p", "standby_trigger:=''"]


def test_a_warm_spare_takes_the_place_of_a_dead_process(group, tmp_path):
    """The spare waits (no status written) until the restart tells it to go on; it then is the
    process, the next spare comes SPARE_DELAY_S later, and stop_all stops spares too."""
    spec = _spec(tmp_path, "cav", "plain")
    live = group.start(spec)
    spare = group.start_spare(spec)
    assert json.loads((tmp_path / "pids.json").read_text()) == {"cav": live.p.pid, "cav~spare": spare.proc.p.pid}
    wait_ready(group, [ReadyCheck("cav", tmp_path / "cav.json")], 20.0, lambda s: None)
    deadline = time.monotonic() + 20
    while "standby" not in spare.proc.log.read_text() and time.monotonic() < deadline:
        time.sleep(0.02)
    (tmp_path / "cav.json").unlink()
    watch = Watch(group, restartable=lambda p: True, expected=lambda p: False)
    os.kill(live.p.pid, signal.SIGKILL)
    live.p.wait(timeout=5)
    (ex,) = watch.poll(0)
    assert ex.action == "restart" and ex.from_spare and "its warm spare takes over" in ex.line()
    assert watch.poll(0, now=time.monotonic() + 1.0) == []   # past the back-off: the spare is told
    (now,) = group.procs
    assert now.p.pid == spare.proc.p.pid and now.from_spare and now.starts == 2 and group.spares == {}
    wait_ready(group, [ReadyCheck("cav", tmp_path / "cav.json")], 20.0, lambda s: None)
    assert "taking over" in now.log.read_text() and now.log.name == "cav.spare1.log"
    watch.poll(0, now=time.monotonic() + 1.0 + SPARE_DELAY_S)   # the next spare
    assert group.has_spare("cav") and group.spares["cav"].proc.log.name == "cav.spare2.log"
    pids = [now.p.pid, group.spares["cav"].proc.p.pid]
    group.stop_all(steps=((signal.SIGINT, 5.0),))
    assert not any(_alive(pid) for pid in pids)


def test_a_dead_spare_means_a_cold_restart(group, tmp_path):
    spec = _spec(tmp_path, "cav", "plain")
    live = group.start(spec)
    spare = group.start_spare(spec)
    os.kill(spare.proc.p.pid, signal.SIGKILL)
    spare.proc.p.wait(timeout=5)
    assert not group.has_spare("cav")
    os.kill(live.p.pid, signal.SIGKILL)
    live.p.wait(timeout=5)
    watch = Watch(group, restartable=lambda p: True, expected=lambda p: False)
    (ex,) = watch.poll(0)
    assert not ex.from_spare
    watch.poll(0, now=time.monotonic() + 1.0)
    (now,) = group.procs
    assert not now.from_spare and now.p.pid not in (live.p.pid, spare.proc.p.pid) and now.log.name == "cav.log"
