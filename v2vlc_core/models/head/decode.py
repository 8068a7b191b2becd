"""Decoding: head outputs -> boxes and scores per sample (score threshold, top-k, box decoding,
rotated-BEV NMS). The NMS itself is geometry (``geometry.iou.nms_bev``, exact rotated IoU); this
is the one place the detector calls it."""

from __future__ import annotations

import numpy as np
import torch

from ...geometry.iou import nms_bev
from .anchors import decode_boxes, flatten_outputs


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
