"""Foundation: the `v2vlc` console script works from the venv with no environment set up."""

from __future__ import annotations

import os
import subprocess

from v2vlc_core import rosenv


def test_v2vlc_help_runs_from_the_venv():
    layout = rosenv.find_layout()
    exe = layout.venv / "bin" / "v2vlc"
    assert exe.is_file(), f"{exe} missing: run make setup"
    env = {"PATH": "/usr/bin:/bin", "HOME": os.environ.get("HOME", "/tmp"), "LANG": "C.UTF-8"}
    proc = subprocess.run([str(exe), "--help"], env=env, cwd="/", capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("usage: v2vlc")
    assert "Cooperative" in proc.stdout or "cooperative" in proc.stdout
