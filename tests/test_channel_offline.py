"""The offline channel step between the detector's encode and fuse: the same corruption as
channel.corruption.corrupt_shared with the config's value range, draws in call order, the ego
untouched; a detector without a step sees its clean features; the seeded detector init."""

import pytest
import torch
from model_util import tiny_config

from v2vlc_core.channel.corruption import corrupt_shared
from v2vlc_core.channel.offline import channel_step
from v2vlc_core.config import config_from_dict, load_config
from v2vlc_core.errors import ConfigError
from v2vlc_core.models.detector import CooperativeDetector, seeded_detector


def _features(a=3, c=4, h=5, w=6, seed=0):
    return torch.rand(a, c, h, w, generator=torch.Generator().manual_seed(seed)) * 10.0


@pytest.mark.parametrize("value_range", ["auto", [0.0, 29.5]])
@pytest.mark.parametrize("mode,p", [("lossy", 0.4), ("ch_lossy", None), ("lossy", None)])
def test_step_is_corrupt_shared_with_the_config_range(value_range, mode, p):
    raw = load_config("cpu_v2vam_lcrn").to_dict()
    raw["channel"]["value_range"] = value_range
    cfg = config_from_dict(raw, where="test")
    feats, rl = _features(), torch.tensor([1, 2])
    step = channel_step(cfg, mode, p=p, generator=torch.Generator().manual_seed(3))
    g = torch.Generator().manual_seed(3)
    vr = value_range if value_range == "auto" else tuple(value_range)
    drawn = []
    for _ in range(2):  # the second call continues the same generator, as in training
        got = step(feats, rl)
        drawn.append(float(got["p_used"][2]))
        want = corrupt_shared(feats, rl, mode, p=p, value_range=vr, generator=g)
        assert set(got) == {"received", "p_used", "lost_mask"}
        for key, ref in zip(("received", "p_used", "lost_mask"), want):
            assert torch.equal(got[key], ref)
        assert torch.equal(got["received"][[0, 1]], feats[[0, 1]])  # both egos bit-identical
        assert float(got["p_used"][0]) == float(got["p_used"][1]) == 0.0 and float(got["p_used"][2]) > 0
    assert (drawn[0] != drawn[1]) == (p is None)  # p = None: a new p per CAV on every call


def test_ideal_step_and_bad_mode():
    cfg = load_config("cpu_none")
    feats, rl = _features(), torch.tensor([3])
    out = channel_step(cfg)(feats, rl)
    assert out["received"] is feats and not out["lost_mask"].any() and not out["p_used"].any()
    with pytest.raises(ConfigError, match="mode must be one of"):
        channel_step(cfg, "lossless", generator=torch.Generator())(feats, rl)


def test_detector_without_a_step_equals_the_ideal_step_and_rejects_a_mode_name():
    cfg = tiny_config()
    model = seeded_detector(cfg, 0).eval()
    c, h, w = cfg.feature_shape
    clean, rl = _features(3, c, h, w, seed=1), torch.tensor([3])
    with torch.no_grad():
        plain = model.forward_features(clean, rl)
        ideal = model.forward_features(clean, rl, channel_step(cfg))
        lossy = model.forward_features(clean, rl, channel_step(cfg, "lossy", 0.5, torch.Generator().manual_seed(0)))
    assert plain["received"] is clean and "p_used" not in plain
    assert torch.equal(plain["cls"], ideal["cls"]) and torch.equal(plain["reg"], ideal["reg"])
    assert lossy["p_used"].tolist() == [0.0, 0.5, 0.5] and not torch.equal(lossy["cls"], plain["cls"])
    with pytest.raises(ConfigError, match="channel step"):
        model.forward_features(clean, rl, "lossy")


