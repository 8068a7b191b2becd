"""Anchor head: anchors, target assignment, box coding, losses (pure functions) and decoding.

Layout. The feature grid is (H, W) with cell (iy, ix) centred at
``x = x_min + (ix + 0.5) * vx * stride``, ``y = y_min + (iy + 0.5) * vy * stride`` (metres, ego
LiDAR frame). Every cell holds ``n_a = len(anchor_yaws_deg)`` anchors ``[x, y, anchor_z, l, w, h,
yaw]``. Flattened anchor index = ``(iy * W + ix) * n_a + a``; the head's ``cls`` is
(B, n_a, H, W) and ``reg`` is (B, 7 * n_a, H, W) with channel ``a * 7 + k``, so
``cls.permute(0, 2, 3, 1).reshape(B, -1)`` and ``reg.permute(0, 2, 3, 1).reshape(B, -1, 7)``
line up with the flattened anchors.

Target assignment (SECOND/OpenCOOD rule) on the axis-aligned "nearest BEV" IoU: an anchor is
positive when its best IoU with a ground-truth box is > ``pos_iou``, and every GT's best anchor
is positive as well (so small or odd-yaw cars still get one); negative when its best IoU is
< ``neg_iou`` and it is not positive; ignored otherwise.

Box coding (residuals w.r.t. the anchor): ``dx = (x - xa) / d``, ``dy = (y - ya) / d`` with
``d = sqrt(la^2 + wa^2)``, ``dz = (z - za) / ha``, ``log(l / la)``, ``log(w / wa)``,
``log(h / ha)``, ``dyaw = yaw - yaw_a``.

Direction. The regression loss uses the sin-difference trick on the yaw channel: the pair
``(sin p cos t, cos p sin t)`` is compared instead of ``(p, t)``, whose difference is
``sin(p - t)``; it is 0 for p = t and for p = t + pi. The head therefore cannot tell a car's
front from its back. For rotated-BEV IoU (the paper's metric) a box and its pi-rotated twin are
the same rectangle, so this does not matter; no direction classifier is used (as the OPV2V
PointPillars setting). Decoded yaws are wrapped to [-pi, pi).

Losses (per sample normalised by that sample's number of positives, at least 1, then averaged
over the batch, as OpenCOOD's point_pillar_loss): sigmoid focal loss (alpha 0.25, gamma 2) over
positives and negatives; weighted smooth-L1 (beta 1/9) over positives, summed over the 7 codes.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from ..geometry.iou import nearest_bev_iou, nms_bev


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


def assign_targets(anchors: torch.Tensor, gt_boxes: torch.Tensor, gt_mask: torch.Tensor,
                   pos_iou: float, neg_iou: float):
    """Labels and regression targets for every anchor of every sample.

    Args:
        anchors: (N, 7) flattened anchors.
        gt_boxes: (B, M, 7); gt_mask: (B, M) bool (padding rows False).
    Returns:
        labels (B, N) int64: 1 positive, 0 negative, -1 ignored;
        reg_targets (B, N, 7) float32: codes of the matched GT (zeros where not positive).
    """
    b = gt_boxes.shape[0]
    n = anchors.shape[0]
    labels = torch.zeros((b, n), dtype=torch.long, device=anchors.device)
    targets = torch.zeros((b, n, 7), dtype=anchors.dtype, device=anchors.device)
    for i in range(b):  # a loop over samples (few), never over anchors or boxes
        gt = gt_boxes[i][gt_mask[i]].to(anchors.device, anchors.dtype)
        if gt.shape[0] == 0:
            continue
        iou = nearest_bev_iou(anchors, gt)  # (N, M)
        best_iou, best_gt = iou.max(dim=1)
        pos = best_iou > pos_iou
        # each GT's best anchor is positive too, matched to that GT
        gt_best_iou, gt_best_anchor = iou.max(dim=0)
        has = gt_best_iou > 0
        forced = gt_best_anchor[has]
        best_gt = best_gt.clone()
        best_gt[forced] = torch.nonzero(has).reshape(-1)
        pos[forced] = True
        neg = (best_iou < neg_iou) & ~pos
        lab = torch.full((n,), -1, dtype=torch.long, device=anchors.device)
        lab[neg] = 0
        lab[pos] = 1
        labels[i] = lab
        idx = torch.nonzero(pos).reshape(-1)
        targets[i, idx] = encode_boxes(gt[best_gt[idx]], anchors[idx])
    return labels, targets


def sigmoid_focal_loss(logits: torch.Tensor, labels: torch.Tensor, alpha: float = 0.25,
                       gamma: float = 2.0) -> torch.Tensor:
    """Focal loss (B, N) logits vs labels {1, 0, -1 ignored}: sum over anchors of each sample
    divided by its number of positives (>= 1), averaged over the batch."""
    target = (labels == 1).to(logits.dtype)
    valid = (labels >= 0).to(logits.dtype)
    p = torch.sigmoid(logits)
    ce = nn.functional.binary_cross_entropy_with_logits(logits, target, reduction="none")
    p_t = p * target + (1 - p) * (1 - target)
    a_t = alpha * target + (1 - alpha) * (1 - target)
    loss = a_t * (1 - p_t) ** gamma * ce * valid
    n_pos = (labels == 1).sum(dim=1).clamp(min=1).to(logits.dtype)
    return (loss.sum(dim=1) / n_pos).mean()


def sin_difference(pred: torch.Tensor, target: torch.Tensor):
    """Replace the yaw codes (last index 6) by sin(p)cos(t) and cos(p)sin(t): their difference
    is sin(p - t), insensitive to a pi flip (see module docstring)."""
    ps, pc = torch.sin(pred[..., 6:7]), torch.cos(pred[..., 6:7])
    ts, tc = torch.sin(target[..., 6:7]), torch.cos(target[..., 6:7])
    return (torch.cat([pred[..., :6], ps * tc], dim=-1),
            torch.cat([target[..., :6], pc * ts], dim=-1))


def smooth_l1_box_loss(pred: torch.Tensor, target: torch.Tensor, labels: torch.Tensor,
                       beta: float = 1.0 / 9.0) -> torch.Tensor:
    """Smooth-L1 of box codes (B, N, 7) on positives with the sin-difference yaw, summed over
    codes, per sample divided by its number of positives (>= 1), averaged over the batch."""
    p, t = sin_difference(pred, target)
    d = torch.abs(p - t)
    sl1 = torch.where(d < beta, 0.5 * d * d / beta, d - 0.5 * beta)
    pos = (labels == 1).to(pred.dtype)
    n_pos = pos.sum(dim=1).clamp(min=1)
    return ((sl1.sum(dim=-1) * pos).sum(dim=1) / n_pos).mean()


def flatten_outputs(cls: torch.Tensor, reg: torch.Tensor):
    """(B, n_a, H, W), (B, 7 n_a, H, W) -> logits (B, N), codes (B, N, 7) in anchor order."""
    b = cls.shape[0]
    return cls.permute(0, 2, 3, 1).reshape(b, -1), reg.permute(0, 2, 3, 1).reshape(b, -1, 7)


def decode_predictions(cls: torch.Tensor, reg: torch.Tensor, anchors: torch.Tensor,
                       score_threshold: float, nms_iou: float, max_boxes: int,
                       pre_nms_max: int = 1000):
    """Boxes and scores per sample: sigmoid > score_threshold, top ``pre_nms_max`` by score
    (bounds the NMS cost of an untrained head), rotated-BEV NMS, at most ``max_boxes``.

    Returns a list of (boxes (K, 7) float32 numpy, scores (K,) float32 numpy), best first.
    """
    logits, codes = flatten_outputs(cls.detach(), reg.detach())
    scores = torch.sigmoid(logits.float())
    out = []
    for i in range(scores.shape[0]):
        s = scores[i]
        keep = torch.nonzero(s > score_threshold).reshape(-1)
        if keep.numel() > pre_nms_max:
            keep = keep[torch.topk(s[keep], pre_nms_max).indices]
        if keep.numel() == 0:
            out.append((np.zeros((0, 7), np.float32), np.zeros(0, np.float32)))
            continue
        boxes = decode_boxes(codes[i, keep].float(), anchors[keep].to(codes.device).float())
        b_np = boxes.cpu().numpy().astype(np.float64)
        s_np = s[keep].cpu().numpy().astype(np.float64)
        kept = nms_bev(b_np, s_np, nms_iou, max_boxes=max_boxes)
        out.append((b_np[kept].astype(np.float32), s_np[kept].astype(np.float32)))
    return out
