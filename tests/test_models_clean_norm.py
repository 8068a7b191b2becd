"""Clean-channel statistics in V2VAM's batch norm (fusion.clean_norm): until calibrated the model is
the plain one; calibrated, frames whose every CAV is judged intact use the clean statistics (the
average of their own per-frame statistics), all others the trained ones, offline and live alike;
`v2vlc train --epochs 0` takes an init checkpoint's weights as they are and only calibrates."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from model_util import tiny_model

from v2vlc_core.channel.offline import channel_step
from v2vlc_core.checkpoint import read_checkpoint
from v2vlc_core.config import load_config, with_overrides
from v2vlc_core.errors import ConfigError
from v2vlc_core.models.fusion.state_norm import ChannelStateNorm
from v2vlc_core.study.spec import spec_from_dict
from v2vlc_core.train.clean_norm import calibrate_clean_norm
from v2vlc_core.twin import LidarConfig, generate_split

REPO = Path(__file__).resolve().parents[1]
DEFAULT_CKPT = REPO / "v2vlc_core/checkpoints/cpu_v2vam_elcrn__lossy.pt"


def _clean(n, c, h, w, seed):
    g = torch.Generator().manual_seed(seed)
    return torch.relu(torch.randn(n, c, h, w, generator=g))


def _all_intact(model):
    """The tiny model's repair calls every element intact (predicted intact share 1), and its
    fusion's batch norm gets trained statistics other than the initial 0 / 1."""
    with torch.no_grad():
        model.lcrn.stages[-1].kept_head[2].weight.zero_()
        model.lcrn.stages[-1].kept_head[2].bias.fill_(30.0)
        model.fusion.out_norm.running_mean.normal_(0.0, 0.5)
        model.fusion.out_norm.running_var.uniform_(0.5, 2.0)


def test_the_norm_is_batch_norm_until_calibrated_and_in_training():
    torch.manual_seed(0)
    norm, plain = ChannelStateNorm(4), torch.nn.BatchNorm2d(4, eps=1e-3, momentum=0.01)
    plain.load_state_dict({k: v for k, v in norm.state_dict().items() if not k.startswith("clean_")})
    x, clean = torch.randn(3, 4, 5, 5), torch.tensor([True, False, True])
    norm.eval(), plain.eval()
    assert torch.equal(norm(x, clean), plain(x))  # not calibrated: the trained statistics for all
    norm.calibrating = True
    norm(x, clean)
    norm.calibrating = False
    assert int(norm.clean_frames) == 2   # only the clean rows were averaged, one frame each
    frames = x[clean].flatten(2)
    torch.testing.assert_close(norm.clean_mean, frames.mean(2).mean(0))
    torch.testing.assert_close(norm.clean_var, frames.var(2, unbiased=True).mean(0))
    out = norm(x, clean)
    assert torch.equal(out[1], plain(x)[1])    # a frame not judged clean: as before
    expected = torch.nn.functional.batch_norm(x, norm.clean_mean, norm.clean_var, norm.weight, norm.bias,
                                              False, 0.0, norm.eps)
    torch.testing.assert_close(out[clean], expected[clean])
    norm.train(), plain.train()
    assert torch.equal(norm(x, clean), plain(x))  # training normalises by the batch, as before


def test_clean_frames_needs_a_cav_and_every_cav_intact():
    model, _ = tiny_model("cpu_v2vam_elcrn", clean_norm=True, clean_norm_share=0.95)
    shares = torch.tensor([0.99, 0.97, 0.5, 0.96]).view(-1, 1, 1, 1).expand(-1, 1, 3, 3)
    record_len = torch.tensor([3, 1, 2, 2])   # samples: 2 intact CAVs / none / one half lost / one intact
    assert model.clean_frames(record_len, -torch.log(shares)).tolist() == [True, False, False, True]
    assert model.clean_frames(torch.tensor([1, 1]), None).tolist() == [False, False]
    # a known erasure (the packet channel's missing bytes) makes its CAV doubtful, whatever the repair says
    erased = torch.zeros(4, 2, 3, 3, dtype=torch.bool)
    erased[3, 1, 0, 0] = True
    assert model.clean_frames(record_len, -torch.log(shares), erased).tolist() == [True, False, False, False]


def test_uncalibrated_model_is_the_default_and_calibration_changes_only_clean_frames():
    plain, cfg = tiny_model("cpu_v2vam_elcrn")
    model, _ = tiny_model("cpu_v2vam_elcrn", clean_norm=True)
    model.load_state_dict(plain.state_dict(), strict=False)
    for m in (plain, model):
        _all_intact(m)
    model.fusion.out_norm.load_state_dict(plain.fusion.out_norm.state_dict(), strict=False)
    c, h, w = cfg.feature_shape
    feats = _clean(5, c, h, w, seed=3)
    rl = torch.tensor([3, 1, 1])   # sample 0: ego + 2 CAVs (judged intact); samples 1, 2: ego alone
    with torch.no_grad():
        before = model.forward_features(feats, rl, channel_step(cfg))
        assert torch.equal(before["cls"], plain.forward_features(feats, rl, channel_step(cfg))["cls"])
        counted = calibrate_clean_norm(model, [_clean(3, c, h, w, seed=s) for s in (10, 11)] + [feats[:1]])
        after = model.forward_features(feats, rl, channel_step(cfg))
    assert counted == 2   # the ego-only calibration frame is not clean: not averaged
    assert not torch.allclose(after["cls"][0], before["cls"][0])
    assert torch.equal(after["cls"][1:], before["cls"][1:])


