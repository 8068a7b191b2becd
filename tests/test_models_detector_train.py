"""A short training run on a tiny synthetic scene lowers the detection loss clearly."""

import numpy as np
import torch

from v2vlc_core.config import config_from_dict, load_config
from v2vlc_core.data.batch import make_batch
from v2vlc_core.geometry.boxes import box_corners_bev
from v2vlc_core.geometry.iou import rotated_iou_bev
from v2vlc_core.models.detector import CooperativeDetector

BOXES = np.array([[10.0, 5.0, -1.0, 4.2, 1.8, 1.5, 0.2],
                  [-15.0, -8.0, -1.0, 4.0, 1.7, 1.6, 1.5],
                  [25.0, -3.0, -1.0, 4.5, 1.9, 1.5, -0.4]], np.float32)


def _scene(rng):
    """Ground plane (z = -1.9) plus points on the four sides and the top of each box."""
    ground = np.c_[rng.uniform(-34, 34, 3000), rng.uniform(-18, 18, 3000), np.full(3000, -1.9)]
    parts = [ground]
    for b in BOXES:
        c = box_corners_bev(b[None])[0]
        for k in range(4):  # side faces
            s = rng.uniform(0, 1, (150, 1))
            xy = c[k] + s * (c[(k + 1) % 4] - c[k])
            z = rng.uniform(b[2] - b[5] / 2, b[2] + b[5] / 2, (150, 1))
            parts.append(np.c_[xy, z])
        u, v = rng.uniform(0, 1, (200, 1)), rng.uniform(0, 1, (200, 1))
        top = c[0] + u * (c[1] - c[0]) + v * (c[3] - c[0])
        parts.append(np.c_[top, np.full((200, 1), b[2] + b[5] / 2)])
    xyz = np.concatenate(parts)
    return np.c_[xyz, rng.uniform(0, 1, len(xyz))].astype(np.float32)


def test_short_training_lowers_loss():
    torch.manual_seed(0)  # test-side only: weight initialisation
    # the CPU-scale family's numbers on a smaller crop (half the cells): keeps the test fast
    raw = load_config("cpu_none").to_dict()
    raw["pillars"]["lidar_range"] = [-28.8, -14.4, -3.0, 28.8, 14.4, 1.0]  # whole 0.6 m voxels, stride-8 divisible
    raw["data"]["eval_range"] = [-28.8, -14.4, 28.8, 14.4]
    cfg = config_from_dict(raw, where="test")
    rng = np.random.default_rng(0)
    batch = make_batch([[_scene(rng)]], [BOXES], cfg, train=True, rng=rng)
    model = CooperativeDetector(cfg).train()
    opt = torch.optim.Adam(model.parameters(), lr=2e-3)
    losses = []
    for _ in range(40):
        total, parts = model.loss(model(batch), batch)
        opt.zero_grad()
        total.backward()
        opt.step()
        losses.append(float(total.detach()))
    assert all(np.isfinite(losses))
    assert losses[-1] < 0.7 * losses[0], losses
    # the overfitted model finds the three cars (BN kept in batch-statistics mode: same frame)
    with torch.no_grad():
        (boxes, scores), = model.decode(model(batch))
    assert len(boxes) >= 3
    iou = rotated_iou_bev(boxes[:3], BOXES)
    assert (iou.max(axis=0) > 0.5).all(), (boxes, scores)
