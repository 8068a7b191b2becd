"""Detector: documented shapes, box coding, target assignment, losses, decode."""

import math

import numpy as np
import torch

from v2vlc_core.channel.offline import channel_step
from v2vlc_core.config import config_from_dict, load_config
from v2vlc_core.models.detector import CooperativeDetector
from v2vlc_core.models.head.anchors import decode_boxes, encode_boxes, make_anchors
from v2vlc_core.models.head.decode import decode_predictions
from v2vlc_core.models.head.loss import assign_targets, sigmoid_focal_loss, smooth_l1_box_loss


def _random_batch(cfg, agents=2, pillars=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    h, w = cfg.pillars.grid_size
    t = cfg.pillars.max_points_per_pillar
    coords = []
    for a in range(agents):
        lin = torch.randperm(h * w, generator=g)[:pillars]
        coords.append(torch.stack([torch.full_like(lin, a), lin // w, lin % w], 1))
    coords = torch.cat(coords)
    n = coords.shape[0]
    return {"voxels": torch.rand(n, t, 4, generator=g), "num_points": torch.randint(1, t + 1, (n,), generator=g),
            "coords": coords, "record_len": torch.tensor([agents]),
            "gt_boxes": torch.zeros(1, 0, 7), "gt_mask": torch.zeros(1, 0, dtype=torch.bool)}


def _shapes(name):
    torch.manual_seed(0)  # test-side only: weight initialisation
    cfg = load_config(name)
    model = CooperativeDetector(cfg).eval()
    batch = _random_batch(cfg)
    with torch.no_grad():
        out = model(batch)
    return cfg, out


def test_paper_scale_forward_shapes():
    cfg, out = _shapes("paper_base")
    assert cfg.feature_shape == (256, 50, 176)
    assert out["clean"].shape == (2, 256, 50, 176)
    assert out["cls"].shape == (1, 2, 50, 176)
    assert out["reg"].shape == (1, 14, 50, 176)
    assert bool((out["clean"] >= 0).all())  # after the shrink header's ReLU


def test_cpu_scale_forward_shapes():
    cfg, out = _shapes("cpu_none")
    c, h, w = cfg.feature_shape  # the CPU family's numbers may change; the layout may not
    assert out["clean"].shape == (2, c, h, w)
    assert out["cls"].shape == (1, 2, h, w) and out["reg"].shape == (1, 14, h, w)


def test_v2vam_lcrn_forward_lossy_passes_uncertainty():
    torch.manual_seed(0)  # test-side only: weight initialisation
    cfg = load_config("cpu_v2vam_lcrn")
    assert cfg.fusion.uncertainty and cfg.lcrn.uncertainty
    model = CooperativeDetector(cfg).eval()
    batch = _random_batch(cfg, agents=2, pillars=32)
    seen = {}
    fusion_forward = model.fusion.forward

    def spy(features, record_len, uncertainty=None):
        seen["u"] = uncertainty
        return fusion_forward(features, record_len, uncertainty=uncertainty)

    model.fusion.forward = spy
    with torch.no_grad():
        out = model(batch, channel=channel_step(cfg, "lossy", p=0.5, generator=torch.Generator().manual_seed(0)))
    assert seen["u"] is out["log_scale"]  # LCRN's log-scale reaches the fusion as uncertainty
    model.fusion.forward = fusion_forward
    with torch.no_grad():
        plain = model(batch, channel=channel_step(cfg))
    c, h, w = cfg.feature_shape
    assert out["cls"].shape == (1, 2, h, w) and out["log_scale"].shape == (1, 1, h, w)
    assert out["p_used"].tolist() == [0.0, 0.5]
    assert torch.equal(out["received"][0], out["clean"][0])
    assert not torch.equal(out["received"][1], out["clean"][1])
    assert torch.equal(plain["received"], plain["clean"])


def test_box_encode_decode_round_trip():
    g = torch.Generator().manual_seed(0)
    anchors = make_anchors((3, 4), [-8, -6, -3, 8, 6, 1], [1, 1, 4], 4, [3.9, 1.6, 1.56], [0, 90], -1.0)
    anchors = anchors.reshape(-1, 7).double()
    assert anchors.shape == (24, 7)
    # cell (iy=0, ix=0) centre: x_min + 0.5 * 4, y_min + 0.5 * 4; second anchor turned 90 deg
    torch.testing.assert_close(anchors[1], torch.tensor([-6, -4, -1, 3.9, 1.6, 1.56, math.pi / 2]).double())
    n = anchors.shape[0]
    boxes = torch.cat([torch.rand(n, 3, generator=g, dtype=torch.float64) * 10 - 5,
                       torch.rand(n, 3, generator=g, dtype=torch.float64) * 4 + 0.5,
                       torch.rand(n, 1, generator=g, dtype=torch.float64) * 2 * math.pi - math.pi], 1)
    back = decode_boxes(encode_boxes(boxes, anchors), anchors)
    torch.testing.assert_close(back, boxes)
    code = encode_boxes(boxes[:1], anchors[:1])[0]
    diag = math.hypot(3.9, 1.6)
    torch.testing.assert_close(code[0], (boxes[0, 0] - anchors[0, 0]) / diag)
    torch.testing.assert_close(code[3], torch.log(boxes[0, 3] / 3.9))
    wrapped = decode_boxes(torch.tensor([[0, 0, 0, 0, 0, 0, 4.0]]), anchors[:1].float())
    assert -math.pi <= float(wrapped[0, 6]) < math.pi
    torch.testing.assert_close(wrapped[0, 6], torch.tensor(4.0 - 2 * math.pi))


def test_target_assignment_hand_case():
    a = lambda x: [x, 0.0, -1.0, 4.0, 2.0, 1.5, 0.0]  # noqa: E731
    anchors = torch.tensor([a(0.0), a(1.0), a(0.5), a(20.0)])
    # GT0 exactly on anchor 0; anchor 1 overlaps it 6/10 = 0.6 (not > 0.6, not < 0.45: ignored);
    # anchor 2: 7/9 = 0.78 positive; GT1 at x = 22.5 overlaps anchor 3 by 3/13 = 0.23 only, but
    # anchor 3 is its best anchor, so it is positive (matched to GT1); GT2 is padding.
    gt = torch.tensor([[a(0.0), a(22.5), a(50.0)]])
    mask = torch.tensor([[True, True, False]])
    labels, targets = assign_targets(anchors, gt, mask, pos_iou=0.6, neg_iou=0.45)
    assert labels.tolist() == [[1, -1, 1, 1]]
    torch.testing.assert_close(targets[0, 0], torch.zeros(7))
    torch.testing.assert_close(targets[0, 3, 0], torch.tensor(2.5 / math.sqrt(20.0)))
    torch.testing.assert_close(targets[0, 2, 0], torch.tensor(-0.5 / math.sqrt(20.0)))
    far = torch.tensor([[a(200.0)]])
    labels, _ = assign_targets(anchors, far, torch.tensor([[True]]), 0.6, 0.45)
    assert labels.tolist() == [[0, 0, 0, 0]]  # no overlap at all: all negative, nothing forced


def test_focal_loss_hand_computed():
    logits = torch.tensor([[0.0, 2.0, -1.0], [1.0, 1.0, 1.0]])
    labels = torch.tensor([[1, 0, -1], [-1, -1, -1]])
    p = 1 / (1 + math.exp(-2.0))
    s0 = 0.25 * 0.5**2 * math.log(2) + 0.75 * p**2 * -math.log(1 - p)  # one positive
    expected = (s0 / 1 + 0.0 / 1) / 2  # sample 2: all ignored, normaliser clamps to 1
    torch.testing.assert_close(sigmoid_focal_loss(logits, labels), torch.tensor(expected))


def test_smooth_l1_sin_difference():
    t = torch.tensor([[[0.1, -0.2, 0.0, 0.1, 0.0, 0.0, 0.3]]])
    lab = torch.tensor([[1]])
    assert float(smooth_l1_box_loss(t.clone(), t, lab)) == 0.0
    flipped = t.clone()
    flipped[..., 6] += math.pi  # yaw vs yaw + pi: same BEV rectangle, no penalty
    assert float(smooth_l1_box_loss(flipped, t, lab)) < 1e-10
    off = t.clone()
    off[..., 0] += 1.0  # |d| = 1 > beta: d - beta / 2
    torch.testing.assert_close(smooth_l1_box_loss(off, t, lab), torch.tensor(1 - 0.5 / 9))
    assert float(smooth_l1_box_loss(off, t, torch.tensor([[0]]))) == 0.0  # negatives carry no box loss


def test_decode_threshold_nms_and_max_boxes():
    anchors = make_anchors((1, 3), [0, 0, -3, 12, 4, 1], [1, 1, 4], 4, [3.9, 1.6, 1.56], [0, 90], -1.0)
    anchors = anchors.reshape(-1, 7)
    cls = torch.tensor([[5.0, 3.0, -5.0], [4.0, 2.0, -9.0]]).view(1, 2, 1, 3)  # [anchor, iy, ix]
    reg = torch.zeros(1, 14, 1, 3)
    (boxes, scores), = decode_predictions(cls, reg, anchors, 0.2, 0.15, 100)
    # cell 0: yaw 0 (5.0) suppresses its 90 deg twin (4.0, IoU 0.29 > 0.15); cell 1: 3.0 and 2.0
    # likewise; cell 2 below threshold
    logits = torch.tensor([5.0, 3.0])
    np.testing.assert_allclose(scores, torch.sigmoid(logits).numpy(), rtol=1e-6)
    assert boxes.shape == (2, 7) and boxes.dtype == np.float32
    np.testing.assert_allclose(boxes[:, 0], [2.0, 6.0])
    (b1, _), = decode_predictions(cls, reg, anchors, 0.2, 0.15, 1)
    assert b1.shape == (1, 7)


def test_detector_loss_parts_with_lcrn():
    torch.manual_seed(0)  # test-side only: weight initialisation
    raw = load_config("cpu_avefuse_lcrn").to_dict()  # a cheap fusion, LCRN with its scale head on
    raw["lcrn"]["uncertainty"] = True
    cfg = config_from_dict(raw, where="test")
    model = CooperativeDetector(cfg)
    batch = _random_batch(cfg, agents=2, pillars=32)
    batch["gt_boxes"] = torch.tensor([[[5.0, 3.0, -1.0, 4.0, 1.8, 1.5, 0.2]]])
    batch["gt_mask"] = torch.tensor([[True]])
    out = model(batch, channel=channel_step(cfg, "lossy", generator=torch.Generator().manual_seed(0)))
    c, h, w = cfg.feature_shape
    assert out["repaired"].shape == (1, c, h, w) and out["log_scale"].shape == (1, 1, h, w)
    assert torch.equal(out["received"][0], out["clean"][0])  # ego never corrupted
    total, parts = model.loss(out, batch)
    assert set(parts) >= {"cls", "reg", "repair", "total"}
    expect = cfg.loss.det_weight * (parts["cls"] + 2.0 * parts["reg"]) + cfg.loss.repair_weight * parts["repair"]
    torch.testing.assert_close(total, expect)
    assert float(parts["repair"].detach()) > 0
    total.backward()
    assert model.lcrn.scale_head.weight.grad is not None
    ego_only = _random_batch(cfg, agents=1, pillars=16)
    t2, p2 = model.loss(model(ego_only), ego_only)
    assert float(p2["repair"]) == 0.0 and torch.isfinite(t2)
