"""Element-aware LCRN (ours): the repair formula, kept elements pass exactly, the exported
uncertainty is -log of the intact share, old kernel-LCRN state dicts still load, a short fit
learns to find the lost elements, and the detector's loss adds the lost-mask BCE."""

import torch
from model_util import tiny_model

from v2vlc_core.channel.corruption import lossy
from v2vlc_core.channel.offline import channel_step
from v2vlc_core.config import config_from_dict, load_config
from v2vlc_core.models.detector import CooperativeDetector
from v2vlc_core.models.repair.lcrn import LCRN, ElementLCRN, apply_kernels, lost_mask_bce


def _build(seed, *args, **kwargs):
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return ElementLCRN(*args, **kwargs)


def _clean(n, c, h, w, seed):
    """ReLU features with exact zeros, like the shared tensor (half its elements are 0)."""
    g = torch.Generator().manual_seed(seed)
    return torch.relu(torch.randn(n, c, h, w, generator=g))


def test_repair_formula_and_uncertainty():
    net = _build(0, 6, kernel_size=3, base_channels=4, levels=2, stages=2)
    x = _clean(2, 6, 5, 7, seed=1) * 3
    with torch.no_grad():
        parts = net.repair_parts(x)
        own = torch.stack([x, x / x.amax(dim=(1, 2, 3), keepdim=True), torch.log(x.clamp_min(1e-3)),
                           (x == 0).to(x.dtype)], 2)
        logits1, _ = net.stages[0](x, own)
        kept1 = torch.sigmoid(logits1)
        logits2, h = net.stages[1](torch.cat([kept1 * x, kept1], 1), own)  # stage 2 sees the cleaned input
        kept = torch.sigmoid(logits2)
        fill = torch.relu(apply_kernels(kept * x, net.kernel_head(h), 3) + net.fill_head(h))
    torch.testing.assert_close(parts["kept"], kept)
    torch.testing.assert_close(parts["repaired"], kept * x + (1 - kept) * fill)
    torch.testing.assert_close(parts["lost_logits_stages"][0], -logits1)
    assert parts["lost_logits"] is parts["lost_logits_stages"][-1]
    share = kept.mean(1, keepdim=True).clamp_min(net.min_kept_share)
    torch.testing.assert_close(parts["log_scale"], -torch.log(share))
    assert float(parts["log_scale"].min()) >= 0.0
    repaired, log_scale = net(x)
    torch.testing.assert_close(repaired, parts["repaired"])
    empty, empty_scale = net(torch.zeros(0, 6, 5, 7))
    assert empty.shape == (0, 6, 5, 7) and empty_scale.shape == (0, 1, 5, 7)


def test_confident_kept_elements_pass_and_lost_ones_are_filled():
    net = _build(0, 4, kernel_size=3, base_channels=4, levels=1, stages=1)
    x = _clean(1, 4, 6, 6, seed=2) + 0.5
    lost = torch.zeros_like(x, dtype=torch.bool)
    lost[0, 1, 2, 3] = True
    with torch.no_grad():  # a kept head that knows the mask exactly (huge logits)
        last = net.stages[-1].kept_head[2]
        last.weight.zero_()
        last.bias.fill_(30.0)
        parts = net.repair_parts(x)
        assert torch.allclose(parts["repaired"], x, atol=1e-6)  # everything kept: passes through
        last.bias.fill_(-30.0)
        parts = net.repair_parts(x)  # everything lost: the mean of kept neighbours (none) -> 0
        assert float(parts["repaired"].abs().max()) < 1e-6
        assert torch.allclose(parts["log_scale"], torch.full_like(parts["log_scale"], -torch.log(torch.tensor(1e-3))))
    right = torch.where(lost, 30.0, -30.0)
    assert lost_mask_bce(right, lost) < 1e-6  # confident and right: ~0 loss
    assert lost_mask_bce(-right, lost) > 20.0  # confident and wrong: large


