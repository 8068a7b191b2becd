"""Bird's-eye-view IoU of `[x, y, z, l, w, h, yaw]` boxes, rotated NMS, and the "nearest BEV"
axis-aligned IoU used for anchor target assignment.

Rotated IoU is exact (up to float64 round-off): the intersection of two convex rectangles is the
convex polygon whose vertices are (a) the corners of each rectangle inside the other and (b) the
crossing points of their edges. Those (at most 24 candidate) points are computed for many pairs
at once with numpy, ordered by angle about their mean, and the area comes from the shoelace
formula. This gives the same polygon as a Sutherland-Hodgman clip, but vectorises over pairs.
Pairs whose circumscribed circles do not meet are skipped (IoU 0).
"""

from __future__ import annotations

import numpy as np
import torch

from v2vlc_core.errors import V2VLCError

from .boxes import as_boxes, box_corners_bev

_CHUNK = 20000  # pairs per vectorised batch (~24*2*8 B each -> a few MB)
_SPARSE_PAIRS_PER_BOX = 8  # NMS: precompute all candidate IoUs below this pair density
_EPS = 1e-9  # metres: a point this close to an edge counts as on it


class BoxShapeError(V2VLCError):
    """Boxes are not an (N, 7) finite array."""


def _as_boxes(b, name: str) -> np.ndarray:
    return as_boxes(b, f"iou: {name}", BoxShapeError)


def _cross(ax, ay, bx, by):
    return ax * by - ay * bx


def _inside(pts: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """pts (P,K,2) in convex CCW poly (P,4,2) -> (P,K) bool, boundary included (within _EPS)."""
    v = poly[:, None, :, :]  # (P,1,4,2)
    e = np.roll(poly, -1, axis=1) - poly  # (P,4,2)
    elen = np.maximum(np.linalg.norm(e, axis=-1), 1e-300)[:, None, :]
    d = pts[:, :, None, :] - v  # (P,K,4,2)
    side = _cross(e[:, None, :, 0], e[:, None, :, 1], d[..., 0], d[..., 1]) / elen
    return (side >= -_EPS).all(axis=-1)


def _intersection_area(ca: np.ndarray, cb: np.ndarray) -> np.ndarray:
    """Intersection area of convex CCW quads, pairwise: ca, cb (P,4,2) -> (P,)."""
    p = ca.shape[0]
    # edge-edge crossings: segment a_i + t*r_i and b_j + u*s_j
    r = np.roll(ca, -1, axis=1) - ca  # (P,4,2)
    s = np.roll(cb, -1, axis=1) - cb
    qp = cb[:, None, :, :] - ca[:, :, None, :]  # (P,4,4,2)
    rr = r[:, :, None, :]
    ss = s[:, None, :, :]
    denom = _cross(rr[..., 0], rr[..., 1], ss[..., 0], ss[..., 1])  # (P,4,4)
    ok = np.abs(denom) > 1e-12
    safe = np.where(ok, denom, 1.0)
    t = _cross(qp[..., 0], qp[..., 1], ss[..., 0], ss[..., 1]) / safe
    u = _cross(qp[..., 0], qp[..., 1], rr[..., 0], rr[..., 1]) / safe
    tol = 1e-12
    ok &= (t >= -tol) & (t <= 1 + tol) & (u >= -tol) & (u <= 1 + tol)
    xpts = (ca[:, :, None, :] + t[..., None] * rr).reshape(p, 16, 2)
    pts = np.concatenate([ca, cb, xpts], axis=1)  # (P,24,2)
    valid = np.concatenate([_inside(ca, cb), _inside(cb, ca), ok.reshape(p, 16)], axis=1)
    cnt = valid.sum(axis=1)
    w = valid[..., None].astype(np.float64)
    centre = (pts * w).sum(axis=1) / np.maximum(cnt, 1)[:, None]
    rel = pts - centre[:, None, :]
    ang = np.where(valid, np.arctan2(rel[..., 1], rel[..., 0]), np.inf)
    order = np.argsort(ang, axis=1, kind="stable")
    rel = np.take_along_axis(rel, order[..., None], axis=1)
    vs = np.take_along_axis(valid, order, axis=1)
    # invalid slots (sorted last) repeat the first vertex: zero-length edges add no area
    rel = np.where(vs[..., None], rel, rel[:, :1, :])
    nxt = np.roll(rel, -1, axis=1)
    area = 0.5 * np.abs(_cross(rel[..., 0], rel[..., 1], nxt[..., 0], nxt[..., 1]).sum(axis=1))
    area[cnt < 3] = 0.0
    return area


def _pair_iou(ca, cb, area_a, area_b) -> np.ndarray:
    out = np.empty(ca.shape[0], dtype=np.float64)
    for s in range(0, ca.shape[0], _CHUNK):
        e = s + _CHUNK
        inter = _intersection_area(ca[s:e], cb[s:e])
        union = area_a[s:e] + area_b[s:e] - inter
        # a zero-area box has no well-defined polygon: IoU 0 by definition
        good = (union > 0) & (area_a[s:e] > 0) & (area_b[s:e] > 0)
        out[s:e] = np.where(good, inter / np.where(good, union, 1.0), 0.0)
    return np.clip(out, 0.0, 1.0)


def _radius(b: np.ndarray) -> np.ndarray:
    return 0.5 * np.hypot(b[:, 3], b[:, 4])


def rotated_iou_bev(a, b) -> np.ndarray:
    """Exact rotated BEV IoU: a (N,7), b (M,7) -> (N, M) float64 in [0, 1].

    Only x, y, l, w, yaw are used. Degenerate boxes (zero area) have IoU 0 with everything.
    """
    a = _as_boxes(a, "a")
    b = _as_boxes(b, "b")
    out = np.zeros((a.shape[0], b.shape[0]), dtype=np.float64)
    if out.size == 0:
        return out
    dist = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])
    ii, jj = np.nonzero(dist < _radius(a)[:, None] + _radius(b)[None, :])
    if ii.size == 0:
        return out
    ca, cb = box_corners_bev(a), box_corners_bev(b)
    aa, ab = a[:, 3] * a[:, 4], b[:, 3] * b[:, 4]
    out[ii, jj] = _pair_iou(ca[ii], cb[jj], aa[ii], ab[jj])
    return out