def test_seeded_detector_is_the_seeded_init_and_keeps_the_global_rng():
    cfg = tiny_config("cpu_avefuse")
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(5)
        ref = CooperativeDetector(cfg).state_dict()
    before = torch.random.get_rng_state()
    got = seeded_detector(cfg, 5).state_dict()
    assert torch.equal(torch.random.get_rng_state(), before)
    assert list(got) == list(ref) and all(torch.equal(got[k], ref[k]) for k in ref)
    other = seeded_detector(cfg, 6).state_dict()
    assert not all(torch.equal(other[k], ref[k]) for k in ref)


def test_codec_round_trip_touches_the_cavs_only():
    from v2vlc_core.channel.offline import codec_round_trip

    g = torch.Generator().manual_seed(0)
    feats = torch.rand((5, 4, 6, 7), generator=g) * 3
    rl = torch.tensor([2, 3])
    assert codec_round_trip(feats, rl, "raw") is feats
    for codec, tol in (("fp16", 3 * 2.0 ** -11), ("int8", 3 / 255 / 2 + 1e-6)):
        out = codec_round_trip(feats, rl, codec)
        assert torch.equal(out[[0, 2]], feats[[0, 2]])                     # the egos bit-identical
        err = (out[[1, 3, 4]] - feats[[1, 3, 4]]).abs().max().item()
        assert 0 < err <= tol, (codec, err)
    with pytest.raises(Exception, match="codec"):
        codec_round_trip(feats, rl, "nope")


def test_packet_loss_offline_is_the_links_packet_channel():
    """The packet channel offline: nothing lost at per 0 (raw: bit-exact), every CAV lost at per 1,
    and in between the lost elements are the lost fragments' - zero, marked, the egos untouched;
    the same numpy seed gives the same losses."""
    import numpy as np

    from v2vlc_core.channel.offline import FEATURE_HEADER_BYTES, packet_loss
    from v2vlc_core.channel.packet import HEADER_SIZE
    from v2vlc_core.channel.spec import ChannelSpec

    g = torch.Generator().manual_seed(0)
    feats = torch.rand((3, 8, 16, 16), generator=g) + 0.5     # no exact zeros: a zero is a lost element
    rl = torch.tensor([3])
    out, share, lost = packet_loss(feats, rl, ChannelSpec(mode="packet", per=0.0), np.random.default_rng(0))
    assert torch.equal(out, feats) and not lost.any() and not share.any()
    out, share, lost = packet_loss(feats, rl, ChannelSpec(mode="packet", per=1.0), np.random.default_rng(0))
    assert torch.equal(out[0], feats[0]) and lost[1:].all() and not lost[0].any() and (out[1:] == 0).all()
    spec = ChannelSpec(mode="packet", per=0.05, mtu=300)
    runs = [packet_loss(feats, rl, spec, np.random.default_rng(s)) for s in (3, 3)]
    assert torch.equal(runs[0][0], runs[1][0]) and torch.equal(runs[0][2], runs[1][2])
    out, share, lost = runs[0]
    assert torch.equal(out[0], feats[0]) and not lost[0].any()
    for i in (1, 2):
        if lost[i].all():   # its header or trailer was among the lost fragments
            continue
        assert torch.equal(lost[i], out[i] == 0) and torch.equal(out[i][~lost[i]], feats[i][~lost[i]])
        flat = lost[i].reshape(-1).numpy()
        per_frag = (300 - HEADER_SIZE) // 4
        # lost elements come in runs of whole fragments (the first one after the header partly)
        runs_ = np.diff(np.r_[0, flat.astype(int), 0])
        lengths = np.nonzero(runs_ == -1)[0] - np.nonzero(runs_ == 1)[0]
        assert flat.any() == (share[i] > 0) and all(n <= 3 * per_frag for n in lengths)
    assert FEATURE_HEADER_BYTES > 0
    with pytest.raises(ValueError, match="zlib"):
        packet_loss(feats, rl, spec, np.random.default_rng(0), codec="zlib+raw")