def test_short_fit_finds_lost_elements():
    net = _build(0, 8, kernel_size=3, base_channels=4, levels=1, stages=1)
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    g = torch.Generator().manual_seed(3)

    def features(seed):
        x = _clean(4, 8, 8, 8, seed=seed)
        x[:, 0, 0, 0] = 8.0  # the map's maximum far above its typical values, as the shared feature's
        return x

    for step in range(100):
        clean = features(100 + step)
        received, mask = lossy(clean, torch.rand(4, generator=g), "auto", g, return_mask=True)
        parts = net.repair_parts(received)
        bce = sum(lost_mask_bce(logits, mask) for logits in parts["lost_logits_stages"])
        loss = bce + (parts["repaired"] - clean).abs().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    clean = features(999)
    received, mask = lossy(clean, 0.3, "auto", g, return_mask=True)
    with torch.no_grad():
        parts = net.repair_parts(received)
    accuracy = float(((parts["lost_logits"] > 0) == mask).float().mean())
    assert accuracy > 0.82  # "nothing lost" scores 0.7 at p = 0.3 (measured: 0.86 after 100 steps)
    err_repaired = float((parts["repaired"] - clean).abs().mean())
    err_received = float((received - clean).abs().mean())
    assert err_repaired < 0.4 * err_received  # (measured: 0.27)


def test_kernel_lcrn_loads_state_dicts_written_before_the_trunk_module():
    net = LCRN(4, kernel_size=3, base_channels=4, levels=2)
    old = {k.replace("trunk.", "", 1): v for k, v in net.state_dict().items()}
    assert any(k.startswith("enc.") for k in old)
    fresh = LCRN(4, kernel_size=3, base_channels=4, levels=2)
    fresh.load_state_dict(old)
    for k, v in net.state_dict().items():
        assert torch.equal(fresh.state_dict()[k], v)


def test_detector_loss_adds_the_lost_mask_bce():
    raw = load_config("cpu_v2vam_elcrn").to_dict()
    raw["train"]["init_from"] = ""
    for key in ("num_filters", "num_upsample_filters"):
        raw["backbone"][key] = [8, 8, 8]
    raw["backbone"].update(vfe_filters=8, shrink_channels=8)
    raw["lcrn"]["base_channels"] = 4
    cfg = config_from_dict(raw, where="test")
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        model = CooperativeDetector(cfg)
    c, h, w = cfg.feature_shape
    clean = _clean(3, c, h, w, seed=4)
    out = model.forward_features(clean, torch.tensor([3]),
                                 channel_step(cfg, "lossy", 0.5, torch.Generator().manual_seed(0)))
    assert out["lost_mask"].shape == clean.shape and not out["lost_mask"][0].any()
    batch = {"gt_boxes": torch.zeros(1, 1, 7), "gt_mask": torch.zeros(1, 1, dtype=torch.bool)}
    total, parts = model.loss(out, batch)
    stages = out["lost_logits_stages"]
    expect_bce = sum(lost_mask_bce(logits, out["lost_mask"][1:]) for logits in stages) / len(stages)
    torch.testing.assert_close(parts["mask"], expect_bce)
    lc = cfg.loss
    torch.testing.assert_close(total, lc.det_weight * parts["det"] + lc.repair_weight * parts["repair"]
                               + lc.mask_weight * parts["mask"])


def test_capacity_matched_control_never_sees_a_cav():
    model, cfg = tiny_model("cpu_v2vam_elcrn_ego")
    assert not cfg.fusion.cavs
    c, h, w = cfg.feature_shape
    clean = _clean(3, c, h, w, seed=5)
    with torch.no_grad():
        coop = model.forward_features(clean, torch.tensor([3]),
                                      channel_step(cfg, "lossy", 0.5, torch.Generator().manual_seed(0)))
        alone = model.forward_features(clean[:1], torch.tensor([1]), channel_step(cfg))
    assert torch.equal(coop["cls"], alone["cls"]) and torch.equal(coop["reg"], alone["reg"])
    assert int(coop["record_len"].sum()) == 1


