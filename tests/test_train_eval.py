"""Training and evaluation end to end on a tiny generated scene: the `v2vlc train` / `v2vlc eval`
commands, checkpoints that carry their config, resume, and DDP with two gloo processes."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from v2vlc_core.checkpoint import load_model, read_checkpoint, save_checkpoint, write_checkpoint
from v2vlc_core.config import load_config
from v2vlc_core.errors import CheckpointError
from v2vlc_core.twin import LidarConfig, generate_split

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny")
    lidar = LidarConfig(channels=8, azimuth_resolution=0.8)
    for split, seed in (("train", 1), ("validate", 2)):
        generate_split(root, split, n_scenes=1, n_frames=2, seed=seed, n_cavs=2, lidar=lidar)
    return root


def _cli(*args, env_extra=None):
    env = dict(os.environ, OMP_NUM_THREADS="1", **(env_extra or {}))
    return subprocess.run([sys.executable, "-m", "v2vlc_core.cli.main", *map(str, args)], capture_output=True,
                          text=True, env=env, cwd=REPO, timeout=600)


def test_train_resume_and_eval(tiny_data, tmp_path):
    run = tmp_path / "run"
    res = _cli("train", "cpu_v2vam_lcrn", "--scheme", "lossy", "--data", tiny_data / "train", "--val",
               tiny_data / "validate", "--out", run, "--epochs", "1")
    assert res.returncode == 0, res.stderr[-3000:]
    state = read_checkpoint(run / "last.pt")
    assert state["scheme"] == "lossy" and state["epoch"] == 0
    assert state["config"] == load_config("cpu_v2vam_lcrn").to_dict()
    lo, hi = state["feature_range"]
    assert 0.0 <= lo < hi  # shared features are post-ReLU
    hist = json.loads((run / "history.json").read_text())
    assert len(hist["epochs"]) == 1 and "val_ap_50" in hist["epochs"][0]

    # Resume: a second call with more epochs continues from epoch 2 instead of starting over.
    res = _cli("train", "cpu_v2vam_lcrn", "--scheme", "lossy", "--data", tiny_data / "train", "--out", run,
               "--epochs", "2")
    assert res.returncode == 0, res.stderr[-3000:]
    assert "resumed" in res.stdout + res.stderr
    hist = json.loads((run / "history.json").read_text())
    assert [e["epoch"] for e in hist["epochs"]] == [1, 2]
    # the training time counts both invocations' epochs, each with its validation
    assert hist["train_seconds"] == pytest.approx(sum(e["wall_seconds"] for e in hist["epochs"]), abs=0.2)
    assert all(e["wall_seconds"] >= e["seconds"] for e in hist["epochs"])
    # every checkpoint carries the feature range of its own weights (measured the trainer's way)
    from v2vlc_core.eval.evaluate import make_loader
    from v2vlc_core.train.trainer import measure_feature_range
    for name in ("last.pt", "best.pt"):
        model, cfg, state = load_model(run / name)
        loader = make_loader(tiny_data / "train", cfg, train=True, batch_size=cfg.train.batch_size)
        assert state["feature_range"] == measure_feature_range(model, loader, torch.device("cpu"))

    out_json, dump = tmp_path / "eval.json", tmp_path / "dets.json"
    res = _cli("eval", run / "last.pt", "--data", tiny_data / "validate", "--channel", "lossy", "--p", "0.5",
               "--seed", "3", "--json", out_json, "--dump-detections", dump)
    assert res.returncode == 0, res.stderr[-3000:]
    result = json.loads(out_json.read_text())
    for key in ("ap_30", "ap_50", "ap_70", "frames", "method", "scheme", "channel", "p"):
        assert key in result
    assert (result["method"], result["scheme"], result["channel"], result["p"], result["frames"]) == (
        "cpu_v2vam_lcrn", "lossy", "lossy", 0.5, 2)
    frames = json.loads(dump.read_text())
    assert len(frames) == 2
    for f in frames:
        assert {"scenario", "timestamp", "ego_id", "pred_boxes", "pred_scores", "gt_boxes"} <= set(f)
        assert all(len(b) == 7 for b in f["pred_boxes"] + f["gt_boxes"]) and len(f["gt_boxes"]) > 0
    # Same seed, same corruption, same numbers.
    _cli("eval", run / "last.pt", "--data", tiny_data / "validate", "--channel", "lossy", "--p", "0.5",
                "--seed", "3", "--json", tmp_path / "eval2.json")
    assert json.loads((tmp_path / "eval2.json").read_text())["ap_30"] == result["ap_30"]
    # the reference code's repeating draw ignores the channel seed: every seed, the same boxes
    repeats = []
    for seed in ("3", "4"):
        res = _cli("eval", run / "last.pt", "--data", tiny_data / "validate", "--channel", "lossy_repeat",
                   "--seed", seed, "--json", tmp_path / f"repeat{seed}.json", "--dump-detections",
                   tmp_path / f"repeat{seed}_dets.json")
        assert res.returncode == 0, res.stderr[-3000:]
        assert json.loads((tmp_path / f"repeat{seed}.json").read_text())["channel"] == "lossy_repeat"
        repeats.append(json.loads((tmp_path / f"repeat{seed}_dets.json").read_text()))
    assert repeats[0] == repeats[1]


def test_wrong_inputs_give_clear_errors(tiny_data, tmp_path):
    res = _cli("train", "cpu_nope", "--scheme", "lossy", "--data", tiny_data / "train", "--out", tmp_path / "r")
    assert res.returncode == 2 and "not found" in res.stderr and "Traceback" not in res.stderr
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    res = _cli("eval", bad, "--data", tiny_data / "validate")
    assert res.returncode == 2 and "bad.pt" in res.stderr and "Traceback" not in res.stderr
    res = _cli("eval", bad, "--data", tiny_data / "validate", "--channel", "lossy", "--p", "1.5")
    assert res.returncode == 2 and "--p" in res.stderr


def test_checkpoint_with_mismatched_weights_is_rejected(tmp_path):
    from v2vlc_core.models.detector import CooperativeDetector

    torch.manual_seed(0)
    model = CooperativeDetector(load_config("cpu_none"))
    path = tmp_path / "x.pt"
    save_checkpoint(path, model, load_config("cpu_v2vam_lcrn"))
    with pytest.raises(CheckpointError, match="do not match"):
        load_model(path)


def test_checkpoint_writes_are_atomic_and_plain(tmp_path, monkeypatch):
    from v2vlc_core.models.detector import seeded_detector

    cfg = load_config("cpu_none")
    path = tmp_path / "run" / "last.pt"
    save_checkpoint(path, seeded_detector(cfg, 0), cfg, epoch=0)
    state = read_checkpoint(path)
    state["feature_range"] = [0.0, 1.0]
    write_checkpoint(path, state)  # a read-modify-write round trip, as the trainer's feature range
    assert sorted(p.name for p in path.parent.iterdir()) == ["last.pt"]  # no .tmp left behind
    assert "config_obj" not in torch.load(path, weights_only=True)  # plain data only
    assert read_checkpoint(path)["feature_range"] == [0.0, 1.0]

    def crash(obj, f):
        Path(f).write_bytes(b"half")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", crash)
    with pytest.raises(OSError):
        write_checkpoint(path, state)
    assert read_checkpoint(path)["feature_range"] == [0.0, 1.0]  # the old file is intact


def test_ddp_two_gloo_processes(tiny_data, tmp_path):
    run = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", "29731",
           "-m", "v2vlc_core.cli.main", "train", "cpu_avefuse", "--scheme", "ideal", "--data",
           str(tiny_data / "train"), "--out", str(run), "--epochs", "1"]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=600,
                         env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert res.returncode == 0, res.stderr[-3000:]
    state = read_checkpoint(run / "last.pt")
    hist = state["history"]
    # Two frames split over two ranks with batch size 2: one step per rank.
    assert hist["epochs"][0]["steps"] == 1
    model, cfg, _ = load_model(run / "last.pt")
    assert cfg.name == "cpu_avefuse"


def test_overridden_run_length_keeps_the_schedule_shape():
    from v2vlc_core.train.trainer import lr_step_epochs

    assert lr_step_epochs(10, 14, 14) == 10  # the config's own length: its own step
    assert lr_step_epochs(10, 14, 6) == 4 and lr_step_epochs(10, 14, 28) == 20
    assert lr_step_epochs(10, 14, 1) == 1