def test_packet_loss_offline_with_the_sparse_codec_loses_whole_blocks():
    """sparse+int8 through the offline packet channel: at per 0 it is the int8 round trip; under
    loss every lost element belongs to a block a lost fragment touched, and the rest is intact."""
    import numpy as np

    from v2vlc_core.channel.codec import SPARSE_BLOCK
    from v2vlc_core.channel.offline import (
        FEATURE_HEADER_BYTES,
        codec_round_trip,
        feature_head_bytes,
        packet_loss,
    )
    from v2vlc_core.channel.spec import ChannelSpec

    g = torch.Generator().manual_seed(1)
    feats = torch.relu(torch.randn((3, 8, 31, 32), generator=g))   # half zeros; 7936 elements = 32 blocks
    rl = torch.tensor([3])
    want = codec_round_trip(feats, rl, "int8")
    out, share, lost = packet_loss(feats, rl, ChannelSpec(mode="packet", per=0.0), np.random.default_rng(0),
                                   codec="sparse+int8")
    assert torch.equal(out, want) and not lost.any()
    out, share, lost = packet_loss(feats, rl, ChannelSpec(mode="packet", per=0.1, mtu=400), np.random.default_rng(4),
                                   codec="sparse+int8")
    partial = [i for i in (1, 2) if lost[i].any() and not lost[i].all()]
    assert partial, "seeded: some CAV arrives with holes"
    for i in partial:
        blocks = lost[i].reshape(-1).reshape(-1, SPARSE_BLOCK)
        assert torch.equal(blocks.all(dim=1), blocks.any(dim=1))   # a block is lost whole or not at all
        assert torch.equal(out[i][~lost[i]], want[i][~lost[i]]) and not out[i][lost[i]].any()
    # the codec's parameters travel in the message's head: sparse's block counts make it longer
    assert feature_head_bytes({"codec": "raw"}) == FEATURE_HEADER_BYTES
    assert feature_head_bytes({"codec": "sparse+int8", "nnz": "A" * 200}) > FEATURE_HEADER_BYTES + 200


def test_mixed_training_step_sends_each_cav_through_lossy_or_the_packet_channel():
    """Scheme II on the mixed channel: each CAV row is exactly the packet channel's output or the
    Lossy one's (both seeded as when run alone), about train_packet_share of them packet; the
    receiver is told the erasures of packet rows only; egos untouched; the same seed repeats."""
    from v2vlc_core.config import config_from_dict
    from v2vlc_core.errors import ConfigError

    raw = tiny_config().to_dict()
    raw["channel"].update(train_mode="mixed", train_per_max=0.5, mtu=300, train_packet_share=0.5)
    cfg = config_from_dict(raw, where="test")
    feats = torch.rand((40, 4, 8, 8), generator=torch.Generator().manual_seed(1)) + 0.5
    rl = torch.tensor([4] * 10)
    egos = [0, 4, 8, 12, 16, 20, 24, 28, 32, 36]
    outs = [channel_step(cfg, "mixed", generator=torch.Generator().manual_seed(7))(feats, rl) for _ in range(2)]
    for key in ("received", "p_used", "lost_mask", "erased"):
        assert torch.equal(outs[0][key], outs[1][key]), key
    out = outs[0]
    assert torch.equal(out["received"][egos], feats[egos]) and not out["lost_mask"][egos].any()
    packet_rows = [i for i in range(40) if i not in egos and out["erased"][i].any()]
    lossy_rows = [i for i in range(40) if i not in egos and not out["erased"][i].any()
                  and out["lost_mask"][i].any()]
    assert 6 <= len(packet_rows) <= 24 and 6 <= len(lossy_rows) <= 24
    for i in packet_rows:   # a lost fragment zeroes its elements and the receiver knows which
        assert torch.equal(out["erased"][i], out["lost_mask"][i]) and not out["received"][i][out["erased"][i]].any()
    for i in lossy_rows:    # Lossy noise replaces elements by values in the feature's own range
        assert out["received"][i][out["lost_mask"][i]].min() >= feats[i].min() - 1e-6
        assert out["received"][i][out["lost_mask"][i]].ne(0).all()
    for bad in (0.0, 1.0):
        r = cfg.to_dict()
        r["channel"]["train_packet_share"] = bad
        with pytest.raises(ConfigError):
            config_from_dict(r, where="test")


