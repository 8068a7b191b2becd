"""Foundation: the ROS-free core imports without ROS, and rosenv computes the ROS environment."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from v2vlc_core import rosenv

ROOT = Path(__file__).resolve().parents[1]
FIX = ROOT / "tools" / "fix_ros_cmake_paths.py"

# Imports every v2vlc_core module with every ROS package made unimportable, then reports.
IMPORT_ALL = r"""
import importlib, json, pkgutil, sys
ROS = ("rclpy", "rosidl", "rmw", "rcl_", "ament_index_python", "v2vlc_msgs", "v2vlc_ros",
       "std_msgs", "sensor_msgs", "geometry_msgs", "builtin_interfaces")
class BlockRos:
    def find_spec(self, name, path=None, target=None):
        if name.startswith(ROS):
            raise ImportError(f"ROS package {name} imported by the core")
        return None
sys.meta_path.insert(0, BlockRos())
import v2vlc_core
names, failed = [], {}
for m in pkgutil.walk_packages(v2vlc_core.__path__, "v2vlc_core."):
    if m.name.endswith("__main__"):
        continue
    try:
        importlib.import_module(m.name)
        names.append(m.name)
    except Exception as exc:
        failed[m.name] = f"{type(exc).__name__}: {exc}"
ros = sorted(k for k in sys.modules if k.startswith(ROS))
print(json.dumps({"imported": names, "failed": failed, "ros": ros}))
"""


def test_core_imports_without_ros_on_the_path():
    # A clean environment: no LD_LIBRARY_PATH / AMENT_PREFIX_PATH / PYTHONPATH with ROS in it.
    env = {"PATH": "/usr/bin:/bin", "HOME": os.environ.get("HOME", "/tmp"), "LANG": "C.UTF-8",
           "OMP_NUM_THREADS": "1", "_ROS_WHEELS_BOOTSTRAP_COMPLETE": "1"}
    proc = subprocess.run([sys.executable, "-c", IMPORT_ALL], env=env, cwd="/", capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["failed"] == {}, f"core modules failed to import without ROS: {report['failed']}"
    assert report["ros"] == [], f"ROS modules loaded by the core: {report['ros']}"
    for name in ("v2vlc_core.errors", "v2vlc_core.rosenv", "v2vlc_core.cli.main"):
        assert name in report["imported"]


def test_ros_env_names_the_wheel_libs_and_the_install_tree():
    layout = rosenv.find_layout()
    env = rosenv.ros_env({"PATH": "/usr/bin", "LD_LIBRARY_PATH": "/already/there"}, layout=layout, domain_id=123)
    ld = env["LD_LIBRARY_PATH"].split(os.pathsep)
    assert str(layout.site_packages / "ros_rclpy.libs") in ld
    assert str(layout.venv / "lib") in ld
    assert str(layout.install / "v2vlc_msgs" / "lib") in ld
    assert ld[-1] == "/already/there"  # kept, after ours
    ament = env["AMENT_PREFIX_PATH"].split(os.pathsep)
    # every install/<pkg> first (tf2_msgs too where it is built here), before the venv
    built = [p.name for p in rosenv.workspace_prefixes(layout)]
    assert {"v2vlc_msgs", "v2vlc_ros"} <= set(built)
    assert ament[:len(built)] == [str(layout.install / name) for name in built]
    assert str(layout.venv) in ament
    pp = env["PYTHONPATH"].split(os.pathsep)
    assert str(layout.install / "v2vlc_msgs" / "lib" / "python3.11" / "site-packages") in pp
    assert env["RMW_IMPLEMENTATION"] == "rmw_fastrtps_cpp"
    assert env["ROS_DOMAIN_ID"] == "123"
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert env[rosenv.BOOTSTRAP_GUARD] == "1" and rosenv.env_is_ready(env)
    # idempotent: applying it twice adds nothing
    again = rosenv.ros_env(env, layout=layout)
    assert again["LD_LIBRARY_PATH"] == env["LD_LIBRARY_PATH"]
    assert again["PYTHONPATH"] == env["PYTHONPATH"]


def test_ros_env_says_run_make_setup_when_not_built(tmp_path):
    layout = rosenv.find_layout()
    missing = rosenv.RosLayout(root=tmp_path, venv=layout.venv, install=tmp_path / "install")
    with pytest.raises(rosenv.WorkspaceNotBuiltError, match="make setup") as err:
        rosenv.ros_env(layout=missing)
    assert "v2vlc_msgs" in str(err.value) and str(tmp_path / "install") in str(err.value)
    no_venv = rosenv.RosLayout(root=tmp_path, venv=tmp_path / "venv", install=layout.install)
    with pytest.raises(rosenv.WorkspaceNotBuiltError, match="make setup"):
        rosenv.ros_env(layout=no_venv)
    with pytest.raises(rosenv.WorkspaceNotBuiltError, match="no executable 'nope'"):
        rosenv.node_cmd("nope", layout=layout)
    # python -m v2vlc_core.rosenv run: a clear message and exit 2, no traceback
    env = dict(os.environ, V2VLC_INSTALL=str(tmp_path / "install"))
    proc = subprocess.run([sys.executable, "-m", "v2vlc_core.rosenv", "run", "feature_probe"], env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "run `make setup`" in proc.stderr and "Traceback" not in proc.stderr


def test_ros_env_exec_reexecs_once_with_the_ros_env(tmp_path):
    code = ("import os, sys; from v2vlc_core import rosenv; rosenv.ros_env_exec();"
            "print(os.environ['V2VLC_ROS_ENV'], os.environ['RMW_IMPLEMENTATION'], sys.argv[1:])")
    env = {k: v for k, v in os.environ.items() if k not in (rosenv.MARKER, "RMW_IMPLEMENTATION")}
    proc = subprocess.run([sys.executable, "-c", code, "a", "b"], env=env, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["1", "rmw_fastrtps_cpp", "['a',", "'b']"]


def test_cmake_fixup_rewrites_builder_paths_idempotently(tmp_path):
    cmake = tmp_path / "share" / "demo_msgs" / "cmake" / "export_demo.cmake"
    cmake.parent.mkdir(parents=True)
    cmake.write_text('INTERFACE_INCLUDE_DIRECTORIES "/opt/python/cp311-cp311/include/python3.11;'
                     '/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include"\n')
    first = subprocess.run([sys.executable, str(FIX), "--prefix", str(tmp_path)], capture_output=True, text=True)
    assert first.returncode == 0, first.stderr
    text = cmake.read_text()
    assert "/opt/python" not in text
    assert f"{tmp_path}/lib/python3.11/site-packages/numpy/_core/include" in text
    import sysconfig

    assert sysconfig.get_paths()["include"] in text
    second = subprocess.run([sys.executable, str(FIX), "--prefix", str(tmp_path), "--check"],
                            capture_output=True, text=True)
    assert second.returncode == 0 and "0 CMake file(s)" in second.stdout
    assert cmake.read_text() == text


def test_venv_cmake_files_are_fixed():
    """make setup left no wheel-builder path in the venv's exported CMake files."""
    layout = rosenv.find_layout()
    proc = subprocess.run([str(layout.python), str(FIX), "--prefix", str(layout.venv), "--check"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_run_profile_frees_only_the_feature_readers_samples(tmp_path):
    import xml.etree.ElementTree as ET

    shipped = rosenv.fastdds_profile(rosenv.find_layout())
    out = rosenv.run_fastdds_profile(shipped, ["/cav_2/feature", "/cav_7/feature"], tmp_path / "run.xml")
    ns = {"d": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    readers = {r.get("profile_name"): r for r in ET.parse(out).getroot().iter(f"{{{ns['d']}}}data_reader")}
    policy = {name: r.find("d:historyMemoryPolicy", ns).text for name, r in readers.items()}
    # every other reader keeps what rmw_fastrtps sets by itself; the features' readers free each sample
    assert policy == {"v2vlc_reader": "PREALLOCATED_WITH_REALLOC", "/cav_2/feature": "DYNAMIC",
                      "/cav_7/feature": "DYNAMIC"}
    assert readers["v2vlc_reader"].get("is_default_profile") == "true"
    bad = tmp_path / "bad.xml"
    bad.write_text("<dds/>")
    with pytest.raises(ValueError, match="not a Fast DDS profiles file"):
        rosenv.run_fastdds_profile(bad, ["/x"], tmp_path / "o.xml")