def nms_bev(boxes, scores, iou_threshold: float, max_boxes: int | None = None) -> np.ndarray:
    """Greedy rotated-BEV NMS. Returns kept indices (int64) in descending score order.

    A box is suppressed by a kept higher-scoring box when their IoU is strictly greater than
    ``iou_threshold``. Equal scores keep input order (stable sort). ``max_boxes`` stops after
    that many boxes are kept.
    """
    boxes = _as_boxes(boxes, "boxes")
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    if scores.shape[0] != boxes.shape[0]:
        raise BoxShapeError(f"nms_bev: {boxes.shape[0]} boxes but {scores.shape[0]} scores")
    n = boxes.shape[0]
    limit = n if max_boxes is None else max(0, int(max_boxes))
    if n == 0 or limit == 0:
        return np.zeros(0, dtype=np.int64)
    order = np.argsort(-scores, kind="stable")
    b = boxes[order]
    corners = box_corners_bev(b)
    area = b[:, 3] * b[:, 4]
    rad = _radius(b)
    alive = np.ones(n, dtype=bool)
    keep = []
    dist = np.hypot(b[:, None, 0] - b[None, :, 0], b[:, None, 1] - b[None, :, 1])
    ii, jj = np.nonzero(np.triu(dist < rad[:, None] + rad[None, :], k=1))
    precomputed = ii.size <= _SPARSE_PAIRS_PER_BOX * n
    if precomputed:
        # sparse overlaps (a scene of separate objects): all candidate IoUs in one vectorised
        # pass; the greedy walk below then only reads per-box suppression lists
        ious = _pair_iou(corners[ii], corners[jj], area[ii], area[jj])
        hit = ious > iou_threshold
        ii, jj = ii[hit], jj[hit]  # still sorted by ii (row-major nonzero)
    # dense clusters: IoU only between each kept box and the boxes still alive near it
    starts = np.searchsorted(ii, np.arange(n + 1))
    for i in range(n):
        if not alive[i]:
            continue
        keep.append(order[i])
        if len(keep) >= limit:
            break
        rest = jj[starts[i]:starts[i + 1]]
        if not precomputed:
            rest = rest[alive[rest]]
            if rest.size == 0:
                continue
            ious = _pair_iou(np.broadcast_to(corners[i], (rest.size, 4, 2)), corners[rest],
                             np.full(rest.size, area[i]), area[rest])
            rest = rest[ious > iou_threshold]
        alive[rest] = False
    return np.asarray(keep, dtype=np.int64)


def _nearest_aabb(boxes: torch.Tensor) -> torch.Tensor:
    """(N,7) -> (N,4) [x1,y1,x2,y2]: the box turned to its nearest axis (SECOND-style)."""
    yaw = boxes[:, 6]
    r = torch.abs(yaw - torch.floor(yaw / torch.pi + 0.5) * torch.pi)  # |yaw| folded to [0, pi/2]
    swap = r > torch.pi / 4
    dx = torch.where(swap, boxes[:, 4], boxes[:, 3]) / 2
    dy = torch.where(swap, boxes[:, 3], boxes[:, 4]) / 2
    return torch.stack([boxes[:, 0] - dx, boxes[:, 1] - dy, boxes[:, 0] + dx, boxes[:, 1] + dy], dim=1)


def nearest_bev_iou(a, b):
    """Axis-aligned "nearest BEV" IoU for anchor assignment: a (N,7), b (M,7) -> (N, M).

    Each box is rotated to its nearest axis (yaw folded to [0, pi/2]; l and w swap when it is
    above pi/4), then the axis-aligned IoU is taken. Accepts torch tensors (result on the same
    device/dtype as ``a``) or numpy arrays (numpy float64 result).
    """
    is_np = not isinstance(a, torch.Tensor)
    ta = torch.as_tensor(np.asarray(a, dtype=np.float64) if is_np else a)
    tb = torch.as_tensor(np.asarray(b, dtype=np.float64)) if not isinstance(b, torch.Tensor) else b
    tb = tb.to(device=ta.device, dtype=ta.dtype)
    ta, tb = ta.reshape(-1, 7), tb.reshape(-1, 7)
    ba, bb = _nearest_aabb(ta), _nearest_aabb(tb)
    # x and y overlaps as separate (N, M) tensors: fewer temporaries than an (N, M, 2) stack
    iw = (torch.minimum(ba[:, 2:3], bb[None, :, 2]) - torch.maximum(ba[:, 0:1], bb[None, :, 0])).clamp_(min=0)
    ih = (torch.minimum(ba[:, 3:4], bb[None, :, 3]) - torch.maximum(ba[:, 1:2], bb[None, :, 1])).clamp_(min=0)
    inter = iw.mul_(ih)
    area_a = (ba[:, 2] - ba[:, 0]) * (ba[:, 3] - ba[:, 1])
    area_b = (bb[:, 2] - bb[:, 0]) * (bb[:, 3] - bb[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    iou = torch.where(union > 0, inter / union.clamp(min=torch.finfo(union.dtype).tiny), torch.zeros_like(inter))
    return iou.numpy() if is_np else iou