def test_packet_training_step_draws_per_cav_and_repeats_with_the_seed():
    """Scheme II on the packet channel: per ~ U[0, train_per_max] per CAV from the step's generator
    (the same seed, the same losses), egos untouched; the config checks its keys."""
    from v2vlc_core.config import config_from_dict
    from v2vlc_core.errors import ConfigError

    cfg = tiny_config()
    raw = cfg.to_dict()
    raw["channel"].update(train_mode="packet", train_per_max=0.5, mtu=300)
    cfg = config_from_dict(raw, where="test")
    feats = torch.rand((3, 8, 16, 16), generator=torch.Generator().manual_seed(1)) + 0.5
    rl = torch.tensor([3])
    outs = [channel_step(cfg, "packet", generator=torch.Generator().manual_seed(7))(feats, rl) for _ in range(2)]
    assert torch.equal(outs[0]["received"], outs[1]["received"]) and torch.equal(outs[0]["lost_mask"], outs[1]["lost_mask"])
    assert torch.equal(outs[0]["received"][0], feats[0]) and outs[0]["p_used"][0] == 0
    assert outs[0]["lost_mask"][1:].any()
    for bad in ({"train_mode": "radio"}, {"train_per_max": 0.0}, {"mtu": 10}, {"train_ideal_unit": "agent"}):
        r = cfg.to_dict()
        r["channel"].update(bad)
        with pytest.raises(ConfigError):
            config_from_dict(r, where="test")


def test_packet_training_step_intact_per_frame():
    """The packet channel's training curriculum with ``ideal_unit="frame"``: the CAVs of a frame
    arrive intact together or not at all; "cav" is the default draw."""
    cfg = tiny_config()
    raw = cfg.to_dict()
    raw["channel"].update(train_mode="packet", train_per_max=0.5, mtu=300)
    from v2vlc_core.config import config_from_dict

    cfg = config_from_dict(raw, where="test")
    # 16 kB a CAV: about 55 fragments, so a CAV not drawn intact loses at least one w.h.p.
    feats = torch.rand((240, 16, 16, 16), generator=torch.Generator().manual_seed(1)) + 0.5
    rl = torch.tensor([4] * 60)

    def whole_frames_intact(**kw):
        out = channel_step(cfg, "packet", generator=torch.Generator().manual_seed(7), ideal_share=0.3, **kw)(feats, rl)
        return int((~out["lost_mask"].view(60, 4, -1)[:, 1:].any(2)).all(1).sum()), out["received"]

    n_default, received = whole_frames_intact()
    n_cav, received_cav = whole_frames_intact(ideal_unit="cav")
    n_frame, _ = whole_frames_intact(ideal_unit="frame")
    assert torch.equal(received, received_cav) and n_default == n_cav
    assert n_cav <= 6 and 10 <= n_frame <= 30   # 0.3^3 of 60 frames per CAV, 0.3 of them per frame


