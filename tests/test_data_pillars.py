"""Pillarisation (vectorised) vs a slow reference loop; batching; scatter."""

import numpy as np
import pytest
import torch

from v2vlc_core.config import load_config
from v2vlc_core.data.batch import make_batch
from v2vlc_core.data.pillars import PointCloudError, pillarize
from v2vlc_core.models.encoder.pillars import PillarVFE, PointPillarScatter

RANGE = [-4.0, -2.0, -3.0, 4.0, 2.0, 1.0]
VOXEL = [0.5, 0.5, 4.0]  # 8 x 16 grid


def _cloud(rng, n=600):
    # concentrated so many pillars overflow max_points; some points outside the range
    xyz = np.c_[rng.normal(0, 2.5, n), rng.normal(0, 1.5, n), rng.uniform(-4, 2, n)]
    return np.c_[xyz, rng.uniform(0, 1, n)].astype(np.float32)


def _reference(points, max_points):
    cells = {}
    for pt in points:  # slow loop: the definition
        x, y, z = float(pt[0]), float(pt[1]), float(pt[2])
        if not (RANGE[0] <= x < RANGE[3] and RANGE[1] <= y < RANGE[4] and RANGE[2] <= z < RANGE[5]):
            continue
        ix, iy = int(np.floor((x - RANGE[0]) / VOXEL[0])), int(np.floor((y - RANGE[1]) / VOXEL[1]))
        cells.setdefault((iy, ix), []).append(pt)
    return {k: np.array(v[:max_points]) for k, v in sorted(cells.items(), key=lambda kv: kv[0][0] * 16 + kv[0][1])}


def test_pillarize_matches_reference_loop():
    rng = np.random.default_rng(0)
    pts = _cloud(rng)
    ref = _reference(pts, max_points=5)
    pil = pillarize(pts, RANGE, VOXEL, max_points=5, max_pillars=1000)
    assert pil.voxels.shape == (len(ref), 5, 4) and pil.voxels.dtype == np.float32
    assert pil.num_points.dtype == np.int32 and pil.coords.dtype == np.int32
    assert [tuple(c) for c in pil.coords] == list(ref)  # same pillars, cell order
    for i, (_, ref_pts) in enumerate(ref.items()):
        n = pil.num_points[i]
        assert n == len(ref_pts) <= 5
        np.testing.assert_array_equal(pil.voxels[i, :n], ref_pts)  # first points, input order
        assert not pil.voxels[i, n:].any()  # zero padding
    assert pil.num_points.max() == 5  # the cap was exercised
    n_in = sum(len(v) for v in _reference(pts, 10**9).values())
    assert n_in < len(pts)  # out-of-range points existed and were dropped


def test_pillarize_max_pillars_first_and_random_subset():
    rng = np.random.default_rng(1)
    pts = _cloud(rng)
    full = pillarize(pts, RANGE, VOXEL, 4, 10**6)
    first = pillarize(pts, RANGE, VOXEL, 4, 7)
    np.testing.assert_array_equal(first.coords, full.coords[:7])
    np.testing.assert_array_equal(first.voxels, full.voxels[:7])
    sub = pillarize(pts, RANGE, VOXEL, 4, 7, rng=np.random.default_rng(3))
    lin_full = full.coords[:, 0] * 16 + full.coords[:, 1]
    lin_sub = sub.coords[:, 0] * 16 + sub.coords[:, 1]
    assert len(sub) == 7 and np.all(np.diff(lin_sub) > 0)  # still in cell order
    idx = np.searchsorted(lin_full, lin_sub)
    np.testing.assert_array_equal(lin_full[idx], lin_sub)
    np.testing.assert_array_equal(sub.voxels, full.voxels[idx])  # same content per pillar
    again = pillarize(pts, RANGE, VOXEL, 4, 7, rng=np.random.default_rng(3))
    np.testing.assert_array_equal(again.coords, sub.coords)


def test_pillarize_edges_and_errors():
    pts = np.array([[RANGE[3] - 1e-5, 0, 0, 1], [RANGE[3], 0, 0, 1], [RANGE[0], RANGE[1], RANGE[2], 0.5],
                    [0, 0, RANGE[5], 1]], np.float32)
    pil = pillarize(pts, RANGE, VOXEL, 4, 10)
    assert len(pil) == 2 and pil.coords[:, 1].max() <= 15
    empty = pillarize(np.zeros((0, 4), np.float32), RANGE, VOXEL, 4, 10)
    assert empty.voxels.shape == (0, 4, 4)
    with pytest.raises(PointCloudError):
        pillarize(np.zeros((5, 3)), RANGE, VOXEL, 4, 10)


