"""Training on a frozen shared encoder (train.freeze_encoder), the cosine schedule and config
overrides: the cached features equal a fresh encoding, the encoder stays fixed while fusion and
head train, and `v2vlc train --seed/--init-from/--freeze-encoder` land in the checkpoint's config."""

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from v2vlc_core.checkpoint import read_checkpoint
from v2vlc_core.config import load_config, with_overrides
from v2vlc_core.data.dataset import Collate, CoopDataset
from v2vlc_core.errors import ConfigError
from v2vlc_core.models.detector import seeded_detector
from v2vlc_core.train.frozen_features import FrozenFeatures
from v2vlc_core.train.trainer import cosine_factor, lr_schedule
from v2vlc_core.twin import LidarConfig, generate_split

REPO = Path(__file__).resolve().parents[1]
NONE_CKPT = REPO / "v2vlc_core/checkpoints/cpu_none__ideal.pt"


@pytest.fixture(scope="module")
def tiny_train(tmp_path_factory):
    root = tmp_path_factory.mktemp("frozen")
    generate_split(root, "train", n_scenes=1, n_frames=3, seed=4, n_cavs=2,
                   lidar=LidarConfig(channels=8, azimuth_resolution=0.8))
    return root / "train"


def test_overrides_are_validated_and_leave_the_source_alone():
    cfg = load_config("cpu_v2vam")
    new = with_overrides(cfg, {"train": {"seed": 3, "schedule": "cosine"}})
    assert (new.train.seed, new.train.schedule) == (3, "cosine")
    assert (cfg.train.seed, cfg.train.schedule) == (0, "step")
    with pytest.raises(ConfigError, match="freeze_encoder"):
        with_overrides(cfg, {"train": {"freeze_encoder": True}})  # nothing to keep fixed
    with pytest.raises(ConfigError, match="schedule"):
        with_overrides(cfg, {"train": {"schedule": "linear"}})


def test_cosine_schedule_warms_up_then_decays_to_the_floor():
    n, warm, floor = 10, 2, 0.01
    f = [cosine_factor(e, n, warm, floor) for e in range(n)]
    assert f[0] < f[1] < f[2] == pytest.approx(1.0)
    assert all(a >= b for a, b in zip(f[2:], f[3:]))
    assert f[-1] == pytest.approx(floor)
    assert cosine_factor(0, 1, 0, floor) == pytest.approx(1.0)  # a one-epoch run trains at the base rate
    # the optimiser sees the same factors epoch by epoch
    tc = with_overrides(load_config("cpu_none"), {"train": {"schedule": "cosine", "warmup_epochs": warm}}).train
    opt = torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=0.5)
    sched = lr_schedule(opt, tc, n)
    seen = []
    for _ in range(n):
        seen.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert seen == pytest.approx([0.5 * cosine_factor(e, n, warm, tc.lr_min_ratio) for e in range(n)])
    assert math.isclose(seen[-1], 0.5 * tc.lr_min_ratio)


def test_cached_features_equal_a_fresh_encoding(tiny_train):
    cfg = load_config("cpu_v2vam")
    model = seeded_detector(cfg, 0).eval()
    ds = CoopDataset(tiny_train, cfg, train=True, cache=False)
    cache = FrozenFeatures.encode(model, ds, "cpu", progress=False)
    assert len(cache) == len(ds) == 3
    batch = cache.batch([2, 0])
    collate = Collate(cfg, train=True, seed=cfg.train.seed)
    with torch.no_grad():
        fresh = [model.encode_batch(collate([ds[i]])) for i in (2, 0)]
    assert torch.equal(batch["clean"], torch.cat(fresh))
    assert batch["record_len"].tolist() == [f.shape[0] for f in fresh]
    for row, i in enumerate((2, 0)):
        gt = collate([ds[i]])["gt_boxes"][0]
        assert torch.equal(batch["gt_boxes"][row][batch["gt_mask"][row]], gt[: int(batch["gt_mask"][row].sum())])
    # an epoch visits every frame once, in an order the generator decides
    order = [i for b in cache.epoch(2, torch.Generator().manual_seed(1)).batches for i in b]
    assert sorted(order) == [0, 1, 2]
    assert len(cache.epoch(2, torch.Generator().manual_seed(1))) == 2


def _cli(*args):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-m", "v2vlc_core.cli.main", *map(str, args)], capture_output=True,
                          text=True, env=env, cwd=REPO, timeout=600)


