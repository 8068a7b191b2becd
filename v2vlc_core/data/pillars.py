"""Vectorised PointPillars pillarisation (numpy, no Python loop over points).

A pillar is one cell of the BEV grid ``x -> columns, y -> rows`` spanning the whole z range.
Points are binned by their linear cell index ``iy * W + ix``; a stable sort groups them by cell
while keeping the input order inside each cell, ``np.unique`` gives each occupied cell's first
position and count, and the rank of a point inside its cell is its sorted position minus the
cell's first position. Every point with rank < ``max_points`` is then written into its slot of
the dense ``(P, max_points, 4)`` array in one fancy-index assignment.

Rules (the contract in docs/ARCHITECTURE.md):
* points outside ``lidar_range`` are dropped: x in [x_min, x_max), y in [y_min, y_max),
  z in [z_min, z_max);
* a pillar keeps its FIRST ``max_points`` points (input order), the rest are dropped;
* pillars come out in cell order (ascending ``iy * W + ix``);
* when more than ``max_pillars`` cells are occupied: with ``rng`` (a numpy Generator) a uniform
  random subset of ``max_pillars`` cells is kept (training: avoids always dropping the far rows);
  without ``rng`` the first ``max_pillars`` cells in cell order are kept (deterministic).
  Either way the output stays in cell order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import V2VLCError


class PointCloudError(V2VLCError):
    """A point array or a pillarisation setting is malformed."""


@dataclass
class Pillars:
    """Pillarised point cloud of one agent.

    voxels: (P, T, 4) float32 points per pillar, zero-padded beyond num_points.
    num_points: (P,) int32, 1..T.
    coords: (P, 2) int32 [iy, ix] cell of each pillar.
    """

    voxels: np.ndarray
    num_points: np.ndarray
    coords: np.ndarray

    def __len__(self) -> int:
        return int(self.num_points.shape[0])


def grid_shape(lidar_range, voxel_size) -> tuple[int, int]:
    """(H, W) of the pillar grid (y -> rows, x -> columns)."""
    r, v = lidar_range, voxel_size
    return int(round((r[4] - r[1]) / v[1])), int(round((r[3] - r[0]) / v[0]))


def pillarize(points, lidar_range, voxel_size, max_points: int, max_pillars: int,
              rng: np.random.Generator | None = None) -> Pillars:
    """Group points (N, 4) [x, y, z, intensity] into pillars; see the module docstring.

    Args:
        points: (N, >=4) array; only the first 4 columns are used.
        lidar_range: [x_min, y_min, z_min, x_max, y_max, z_max] (metres).
        voxel_size: [vx, vy, vz] (vz is unused: a pillar spans the whole z range).
        max_points: T, points kept per pillar.
        max_pillars: most pillars kept.
        rng: numpy Generator for the random pillar subset; None keeps the first pillars.

    Returns:
        Pillars(voxels (P, T, 4) float32, num_points (P,) int32, coords (P, 2) int32 [iy, ix]).
    """
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] < 4:
        raise PointCloudError(f"pillarize: points must be (N, 4) [x, y, z, intensity], got shape {pts.shape}")
    if len(lidar_range) != 6 or len(voxel_size) != 3:
        raise PointCloudError("pillarize: lidar_range needs 6 numbers and voxel_size 3")
    if max_points < 1 or max_pillars < 1:
        raise PointCloudError(f"pillarize: max_points ({max_points}) and max_pillars ({max_pillars}) must be >= 1")
    pts = pts[:, :4].astype(np.float32, copy=False)
    h, w = grid_shape(lidar_range, voxel_size)
    x_min, y_min, z_min, x_max, y_max, z_max = (float(v) for v in lidar_range)

    # float64 for the binning so a point just below x_max never rounds into column W
    ix = np.floor((pts[:, 0].astype(np.float64) - x_min) / voxel_size[0]).astype(np.int64)
    iy = np.floor((pts[:, 1].astype(np.float64) - y_min) / voxel_size[1]).astype(np.int64)
    # a NaN / inf z fails the z test; x, y and the intensity are checked per column (a column's
    # isfinite is ~5x cheaper than isfinite(pts).all(axis=1) over the (N, 4) rows)
    keep = ((ix >= 0) & (ix < w) & (iy >= 0) & (iy < h) & (pts[:, 2] >= z_min) & (pts[:, 2] < z_max)
            & np.isfinite(pts[:, 0]) & np.isfinite(pts[:, 1]) & np.isfinite(pts[:, 3]))
    sel = np.nonzero(keep)[0]
    if sel.size == 0:
        return Pillars(np.zeros((0, max_points, 4), np.float32), np.zeros(0, np.int32), np.zeros((0, 2), np.int32))
    lin = iy[sel] * w + ix[sel]

    # stable: input order inside a cell. Grids of <= 2**16 cells sort their ids as uint16, which
    # numpy's stable sort does by radix (~4x faster than int64's merge sort; the same order)
    keys = lin.astype(np.uint16) if h * w <= 1 << 16 else lin
    order = np.argsort(keys, kind="stable")
    lin_sorted = lin[order]
    # the cells, where each starts and its count, read off the sorted ids (np.unique would sort again)
    first = np.flatnonzero(np.r_[True, lin_sorted[1:] != lin_sorted[:-1]])
    cells = lin_sorted[first]
    counts = np.diff(np.r_[first, lin_sorted.size])
    pillar_of_sorted = np.repeat(np.arange(cells.size), counts)
    rank = np.arange(lin_sorted.size) - first[pillar_of_sorted]

    n_cells = cells.size
    if n_cells > max_pillars:
        if rng is not None:
            chosen = np.sort(rng.choice(n_cells, size=max_pillars, replace=False))
        else:
            chosen = np.arange(max_pillars)
        new_id = np.full(n_cells, -1, dtype=np.int64)
        new_id[chosen] = np.arange(chosen.size)
        cells, counts = cells[chosen], counts[chosen]
        pillar_of_sorted = new_id[pillar_of_sorted]
    else:
        chosen = None

    slot_ok = rank < max_points
    if chosen is not None:
        slot_ok &= pillar_of_sorted >= 0
    p_idx = pillar_of_sorted[slot_ok]
    voxels = np.zeros((cells.size, max_points, 4), dtype=np.float32)
    voxels[p_idx, rank[slot_ok]] = pts[sel[order[slot_ok]]]
    num_points = np.minimum(counts, max_points).astype(np.int32)
    coords = np.stack([cells // w, cells % w], axis=1).astype(np.int32)
    return Pillars(voxels, num_points, coords)
