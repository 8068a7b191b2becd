"""`v2vlc topic list/echo` against a topic published by another process in another domain."""

import subprocess
import sys

import pytest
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
        for line in ("sender_id: 5", "shape: [4, 6, 8]", "dtype: float32", "codec: raw", "bytes: 768",
                     "missing_ranges: 0 (0 bytes)"):
            assert line in out.stdout, out.stdout
        assert "data:" not in out.stdout
    finally:
        procs.stop()