def test_fully_lost_cavs_leave_the_ego_only_output():
    """With the null key and the intact-share gate, CAVs the repair calls entirely lost add
    (almost) nothing: the fused output is the model's own ego-only output."""
    model, cfg = tiny_model("cpu_v2vam_elcrn")
    c, h, w = cfg.feature_shape
    clean = _clean(3, c, h, w, seed=6)
    with torch.no_grad():
        model.lcrn.stages[-1].kept_head[2].weight.zero_()
        model.lcrn.stages[-1].kept_head[2].bias.fill_(-30.0)  # every CAV element called lost
        for block in model.fusion.inter_att.blocks:
            block.null_logit.fill_(20.0)
        model.fusion.inter_att.gammas.fill_(1.0)
        coop = model.forward_features(clean, torch.tensor([3]),
                                      channel_step(cfg, "lossy", 1.0, torch.Generator().manual_seed(0)))
        alone = model.forward_features(clean[:1], torch.tensor([1]), channel_step(cfg))
    torch.testing.assert_close(coop["cls"], alone["cls"], atol=1e-4, rtol=0)


def test_cavs_judged_almost_all_lost_are_not_fused_offline_or_live():
    from runtime_util import fuse_frame

    from v2vlc_core.runtime.ego import EgoProcessor

    model, cfg = tiny_model("cpu_v2vam_elcrn", min_intact_share=0.2)
    c, h, w = cfg.feature_shape
    clean = _clean(3, c, h, w, seed=7)
    clean[2] += 50.0  # CAV 2 looks all lost to the repair below
    real = model.lcrn.repair_parts

    def judged(x, erased=None):  # the real repair, with kept = 0.01 for a map whose mean is huge
        parts = real(x, erased)
        lost = (x.mean(dim=(1, 2, 3)) > 20.0).view(-1, 1, 1, 1)
        kept = torch.where(lost, torch.full_like(parts["kept"], 0.01), parts["kept"])
        return parts | {"kept": kept, "log_scale": -torch.log(kept.mean(1, keepdim=True))}

    model.lcrn.repair_parts = judged
    with torch.no_grad():
        assert model.usable_cavs(model.repair_parts(clean[1:])["log_scale"]).tolist() == [True, False]
        both = model.forward_features(clean, torch.tensor([3]), channel_step(cfg))
        first = model.forward_features(clean[:2], torch.tensor([2]), channel_step(cfg))
        ego_alone = model.forward_features(clean[:1], torch.tensor([1]), channel_step(cfg))
        two = torch.cat([clean[:1], clean[2:], clean[:1], clean[1:2]])  # sample 1: ego + lost CAV; 2: ego + CAV
        batch = model.forward_features(two, torch.tensor([2, 2]), channel_step(cfg))
        live = fuse_frame(EgoProcessor(model, cfg), clean[:1], [("3", clean[1], None), ("7", clean[2], None)])
    torch.testing.assert_close(both["cls"], first["cls"])  # the lost CAV left out = fused without it
    torch.testing.assert_close(batch["cls"][0], ego_alone["cls"][0])  # its sample falls back to the ego
    torch.testing.assert_close(batch["cls"][1], first["cls"][0])
    assert live.fused_ids == ["3"]
    torch.testing.assert_close(torch.as_tensor(live.scores), torch.as_tensor(model.decode(first)[0][1]))


