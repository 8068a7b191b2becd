"""Training targets and losses of the anchor head (pure functions; anchors and codes: ``models.head.anchors``).

Target assignment (SECOND/OpenCOOD rule) on the axis-aligned "nearest BEV" IoU: an anchor is
positive when its best IoU with a ground-truth box is > ``pos_iou``, and every GT's best anchor
is positive as well (so small or odd-yaw cars still get one); negative when its best IoU is
< ``neg_iou`` and it is not positive; ignored otherwise.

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

import torch
from torch import nn

from ...geometry.iou import nearest_bev_iou
from .anchors import encode_boxes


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