def test_frozen_training_keeps_the_encoder_and_trains_the_rest(tiny_train, tmp_path):
    run = tmp_path / "run"
    res = _cli("train", "cpu_v2vam", "--scheme", "lossy", "--data", tiny_train, "--out", run, "--epochs", "2",
               "--seed", "5", "--init-from", NONE_CKPT, "--freeze-encoder")
    assert res.returncode == 0, res.stderr[-3000:]
    state = read_checkpoint(run / "last.pt")
    tc = state["config"]["train"]
    assert (tc["seed"], tc["freeze_encoder"], tc["init_from"]) == (5, True, str(NONE_CKPT))
    source = read_checkpoint(NONE_CKPT)["model"]
    encoder = [k for k in state["model"] if k.split(".")[0] in ("vfe", "scatter", "backbone", "shrink")]
    assert encoder and all(torch.equal(state["model"][k], source[k]) for k in encoder)
    # the head started from the pretrained one and moved; the fusion has weights of its own
    assert not torch.equal(state["model"]["anchor_head.cls.weight"], source["anchor_head.cls.weight"])
    assert any(k.startswith("fusion.") for k in state["model"])
    assert [e["epoch"] for e in state["history"]["epochs"]] == [1, 2]


@pytest.mark.parametrize("text, mode, p, per", [
    ("lossy", "lossy", None, None), ("ch_lossy:p=0.3", "ch_lossy", 0.3, None), ("packet", "packet", None, None),
    ("packet:per=0.1,mtu=1200", "packet", None, 0.1), ("ideal", "ideal", None, None)])
def test_training_channel_text(text, mode, p, per):
    from v2vlc_core.channel.spec import parse_train_channel
    got_mode, got_p, packet = parse_train_channel(text)
    assert (got_mode, got_p) == (mode, p)
    assert (packet.per, packet.mtu) == (per, 1200) if per is not None else packet is None


@pytest.mark.parametrize("text, message", [("ideal:p=0.3", "do not apply"), ("lossy:per=0.1", "'per'"),
                                           ("lossy:p=2", "p"), ("packet:delay_ms=5", "delay_ms"), ("nope", "mode")])
def test_training_channel_text_refused(text, message):
    from v2vlc_core.channel.spec import ChannelConfigError, parse_train_channel
    with pytest.raises(ChannelConfigError, match=message):
        parse_train_channel(text)
    with pytest.raises(ConfigError, match=message):
        with_overrides(load_config("cpu_v2vam"), {"channel": {"train_channel": text}})


def test_a_fixed_training_p_is_what_the_channel_applies():
    from v2vlc_core.channel.offline import channel_step
    from v2vlc_core.train.trainer import training_channel
    cfg = with_overrides(load_config("cpu_v2vam"), {"channel": {"train_channel": "lossy:p=0.3"}})
    mode, p, packet = training_channel(cfg, "lossy")
    assert training_channel(cfg, "ideal") == ("ideal", None, None)  # Scheme I ignores it
    step = channel_step(cfg, mode, p=p, generator=torch.Generator().manual_seed(0), packet=packet)
    out = step(torch.rand(5, 4, 6, 6), torch.tensor([3, 2]))
    assert out["p_used"].tolist() == pytest.approx([0.0, 0.3, 0.3, 0.0, 0.3])


def test_train_cli_channel_syntax(tiny_train, tmp_path):
    run = tmp_path / "run"
    res = _cli("train", "cpu_v2vam", "--channel", "lossy:p=0.3", "--data", tiny_train, "--out", run, "--epochs", "1")
    assert res.returncode == 0, res.stderr[-3000:]
    state = read_checkpoint(run / "last.pt")
    assert state["scheme"] == "lossy" and state["config"]["channel"]["train_channel"] == "lossy:p=0.3"
    bad = _cli("train", "cpu_v2vam", "--scheme", "ideal", "--channel", "lossy", "--data", tiny_train, "--out", run)
    assert bad.returncode == 2 and "contradicts --channel lossy" in bad.stderr
    none = _cli("train", "cpu_v2vam", "--data", tiny_train, "--out", run)
    assert none.returncode == 2 and "give --scheme" in none.stderr