def test_init_from_copies_every_matching_tensor(tmp_path):
    import pytest

    from v2vlc_core.checkpoint import save_checkpoint
    from v2vlc_core.errors import ConfigError
    from v2vlc_core.train.trainer import init_weights_from

    source, source_cfg = tiny_model("cpu_v2vam_elcrn", uncertainty=False, null_key=False, min_intact_share=0.0)
    raw = source_cfg.to_dict()
    raw["lcrn"]["enabled"] = False  # a Scheme I V2VAM: no repair network
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(1)
        plain = CooperativeDetector(config_from_dict(raw, where="test"))
    save_checkpoint(tmp_path / "plain.pt", plain, plain.cfg, scheme="ideal", epoch=0, history={})
    target, _ = tiny_model("cpu_v2vam_elcrn")
    before = {k: v.clone() for k, v in target.state_dict().items()}
    loaded, kept = init_weights_from(target, tmp_path / "plain.pt")
    after = target.state_dict()
    assert loaded > 0 and kept > 0 and loaded + kept == len(after)
    for k, v in plain.state_dict().items():
        if k in after and after[k].shape == v.shape:
            assert torch.equal(after[k], v), k
    assert all(torch.equal(after[k], before[k]) for k in after if k.startswith("lcrn."))  # new: own init
    with pytest.raises(ConfigError, match="no checkpoint"):
        init_weights_from(target, tmp_path / "missing.pt")


def test_known_erasures_are_lost_for_sure():
    """With the receiver's erasures the element-aware LCRN calls them lost (kept ~0) in every
    stage and rebuilds them; an empty mask changes nothing; the BCE of a known erasure is ~0."""
    net = _build(0, 6, kernel_size=3, base_channels=4, levels=2, stages=2)
    x = _clean(2, 6, 8, 8, seed=2) * 3
    erased = torch.rand(x.shape, generator=torch.Generator().manual_seed(3)) < 0.3
    received = x.masked_fill(erased, 0.0)   # what the packet channel delivers: lost bytes are 0
    with torch.no_grad():
        known = net.repair_parts(received, erased)
        guessed = net.repair_parts(received)
        empty = net.repair_parts(received, torch.zeros_like(erased))
    assert (known["kept"][erased] < 1e-6).all()
    assert not torch.allclose(known["repaired"], guessed["repaired"])
    for key in ("repaired", "kept", "log_scale"):
        assert torch.equal(empty[key], guessed[key])
    for logits in known["lost_logits_stages"]:
        assert lost_mask_bce(logits[erased], erased[erased]) < 1e-6
    repaired, log_scale = net(received, erased)
    assert torch.equal(repaired, known["repaired"]) and torch.equal(log_scale, known["log_scale"])


def test_known_erasures_reach_the_repair_offline_and_live_only_with_the_option():
    from runtime_util import fuse_frame

    from v2vlc_core.channel.spec import ChannelSpec
    from v2vlc_core.runtime.ego import EgoProcessor

    for name, uses_mask in (("cpu_v2vam_elcrn_known", True), ("cpu_v2vam_elcrn", False)):
        model, cfg = tiny_model(name)
        assert cfg.lcrn.known_erasures == uses_mask
        c, h, w = cfg.feature_shape
        clean = _clean(3, c, h, w, seed=8)
        spec = ChannelSpec(mode="packet", per=0.3, mtu=400)
        with torch.no_grad():
            out = model.forward_features(clean, torch.tensor([3]),
                                         channel_step(cfg, "packet", generator=torch.Generator().manual_seed(1),
                                                      packet=spec))
            erased = out["erased"]
            assert torch.equal(erased, out["lost_mask"]) and erased[1:].any() and not erased[0].any()
            blind = model.fuse(out["received"], out["record_len"])[0]
            told = model.fuse(out["received"], out["record_len"], erased)[0]
            live = fuse_frame(EgoProcessor(model, cfg), out["received"][:1],
                              [("3", out["received"][1], ~erased[1]), ("7", out["received"][2], ~erased[2])])
        assert torch.allclose(blind, told) != uses_mask
        torch.testing.assert_close(model.head(told)[0], out["cls"])   # forward_features passes the mask
        torch.testing.assert_close(torch.as_tensor(live.scores), torch.as_tensor(model.decode(out)[0][1]))


def test_known_erasures_need_the_element_design():
    import pytest

    from v2vlc_core.errors import ConfigError

    raw = load_config("cpu_v2vam_lcrn").to_dict()
    raw["lcrn"]["known_erasures"] = True
    with pytest.raises(ConfigError, match="known_erasures"):
        config_from_dict(raw, where="test")