def test_live_ego_uses_the_same_statistics_as_offline():
    from runtime_util import fuse_frame

    from v2vlc_core.runtime.ego import EgoProcessor

    model, cfg = tiny_model("cpu_v2vam_elcrn", clean_norm=True)
    _all_intact(model)
    c, h, w = cfg.feature_shape
    feats = _clean(3, c, h, w, seed=5)
    calibrate_clean_norm(model, [_clean(3, c, h, w, seed=s) for s in (20, 21, 22)])
    valid = torch.ones(c, h, w, dtype=torch.bool)
    valid[0, :2] = False   # bytes CAV 7 lost on the way (zeros, known to the receiver)
    holed = feats.clone()
    holed[2][~valid] = 0.0
    erased = torch.zeros(3, c, h, w, dtype=torch.bool)
    erased[2] = ~valid
    with torch.no_grad():
        offline = model.forward_features(feats, torch.tensor([3]), channel_step(cfg))
        live = fuse_frame(EgoProcessor(model, cfg), feats[:1], [("3", feats[1], None), ("7", feats[2], None)])
        fused_holed, _ = model.fuse(holed, torch.tensor([3]), erased)
        assert not model.clean_frames(torch.tensor([3]), model.repair(holed[1:])[1], erased[1:]).item()
        live_holed = fuse_frame(EgoProcessor(model, cfg), feats[:1], [("3", feats[1], None), ("7", feats[2], valid)])
        holed_out = model.head(fused_holed)
    torch.testing.assert_close(torch.as_tensor(live.scores), torch.as_tensor(model.decode(offline)[0][1]))
    want = model.decode({"cls": holed_out[0], "reg": holed_out[1]})[0][1]
    torch.testing.assert_close(torch.as_tensor(live_holed.scores), torch.as_tensor(want))


def test_config_and_spec_refuse_what_cannot_work(tmp_path):
    with pytest.raises(ConfigError, match="clean_norm"):
        with_overrides(load_config("cpu_v2vam_lcrn"), {"fusion": {"clean_norm": True}})  # no intact share
    with pytest.raises(ConfigError, match="clean_norm"):
        with_overrides(load_config("cpu_fcooper"), {"fusion": {"clean_norm": True}})
    with pytest.raises(ConfigError, match="clean_norm_share"):
        with_overrides(load_config("cpu_v2vam_elcrn_cleannorm"), {"fusion": {"clean_norm_share": 0.0}})
    raw = {"name": "t", "data": {"root": str(tmp_path), "seed": 0,
                                 "splits": {s: [1, 1] for s in ("train", "validate", "test", "test_heldout")}},
           "out": str(tmp_path / "o"), "records": str(tmp_path / "r"), "seeds": [0],
           "pretrain": {"config": "cpu_none"}, "fusion": {"epochs": 1, "init": "cpu_none__ideal"},
           "runs": [{"config": "cpu_v2vam_elcrn_cleannorm", "scheme": "lossy", "epochs": 0}]}
    assert [r.epochs for r in spec_from_dict(raw).runs if not r.pretrain] == [0]
    raw["runs"][0]["init"] = "none"
    with pytest.raises(ConfigError, match="epochs"):
        spec_from_dict(raw)


def test_the_report_takes_the_shipped_defaults_row_where_the_spec_has_it():
    from v2vlc_core.study.report import default_row
    from v2vlc_core.study.spec import load_spec

    assert default_row(load_spec("v3")) == "cpu_v2vam_elcrn_frame_known_mixed__lossy"
    assert default_row(load_spec("quick")) == "cpu_v2vam_elcrn__lossy"   # a spec without it: the weights' row


def test_train_zero_epochs_keeps_the_init_weights_and_calibrates(tmp_path):
    generate_split(tmp_path, "train", n_scenes=1, n_frames=3, seed=4, n_cavs=2,
                   lidar=LidarConfig(channels=8, azimuth_resolution=0.8))
    env = dict(os.environ, OMP_NUM_THREADS="1")

    def train(*extra):
        return subprocess.run([sys.executable, "-m", "v2vlc_core.cli.main", "train", "cpu_v2vam_elcrn_cleannorm",
                               "--scheme", "lossy", "--data", str(tmp_path / "train"), "--epochs", "0", *extra],
                              capture_output=True, text=True, env=env, cwd=REPO, timeout=600)

    res = train("--out", str(tmp_path / "run"), "--init-from", str(DEFAULT_CKPT), "--freeze-encoder",
                "--set", "fusion.clean_norm_share=0.5")
    assert res.returncode == 0, res.stderr[-3000:]
    source = read_checkpoint(DEFAULT_CKPT)["model"]
    for name in ("best.pt", "last.pt"):
        state = read_checkpoint(tmp_path / "run" / name)
        assert all(torch.equal(state["model"][k], v) for k, v in source.items())   # weights as they were
        assert int(state["model"]["fusion.out_norm.clean_frames"]) == 3   # every frame, two intact CAVs
        assert not torch.allclose(state["model"]["fusion.out_norm.clean_mean"], source["fusion.out_norm.running_mean"])
        assert state["history"]["epochs"] == [] and state["history"]["best_ap_50"] is None
    res = train("--out", str(tmp_path / "bare"), "--init-from", "")   # no init: nothing to take as it is
    assert res.returncode != 0 and "0 with train.init_from" in res.stderr
