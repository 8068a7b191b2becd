"""Helpers for the runtime tests: ROS processes under the repo's ROS environment, unique
domains and ports (other sessions run tests on this machine at the same time)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "ros2_ws" / "src" / "v2vlc_ros"
_counter = [0]


def ros_env_or_skip(domain: int) -> dict:
    from v2vlc_core import rosenv

    try:
        env = rosenv.ros_env(domain_id=domain)
    except rosenv.WorkspaceNotBuiltError as exc:
        pytest.skip(f"ROS workspace not built: {exc}")
    # the package sources first, so the tests exercise this checkout even before a rebuild
    env["PYTHONPATH"] = os.pathsep.join([str(SRC), env.get("PYTHONPATH", "")])
    env["PYTHONUNBUFFERED"] = "1"
    return env


def unique_domains(n: int) -> list[int]:
    """n ROS domain ids from 40-99, spread by pid and a per-call offset."""
    _counter[0] += 1
    base = (os.getpid() * 7 + _counter[0] * 5) % (60 - n)
    return [40 + base + i for i in range(n)]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Procs:
    """Start processes; stop them all (SIGINT, then kill) at the end of the test."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.procs: list[tuple[str, subprocess.Popen]] = []

    def start(self, name: str, args: list[str], domain: int) -> subprocess.Popen:
        from v2vlc_core import rosenv

        env = ros_env_or_skip(domain)
        out = open(self.tmp / f"{name}.log", "w")
        p = subprocess.Popen([str(rosenv.find_layout().python), *args], env=env, stdout=out,
                             stderr=subprocess.STDOUT, cwd=str(ROOT))
        self.procs.append((name, p))
        return p

    def module(self, name: str, module: str, domain: int, *args: str, params: dict | None = None):
        ros = []
        for k, v in (params or {}).items():
            ros += ["-p", f"{k}:={v}"]
        return self.start(name, ["-m", module, *args, *(["--ros-args", *ros] if ros else [])], domain)

    def log(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text()

    def stop(self, name: str | None = None, timeout: float = 8.0) -> None:
        for n, p in self.procs:
            if (name is None or n == name) and p.poll() is None:
                p.send_signal(signal.SIGINT)
        for n, p in self.procs:
            if name is None or n == name:
                try:
                    p.wait(timeout=timeout)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()


def small_scene(tmp: Path, frames: int, cavs: int) -> tuple[Path, Path]:
    """A small twin scene for the runtime tests (one scenario of ``frames`` frames and ``cavs``
    vehicles, 16 beams, seed 7) under ``tmp/scn/test``, and its bag ``tmp/scene.mcap`` ->
    (the scenario folder, the bag)."""
    from v2vlc_core.cli.main import main as cli
    from v2vlc_core.scenes.bag import scene_to_bag

    assert cli(["scenes", "generate", "--out", str(tmp / "scn"), "--split", "test", "--scenes", "1",
                "--frames", str(frames), "--cavs", str(cavs), "--seed", "7", "--beams", "16",
                "--azimuth-resolution", "0.8"]) == 0
    scene = next(p for p in (tmp / "scn" / "test").iterdir() if p.is_dir())
    scene_to_bag(scene, tmp / "scene.mcap")
    return scene, tmp / "scene.mcap"


def wait_for(pred, timeout: float, step: float = 0.1):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(step)
    return pred()


def read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def link_params(vehicle: str, *, forward=(), receive=(), listen=(), connect=(), stats=None, **extra) -> dict:
    def arr(xs):
        return "[" + ",".join(f"'{x}'" for x in xs) + "]" if xs else "['']"

    p = {"vehicle_id": f"'{vehicle}'", "forward": arr(forward), "receive": arr(receive),
         "listen": arr(listen), "connect": arr(connect), "diag_period": 0.3}
    if stats:
        p["stats_out"] = str(stats)
    p.update(extra)
    return p


def fuse_frame(ego, ego_feature, cavs):
    """One frame through the ego node's path: ``new_frame``, ``set_ego``, ``add_cav`` for each
    ``(id, feature, valid_mask)`` in ``cavs`` (any order), ``finish`` -> Detections."""
    frame = ego.new_frame()
    ego.set_ego(frame, ego_feature)
    for cav_id, feature, mask in cavs:
        ego.add_cav(frame, cav_id, feature, mask)
    return ego.finish(frame)


def process_alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie, exited but not reaped, does not count)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def netns_ready() -> bool:
    """Whether vehicles as hosts can run here: root, iproute2 and nftables."""
    import shutil

    return os.geteuid() == 0 and all(shutil.which(t) for t in ("ip", "tc", "nft"))


NETNS_SKIP = "vehicles as hosts need root, iproute2 and nftables (make setup installs them as root)"