def test_resume_accepts_a_checkpoint_written_before_a_schema_key_was_added(tiny_train, tmp_path):
    from v2vlc_core.checkpoint import write_checkpoint
    run = tmp_path / "run"
    args = ("train", "cpu_none", "--scheme", "ideal", "--data", tiny_train, "--out", run)
    assert _cli(*args, "--epochs", "1").returncode == 0
    state = read_checkpoint(run / "last.pt")
    del state["config"]["channel"]["train_channel"]   # as written by an older version
    write_checkpoint(run / "last.pt", state)
    res = _cli(*args, "--epochs", "2")
    assert res.returncode == 0 and "resumed" in res.stdout + res.stderr, res.stderr[-2000:]


def test_the_encoded_split_is_kept_on_disk_and_keyed_by_what_it_depends_on(tiny_train, tmp_path):
    from v2vlc_core.train.frozen_features import encoder_key
    cfg = load_config("cpu_v2vam")
    model = seeded_detector(cfg, 0).eval()
    ds = CoopDataset(tiny_train, cfg, train=True, cache=False)
    first = FrozenFeatures.cached(model, ds, "cpu", tmp_path, progress=False)
    (path,) = tmp_path.glob("*.pt")
    mtime = path.stat().st_mtime_ns
    again = FrozenFeatures.cached(model, ds, "cpu", tmp_path, progress=False)
    assert path.stat().st_mtime_ns == mtime   # read, not encoded again
    assert all(torch.equal(a, b) for a, b in zip(first.features, again.features))
    assert all(torch.equal(a, b) for a, b in zip(first.gt_boxes, again.gt_boxes))
    key = encoder_key(model, ds)
    other_seed = seeded_detector(with_overrides(cfg, {"train": {"seed": 1}}), 0)
    other_seed.load_state_dict(model.state_dict())
    assert encoder_key(other_seed, ds) != key   # the pillar subset's seed
    with torch.no_grad():
        model.backbone.blocks[0][1].weight.add_(1.0)
    assert encoder_key(model, ds) != key
    path.write_bytes(b"not a tensor file")   # a broken file is encoded again
    assert len(FrozenFeatures.cached(seeded_detector(cfg, 0).eval(), ds, "cpu", tmp_path, progress=False)) == 3


V2VAM_CKPT = REPO / "v2vlc_core/checkpoints/cpu_v2vam__ideal.pt"


def test_trainable_names_are_checked():
    cfg = load_config("cpu_v2vam_elcrn_keep")
    with pytest.raises(ConfigError, match="trainable"):
        with_overrides(cfg, {"train": {"trainable": "lcrn"}})  # a list, not a string
    with pytest.raises(ConfigError, match="trainable"):
        with_overrides(load_config("cpu_v2vam"), {"train": {"trainable": ["fusion"]}})  # nothing to keep fixed
    model = seeded_detector(cfg, 0)
    with pytest.raises(ConfigError, match="'fusion.no_such_weight'"):
        model.train_only(["lcrn", "fusion.no_such_weight"])
    # a prefix stops at a dot: "fusion.inter" names no parameter (the module is fusion.inter_att)
    with pytest.raises(ConfigError, match="'fusion.inter'"):
        model.train_only(["fusion.inter"])


def test_trainable_trains_only_what_it_names(tiny_train, tmp_path):
    """The keep variant: repair, uncertainty scale and null logits move; every other tensor of the
    Scheme I V2VAM it starts from - weights and batch-norm statistics - stays bit-exact."""
    from v2vlc_core.train.trainer import train

    cfg = with_overrides(load_config("cpu_v2vam_elcrn_keep"), {"train": {"init_from": str(V2VAM_CKPT), "seed": 1}})
    train(cfg, "lossy", tiny_train, tmp_path / "run", epochs=1, progress=False, log=lambda *_: None)
    state = read_checkpoint(tmp_path / "run" / "last.pt")["model"]
    source = read_checkpoint(V2VAM_CKPT)["model"]
    kept = [k for k in source if k in state]
    assert any(k.startswith("fusion.out_norm.running") for k in kept) and any(k.startswith("anchor_head") for k in kept)
    assert all(torch.equal(state[k], source[k]) for k in kept), [k for k in kept if not torch.equal(state[k], source[k])]
    assert float(state["fusion.inter_att.blocks.0.null_logit"]) != 0.0  # started at 0, trained
    fresh = seeded_detector(cfg, 1).state_dict()  # the repair has no Scheme I weights: its seeded init moved
    assert not torch.equal(state["lcrn.fill_head.weight"], fresh["lcrn.fill_head.weight"])