def test_make_batch_layout():
    cfg = load_config("cpu_none")
    rng = np.random.default_rng(2)
    agents = [[_cloud(rng, 200), _cloud(rng, 100)], [_cloud(rng, 150)]]
    gts = [np.ones((2, 7), np.float32), np.zeros((0, 7), np.float32)]
    b = make_batch(agents, gts, cfg, train=False)
    assert b["record_len"].tolist() == [2, 1]
    assert set(b["coords"][:, 0].tolist()) == {0, 1, 2}
    assert b["voxels"].shape[1:] == (cfg.pillars.max_points_per_pillar, 4)
    assert b["gt_boxes"].shape == (2, 2, 7) and b["gt_mask"].tolist() == [[True, True], [False, False]]


def test_scatter_places_features_at_coords():
    g = torch.Generator().manual_seed(0)
    feats = torch.randn(4, 3, generator=g)
    coords = torch.tensor([[0, 0, 0], [0, 2, 4], [1, 1, 3], [1, 2, 0]])
    canvas = PointPillarScatter((3, 5))(feats, coords, num_agents=2)
    assert canvas.shape == (2, 3, 3, 5)
    for f, (a, iy, ix) in zip(feats, coords.tolist()):
        torch.testing.assert_close(canvas[a, :, iy, ix], f)
    assert int((canvas.abs().sum(1) > 0).sum()) == 4  # nothing else written


def test_vfe_ignores_padding_and_uses_10_features():
    torch.manual_seed(0)  # test-side only: module initialisation
    vfe = PillarVFE(8, RANGE, VOXEL).eval()
    g = torch.Generator().manual_seed(1)
    vox = torch.randn(3, 6, 4, generator=g)
    num = torch.tensor([2, 6, 1], dtype=torch.int32)
    coords = torch.tensor([[0, 1], [3, 5], [7, 15]])
    feats, mask = vfe.point_features(vox, num, coords)
    assert feats.shape == (3, 6, 10)
    # offset to the pillar centre of pillar 0 (iy=0, ix=1): x - (-4 + 1.5*0.5)
    torch.testing.assert_close(feats[0, 0, 7], vox[0, 0, 0] - (-4 + 0.75))
    torch.testing.assert_close(feats[0, :2, 4:7].sum(0), torch.zeros(3), atol=1e-5, rtol=0)  # mean offsets
    out = vfe(vox, num, coords)
    vox2 = vox.clone()
    vox2[0, 2:] = 99.0  # garbage in padded slots
    vox2[2, 1:] = -50.0
    torch.testing.assert_close(vfe(vox2, num, coords), out)


def test_vfe_eval_fold_and_max_relu_equal_the_layer_by_layer_definition():
    """Eval mode folds BatchNorm into the linear layer and lets the max's zero start do the
    ReLU; both must give the PFN's definition max_i ReLU(BN(W x_i)), in train mode too."""
    torch.manual_seed(0)
    vfe = PillarVFE(8, RANGE, VOXEL)
    g = torch.Generator().manual_seed(2)
    with torch.no_grad():  # non-trivial BatchNorm state, negative scales included
        vfe.norm.running_mean.normal_(0, 1, generator=g)
        vfe.norm.running_var.uniform_(0.5, 2.0, generator=g)
        vfe.norm.weight.normal_(0, 1, generator=g)
        vfe.norm.bias.normal_(0, 1, generator=g)
    vox = torch.randn(5, 6, 4, generator=g)
    num = torch.tensor([2, 6, 1, 4, 3], dtype=torch.int32)
    coords = torch.tensor([[0, 1], [3, 5], [7, 15], [2, 2], [6, 0]])
    feats, mask = vfe.point_features(vox, num, coords)

    def definition(bn_training: bool):
        h = torch.relu(torch.nn.functional.batch_norm(
            feats[mask] @ vfe.linear.weight.t(), None if bn_training else vfe.norm.running_mean,
            None if bn_training else vfe.norm.running_var, vfe.norm.weight, vfe.norm.bias,
            bn_training, 0.0, vfe.norm.eps))
        dense = torch.full(mask.shape + (8,), float("-inf"))
        dense[mask] = h
        return dense.max(1).values

    with torch.no_grad():
        torch.testing.assert_close(vfe.eval()(vox, num, coords), definition(False), atol=1e-5, rtol=1e-5)
        out_train = vfe.train()(vox, num, coords)
    torch.testing.assert_close(out_train, definition(True), atol=1e-5, rtol=1e-5)
    assert bool((out_train >= 0).all())


def test_pillarize_drops_non_finite_points_in_any_column():
    rng = np.random.default_rng(3)
    pts = _cloud(rng, 300)
    bad = pts.copy()
    for col, val in ((0, np.nan), (1, np.inf), (2, -np.inf), (3, np.nan), (0, -np.inf), (2, np.nan)):
        bad[col * 7, col] = val
    with np.errstate(invalid="ignore"):
        got = pillarize(bad, RANGE, VOXEL, max_points=5, max_pillars=1000)
    want = pillarize(bad[np.isfinite(bad).all(axis=1)], RANGE, VOXEL, max_points=5, max_pillars=1000)
    assert np.array_equal(got.coords, want.coords) and np.array_equal(got.num_points, want.num_points)
    assert np.array_equal(got.voxels, want.voxels) and np.isfinite(got.voxels).all()
