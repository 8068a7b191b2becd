"""Foundation: the built interface package and node package work across separate ROS 2 processes.

Each test starts a publisher process and a subscriber process under v2vlc_core.rosenv.ros_env
(the same environment the CLI uses), on a ROS domain and topic names unique to this test run.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from v2vlc_core import rosenv

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
PEER = Path(__file__).with_name("foundation_ros_peer.py")
RUN_ID = f"{os.getpid()}"


def domain(k: int) -> int:
    """Domain ids 100-229, spread by pid (other sessions' tests use 40-99 on this machine)."""
    return 100 + (os.getpid() * 3 + k) % 130


def _env(dom: int) -> dict:
    env = rosenv.ros_env(domain_id=dom)  # raises "run make setup" when not built: make test builds it
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


STAMP = {"sec": 1700000123, "nanosec": 456789}
POSE = {"position": {"x": 12.5, "y": -3.25, "z": 1.75},
        "orientation": {"x": 0.0, "y": 0.0, "z": 0.38268343236508984, "w": 0.9238795325112867}}
DET_A = {"center": {"x": 5.5, "y": -1.25, "z": 0.875}, "size": {"x": 4.5, "y": 1.875, "z": 1.5},
         "yaw": -0.7853981633974483, "score": 0.75, "class_name": "vehicle", "object_id": -1}
DET_B = {"center": {"x": -20.0, "y": 7.0, "z": 1.0}, "size": {"x": 3.9, "y": 1.6, "z": 1.4},
         "yaw": 3.0, "score": 1.0, "class_name": "vehicle", "object_id": 2147483649}

SPECS = {
    "FeatureMap": {
        "header": {"stamp": STAMP, "frame_id": "ego_lidar"},
        "sender_id": "641", "ego_id": "650", "seq": 4294967295, "dtype": "float16",
        "shape": [2, 3, 4], "codec": "int8", "codec_params": json.dumps({"scale": 0.125, "offset": -1.0}),
        "data": list(range(256)) + [0, 255, 7], "missing_ranges": [16, 32, 100, 259],
        "sender_pose": POSE,
    },
    "VehicleMeta": {
        "header": {"stamp": STAMP, "frame_id": "world"}, "vehicle_id": "650", "is_ego": True,
        "lidar_pose": [101.25, -33.5, 1.9, 0.1, -179.5, 2.25], "pose": POSE,
    },
    "Detection3D": DET_A,
    "Detection3DArray": {
        "header": {"stamp": STAMP, "frame_id": "ego_lidar"}, "detections": [DET_A, DET_B],
        "ego_id": "650", "fused_vehicle_ids": ["650", "641"], "missing_vehicle_ids": ["659"],
    },
}


def _assert_same(expected, got, path="msg"):
    """Every field given in ``expected`` arrived with the same value (floats exactly, as sent)."""
    if isinstance(expected, dict):
        assert isinstance(got, dict), f"{path}: expected a message, got {got!r}"
        for k, v in expected.items():
            assert k in got, f"{path}.{k} missing in received message"
            _assert_same(v, got[k], f"{path}.{k}")
    elif isinstance(expected, list):
        assert len(got) == len(expected), f"{path}: length {len(got)} != {len(expected)}"
        for i, (e, g) in enumerate(zip(expected, got)):
            _assert_same(e, g, f"{path}[{i}]")
    elif isinstance(expected, float):
        # float32 fields (score) round-trip exactly for these float32-representable values
        assert got == expected, f"{path}: {got!r} != {expected!r}"
    else:
        assert got == expected, f"{path}: {got!r} != {expected!r}"


@pytest.fixture(scope="module")
def received(tmp_path_factory):
    """Publish all four message types from one process; receive them in another; return what arrived."""
    tmp = tmp_path_factory.mktemp("peer")
    spec = {f"/foundation_{RUN_ID}/{name}": {"type": f"v2vlc_msgs/msg/{name}", "fields": fields}
            for name, fields in SPECS.items()}
    (tmp / "spec.json").write_text(json.dumps(spec))
    env = _env(domain(0))
    py = str(rosenv.find_layout().python)
    sub = subprocess.Popen([py, str(PEER), "sub", str(tmp / "spec.json"), str(tmp / "out.json")], env=env,
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    pub = subprocess.Popen([py, str(PEER), "pub", str(tmp / "spec.json")], env=env,
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        sub_out, _ = sub.communicate(timeout=40)
    finally:
        _stop(pub)
        _stop(sub)
    assert sub.returncode == 0, f"subscriber process failed (rc {sub.returncode}):\n{sub_out}\n{pub.stdout.read()}"
    got = json.loads((tmp / "out.json").read_text())
    assert pub.pid != sub.pid
    return {topic.rsplit("/", 1)[1]: value for topic, value in got.items()}


@pytest.mark.parametrize("name", sorted(SPECS))
def test_message_round_trips_between_processes(received, name):
    assert name in received, f"no {name} arrived; got {sorted(received)}"
    assert received[name]["type"] == f"v2vlc_msgs.msg._{_snake(name)}/{name}"
    _assert_same(SPECS[name], received[name]["fields"], name)


def _snake(name: str) -> str:
    return "".join("_" + c.lower() if c.isupper() else c for c in name).lstrip("_")


def test_paper_scale_feature_tensor_arrives_bit_exact(tmp_path):
    """A 256 x 50 x 176 float32 tensor (9 MB) from feature_probe in one process, hashed in another."""
    shape, seed = [256, 50, 176], 20230607
    expected = np.random.default_rng(seed).standard_normal(tuple(shape), dtype=np.float32)
    expected_sha = hashlib.sha256(expected.astype("<f4").tobytes()).hexdigest()
    env = _env(domain(1))
    topic = f"/foundation_{RUN_ID}/features"
    common = ["--ros-args", "-p", f"topic:={topic}", "-p", f"shape:={shape}", "-p", "duration:=40.0"]
    echo = subprocess.Popen(rosenv.node_cmd("feature_probe", [*common, "-p", "mode:=echo"]), env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    pub = subprocess.Popen(rosenv.node_cmd("feature_probe", [*common, "-p", "mode:=publish", "-p", f"seed:={seed}",
                                                             "-p", "sender_id:=641", "-p", "count:=0"]),
                           env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        out, _ = echo.communicate(timeout=60)
    finally:
        _stop(pub)
        _stop(echo)
    lines = [ln for ln in out.splitlines() if ln.startswith("FEATURE_PROBE ")]
    assert echo.returncode == 0 and lines, f"echo failed (rc {echo.returncode}):\n{out}\n{pub.stdout.read()}"
    got = json.loads(lines[0].split(" ", 1)[1])
    assert got["shape"] == shape and got["dtype"] == "float32" and got["codec"] == "raw"
    assert got["nbytes"] == expected.nbytes == 256 * 50 * 176 * 4
    assert got["sha256"] == expected_sha
    assert got["array_sha256"] == expected_sha
    assert got["sum"] == pytest.approx(float(expected.astype(np.float64).sum()), abs=1e-6)
    assert got["sender_id"] == "641" and got["frame_id"] == "ego_lidar" and got["missing_ranges"] == []


def test_node_executable_is_installed_where_ros2_run_looks():
    layout = rosenv.find_layout()
    exe = layout.node_executable("feature_probe")
    assert exe == layout.install / "v2vlc_ros" / "lib" / "v2vlc_ros" / "feature_probe"
    assert exe.is_file() and os.access(exe, os.X_OK)
    shebang = exe.read_text().splitlines()[0]
    assert shebang.startswith("#!") and str(layout.venv) in shebang, shebang  # runs with the venv's python
    index = layout.install / "v2vlc_ros" / "share" / "ament_index" / "resource_index" / "packages" / "v2vlc_ros"
    assert index.is_file()