def test_mixed_training_step_intact_per_frame_covers_both_channels():
    """On the mixed channel with ``ideal_unit="frame"`` one draw per frame covers its rows of both
    channels: a frame drawn intact has every CAV exact (p 0, nothing lost or erased), about
    ideal_share of the frames; "cav" draws what it drew before this rule (the same as the default)."""
    from v2vlc_core.config import config_from_dict

    raw = tiny_config().to_dict()
    raw["channel"].update(train_mode="mixed", train_per_max=0.5, mtu=300, train_packet_share=0.5)
    cfg = config_from_dict(raw, where="test")
    feats = torch.rand((240, 16, 16, 16), generator=torch.Generator().manual_seed(1)) + 0.5
    rl = torch.tensor([4] * 60)

    def run(**kw):
        return channel_step(cfg, "mixed", generator=torch.Generator().manual_seed(7), ideal_share=0.3, **kw)(feats, rl)

    def intact_frames(out):
        lost = out["lost_mask"].view(60, 4, -1)[:, 1:].any(2)
        return (~lost).all(1)

    by_default, by_cav, by_frame = run(), run(ideal_unit="cav"), run(ideal_unit="frame")
    for key in ("received", "p_used", "lost_mask", "erased"):
        assert torch.equal(by_default[key], by_cav[key]), key
    whole = intact_frames(by_frame)
    # 0.3 of 60 frames; two draws, one per channel, left about 0.14 of them (7 with this seed)
    assert int(intact_frames(by_cav).sum()) <= 6 and 12 <= int(whole.sum()) <= 26
    rows = whole.repeat_interleave(4)
    assert torch.equal(by_frame["received"][rows], feats[rows])
    assert not by_frame["p_used"][rows].any() and not by_frame["erased"][rows].any()
    # the frames not drawn intact still take both channels
    cav_rows = torch.ones(60, 4, dtype=torch.bool)
    cav_rows[:, 0] = False
    damaged = (~rows) & cav_rows.view(-1)
    erased_rows = by_frame["erased"].view(240, -1).any(1)
    assert erased_rows[damaged].any() and (~erased_rows[damaged] & by_frame["lost_mask"].view(240, -1).any(1)[damaged]).any()


def test_the_reference_codes_lossy_repeats_its_draw_at_every_step():
    """``lossy_repeat`` (the authors' code re-seeds its channel on every call): consecutive training
    steps of one generator get the same p (one for all CAVs), the same mask and the same noise,
    where the paper's Lossy draws afresh; egos untouched; the config takes it as a training mode."""
    from v2vlc_core.channel.corruption import corrupt_shared
    from v2vlc_core.config import config_from_dict
    from v2vlc_core.errors import ConfigError

    raw = tiny_config().to_dict()
    raw["channel"].update(train_mode="lossy_repeat")
    cfg = config_from_dict(raw, where="test")
    feats = torch.rand((6, 4, 8, 8), generator=torch.Generator().manual_seed(1)) + 0.5
    rl = torch.tensor([3, 3])
    for mode, repeats in (("lossy_repeat", True), ("lossy", False)):
        step = channel_step(cfg, mode, generator=torch.Generator().manual_seed(7))
        first, second = step(feats, rl), step(feats, rl)
        assert torch.equal(first["received"][[0, 3]], feats[[0, 3]]) and first["lost_mask"][[1, 2, 4, 5]].any()
        assert torch.equal(first["lost_mask"], second["lost_mask"]) is repeats, mode
        assert torch.equal(first["received"], second["received"]) is repeats, mode
    cav_p = first["p_used"][[1, 2, 4, 5]]
    assert len(set(cav_p.tolist())) == 4   # the paper's: one p per CAV feature
    repeat = channel_step(cfg, "lossy_repeat", generator=torch.Generator().manual_seed(7))(feats, rl)
    assert len(set(repeat["p_used"][[1, 2, 4, 5]].tolist())) == 1 and 0 < float(repeat["p_used"][1]) < 1
    # a fixed p keeps its mask from frame to frame too, whatever the features and the channel seed
    masks = [corrupt_shared(f, rl, "lossy_repeat", p=0.3, generator=torch.Generator().manual_seed(s))[2]
             for f, s in ((feats, 0), (feats * 2, 5))]
    assert torch.equal(masks[0], masks[1])
    with pytest.raises(ConfigError, match="ideal_share"):
        corrupt_shared(feats, rl, "lossy_repeat", generator=torch.Generator(), ideal_share=0.5)
