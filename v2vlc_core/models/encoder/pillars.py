"""PointPillars encoder: PillarVFE (per-point features -> one vector per pillar) and the scatter
of pillar vectors onto the BEV canvas.

Point features (10-d, as PointPillars/OpenCOOD with absolute xyz): x, y, z, intensity, the
offset to the mean of the pillar's valid points (3), the offset to the pillar's geometric centre
(3; the z centre is the middle of the z range). Padded points never contribute: the linear layer
and BatchNorm run on the valid points only (so BN statistics are not diluted by padding zeros),
and the max over a pillar is taken over its valid points.
"""

from __future__ import annotations

import torch
from torch import nn

from ...errors import V2VLCError


class PillarInputError(V2VLCError):
    """Voxels / num_points / coords of a pillar batch are inconsistent."""


class PillarVFE(nn.Module):
    """One PFN layer: Linear(10 -> C, no bias) + BatchNorm1d + ReLU, then max over points (the
    ReLU is applied by the max's zero start, see ``forward``).

    Args:
        out_channels: C (``backbone.vfe_filters``).
        lidar_range, voxel_size: the pillar grid (for the pillar centres).
    """

    in_features = 10

    def __init__(self, out_channels: int, lidar_range, voxel_size):
        super().__init__()
        self.out_channels = out_channels
        self.linear = nn.Linear(self.in_features, out_channels, bias=False)
        self.norm = nn.BatchNorm1d(out_channels, eps=1e-3, momentum=0.01)
        r, v = [float(x) for x in lidar_range], [float(x) for x in voxel_size]
        self.register_buffer("origin", torch.tensor([r[0], r[1], (r[2] + r[5]) / 2]), persistent=False)
        self.register_buffer("cell", torch.tensor([v[0], v[1]]), persistent=False)

    def _valid_features(self, voxels: torch.Tensor, num_points: torch.Tensor, coords: torch.Tensor):
        """10-d features of the valid points only: ((n_valid, 10), pillar index (n_valid,), mask (P, T))."""
        p, t, _ = voxels.shape
        num = num_points.to(voxels.device).long()
        mask = torch.arange(t, device=voxels.device)[None, :] < num[:, None]
        pid = torch.nonzero(mask)[:, 0]
        pts = voxels[mask]  # (n_valid, 4), pillar-major order
        xyz = voxels[..., :3]
        # dense masked sum (cheap, deterministic on every device) for the pillar means
        mean = (xyz * mask.unsqueeze(-1).to(voxels.dtype)).sum(1) / num.clamp(min=1).to(voxels.dtype)[:, None]
        iy, ix = coords[:, -2].to(voxels.dtype), coords[:, -1].to(voxels.dtype)
        centre = torch.stack([self.origin[0] + (ix + 0.5) * self.cell[0],
                              self.origin[1] + (iy + 0.5) * self.cell[1],
                              self.origin[2].expand_as(ix)], dim=1)
        feats = torch.cat([pts, pts[:, :3] - mean[pid], pts[:, :3] - centre[pid]], dim=1)
        return feats, pid, mask

    def point_features(self, voxels: torch.Tensor, num_points: torch.Tensor, coords: torch.Tensor):
        """(P, T, 4), (P,), (P, >=2) with the last two columns [iy, ix] -> ((P, T, 10) zero-padded, mask (P, T))."""
        feats, _, mask = self._valid_features(voxels, num_points, coords)
        dense = feats.new_zeros(mask.shape + (self.in_features,))
        dense[mask] = feats
        return dense, mask

    def forward(self, voxels: torch.Tensor, num_points: torch.Tensor, coords: torch.Tensor) -> torch.Tensor:
        """Pillar vectors (P, C) from voxels (P, T, 4), num_points (P,), coords (P, 2 or 3)."""
        if voxels.dim() != 3 or voxels.shape[-1] != 4:
            raise PillarInputError(f"PillarVFE: voxels must be (P, T, 4), got {tuple(voxels.shape)}")
        if num_points.shape[0] != voxels.shape[0] or coords.shape[0] != voxels.shape[0]:
            raise PillarInputError(
                f"PillarVFE: {voxels.shape[0]} pillars but {num_points.shape[0]} num_points / "
                f"{coords.shape[0]} coords")
        p = voxels.shape[0]
        valid, pid, _ = self._valid_features(voxels, num_points, coords)
        if valid.shape[0] == 0:
            return voxels.new_zeros((p, self.out_channels))
        if not self.training:
            # eval: BatchNorm's affine map folded into the linear layer (one addmm instead of a
            # matmul and a BatchNorm pass over every point; equal up to float round-off)
            scale = self.norm.weight / torch.sqrt(self.norm.running_var + self.norm.eps)
            h = torch.addmm(self.norm.bias - self.norm.running_mean * scale, valid,
                            (self.linear.weight * scale[:, None]).t())
        elif valid.shape[0] == 1:
            # BatchNorm cannot take statistics of one value; fall back to running stats
            h = nn.functional.batch_norm(self.linear(valid), self.norm.running_mean, self.norm.running_var,
                                         self.norm.weight, self.norm.bias, False, 0.0, self.norm.eps)
        else:
            h = self.norm(self.linear(valid))
        # ReLU, then the max over each pillar's valid points: max(0, max_i relu(h_i)) equals
        # max(0, max_i h_i), so the zero start of the max IS the ReLU (one pass less over the points);
        # every pillar has >= 1 valid point. scatter_reduce is ~5x faster than a dense (P, T, C) max.
        out = h.new_zeros((p, self.out_channels))
        return out.scatter_reduce(0, pid[:, None].expand(-1, self.out_channels), h, "amax", include_self=True)


class PointPillarScatter(nn.Module):
    """Scatter pillar vectors (P, C) to a BEV canvas (A, C, H, W) by coords (P, 3) [agent, iy, ix];
    the canvas is in channels_last memory layout."""

    def __init__(self, grid_hw: tuple[int, int]):
        super().__init__()
        self.h, self.w = int(grid_hw[0]), int(grid_hw[1])

    def forward(self, pillar_features: torch.Tensor, coords: torch.Tensor, num_agents: int) -> torch.Tensor:
        p, c = pillar_features.shape
        if coords.shape != (p, 3):
            raise PillarInputError(f"scatter: coords must be ({p}, 3) [agent, iy, ix], got {tuple(coords.shape)}")
        coords = coords.to(pillar_features.device).long()
        if p and (int(coords[:, 0].max()) >= num_agents or int(coords.min()) < 0
                  or int(coords[:, 1].max()) >= self.h or int(coords[:, 2].max()) >= self.w):
            raise PillarInputError(
                f"scatter: coords outside {num_agents} agents x {self.h} x {self.w} grid")
        canvas = pillar_features.new_zeros((num_agents * self.h * self.w, c))
        lin = (coords[:, 0] * self.h + coords[:, 1]) * self.w + coords[:, 2]
        canvas = canvas.index_copy(0, lin, pillar_features)
        # (A, H, W, C) memory viewed as (A, C, H, W) is exactly the channels_last layout: no copy,
        # and the backbone's convolutions run ~10 % faster in it on CPU (measured, 3 agents)
        return canvas.view(num_agents, self.h, self.w, c).permute(0, 3, 1, 2)
