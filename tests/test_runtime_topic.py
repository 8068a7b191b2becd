"""`v2vlc topic list/info/echo` against a topic published by another process in another domain."""

import subprocess
import sys

import pytest
import yaml
from runtime_util import ROOT, Procs, ros_env_or_skip, unique_domains

pytestmark = pytest.mark.ros


def test_topic_list_and_feature_echo_summary(tmp_path):
    (d,) = unique_domains(1)
    procs = Procs(tmp_path)
    try:
        procs.module("pub", "v2vlc_ros.feature_probe", d, params={
            "mode": "publish", "topic": "/cav_5/feature", "count": 0, "shape": "[4,6,8]",
            "sender_id": "'5'", "period": 0.2, "duration": 20.0})
        env = ros_env_or_skip(d)
        env.pop("ROS_DOMAIN_ID")   # --domain must be what selects the domain
        run = lambda *a: subprocess.run([sys.executable, "-m", "v2vlc_core.cli.main", "topic", *a],  # noqa: E731
                                        capture_output=True, text=True, timeout=25, cwd=ROOT, env=env)
        out = run("list", "-t", "--domain", str(d))
        assert out.returncode == 0, out.stderr
        assert "/cav_5/feature [v2vlc_msgs/msg/FeatureMap]" in out.stdout
        out = run("echo", "/cav_5/feature", "--count", "1", "--domain", str(d))
        assert out.returncode == 0, out.stderr
        summary = yaml.safe_load(out.stdout.split("---")[0])   # valid YAML
        assert summary["sender_id"] == "5" and summary["shape"] == [4, 6, 8] and summary["bytes"] == 768
        assert summary["codec"] == "raw" and summary["missing_ranges"]["count"] == 0 and "data" not in summary
        out = run("echo", "/cav_5/feature", "--count", "1", "--full", "--domain", str(d), "--field", "shape")
        assert out.returncode == 0 and yaml.safe_load(out.stdout.split("---")[0]) == [4, 6, 8], out.stderr
        full = run("echo", "/cav_5/feature", "--count", "1", "--full", "--full-length", "--domain", str(d))
        assert len(yaml.safe_load(full.stdout.split("---")[0])["data"]) == 768   # every element
        no_arr = yaml.safe_load(run("echo", "/cav_5/feature", "--count", "1", "--full", "--no-arr", "--domain",
                                    str(d)).stdout.split("---")[0])
        assert no_arr["data"] == "<sequence of 768 elements>" and no_arr["shape"] == "<sequence of 3 elements>"
        bad = run("echo", "/cav_5/feature", "--count", "1", "--field", "nope", "--domain", str(d))
        assert bad.returncode == 2 and "no 'nope' here" in bad.stderr
        info = run("info", "/cav_5/feature", "-v", "--domain", str(d))
        assert info.returncode == 0, info.stderr
        assert "Type: v2vlc_msgs/msg/FeatureMap" in info.stdout and "Publisher count: 1" in info.stdout
        assert "reliability RELIABLE" in info.stdout
    finally:
        procs.stop()
