"""Anchor head: the anchors of the feature grid, the 1x1-conv head and the box coding.

Layout. The feature grid is (H, W) with cell (iy, ix) centred at
``x = x_min + (ix + 0.5) * vx * stride``, ``y = y_min + (iy + 0.5) * vy * stride`` (metres, ego
LiDAR frame). Every cell holds ``n_a = len(anchor_yaws_deg)`` anchors ``[x, y, anchor_z, l, w, h,
yaw]``. Flattened anchor index = ``(iy * W + ix) * n_a + a``; the head's ``cls`` is
(B, n_a, H, W) and ``reg`` is (B, 7 * n_a, H, W) with channel ``a * 7 + k``, so
``cls.permute(0, 2, 3, 1).reshape(B, -1)`` and ``reg.permute(0, 2, 3, 1).reshape(B, -1, 7)``
line up with the flattened anchors.

Box coding (residuals w.r.t. the anchor): ``dx = (x - xa) / d``, ``dy = (y - ya) / d`` with
``d = sqrt(la^2 + wa^2)``, ``dz = (z - za) / ha``, ``log(l / la)``, ``log(w / wa)``,
``log(h / ha)``, ``dyaw = yaw - yaw_a``.

Training targets and losses: ``models.head.loss``; decoding + NMS: ``models.head.decode``.
"""

from __future__ import annotations

import math

import torch
from torch import nn


class AnchorHead(nn.Module):
    """1x1 convs: cls (B, n_a, H, W) logits, reg (B, 7 n_a, H, W) box codes.

    The classification bias starts at the logit of a 0.01 prior (focal-loss practice), so the
    first steps are not dominated by the many easy negatives.
    """

    def __init__(self, in_channels: int, num_anchors: int, prior: float = 0.01):
        super().__init__()
        self.num_anchors = num_anchors
        self.cls = nn.Conv2d(in_channels, num_anchors, 1)
        self.reg = nn.Conv2d(in_channels, 7 * num_anchors, 1)
        nn.init.constant_(self.cls.bias, -math.log((1 - prior) / prior))
        nn.init.normal_(self.reg.weight, std=0.001)
        nn.init.zeros_(self.reg.bias)

    def forward(self, x: torch.Tensor):
        return self.cls(x), self.reg(x)


def make_anchors(feature_hw, lidar_range, voxel_size, stride: int, anchor_size, anchor_yaws_deg,
                 anchor_z: float) -> torch.Tensor:
    """Anchors (H, W, n_a, 7) float32 at the cell centres of the feature grid (metres)."""
    h, w = int(feature_hw[0]), int(feature_hw[1])
    cx = float(voxel_size[0]) * stride
    cy = float(voxel_size[1]) * stride
    xs = float(lidar_range[0]) + (torch.arange(w, dtype=torch.float64) + 0.5) * cx
    ys = float(lidar_range[1]) + (torch.arange(h, dtype=torch.float64) + 0.5) * cy
    yaws = torch.tensor([math.radians(a) for a in anchor_yaws_deg], dtype=torch.float64)
    n_a = yaws.numel()
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    anchors = torch.zeros((h, w, n_a, 7), dtype=torch.float64)
    anchors[..., 0] = gx[..., None]
    anchors[..., 1] = gy[..., None]
    anchors[..., 2] = float(anchor_z)
    anchors[..., 3:6] = torch.tensor([float(v) for v in anchor_size], dtype=torch.float64)
    anchors[..., 6] = yaws
    return anchors.float()


def wrap_yaw(a: torch.Tensor) -> torch.Tensor:
    """Wrap angles to [-pi, pi)."""
    return torch.remainder(a + math.pi, 2 * math.pi) - math.pi


def encode_boxes(boxes: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    """Residual codes (..., 7) of boxes (..., 7) w.r.t. anchors (..., 7)."""
    diag = torch.sqrt(anchors[..., 3] ** 2 + anchors[..., 4] ** 2)
    return torch.stack([
        (boxes[..., 0] - anchors[..., 0]) / diag,
        (boxes[..., 1] - anchors[..., 1]) / diag,
        (boxes[..., 2] - anchors[..., 2]) / anchors[..., 5],
        torch.log(boxes[..., 3] / anchors[..., 3]),
        torch.log(boxes[..., 4] / anchors[..., 4]),
        torch.log(boxes[..., 5] / anchors[..., 5]),
        boxes[..., 6] - anchors[..., 6],
    ], dim=-1)


def decode_boxes(codes: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`encode_boxes`; the yaw is wrapped to [-pi, pi)."""
    diag = torch.sqrt(anchors[..., 3] ** 2 + anchors[..., 4] ** 2)
    return torch.stack([
        codes[..., 0] * diag + anchors[..., 0],
        codes[..., 1] * diag + anchors[..., 1],
        codes[..., 2] * anchors[..., 5] + anchors[..., 2],
        torch.exp(codes[..., 3]) * anchors[..., 3],
        torch.exp(codes[..., 4]) * anchors[..., 4],
        torch.exp(codes[..., 5]) * anchors[..., 5],
        wrap_yaw(codes[..., 6] + anchors[..., 6]),
    ], dim=-1)


def flatten_outputs(cls: torch.Tensor, reg: torch.Tensor):
    """(B, n_a, H, W), (B, 7 n_a, H, W) -> logits (B, N), codes (B, N, 7) in anchor order."""
    b = cls.shape[0]
    return cls.permute(0, 2, 3, 1).reshape(b, -1), reg.permute(0, 2, 3, 1).reshape(b, -1, 7)
