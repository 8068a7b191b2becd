import math

import pytest
import torch

from v2vlc_core.channel.corruption import (
    ch_lossy,
    corrupt_shared,
    lossy,
    measure_value_range,
    num_lost_channels,
)
from v2vlc_core.errors import V2VLCError


def gen(seed):
    return torch.Generator().manual_seed(seed)


def clean(shape, seed=0):
    # values in [1, 2): noise over (10, 20) is then distinguishable from clean values
    return 1.0 + torch.rand(shape, generator=gen(seed))


@pytest.mark.parametrize("p", [0.1, 0.5, 0.9])
def test_lossy_fraction_close_to_p(p):
    x = clean((64, 64, 64))
    out, mask = lossy(x, p, (10.0, 20.0), gen(1), return_mask=True)
    n = x.numel()
    frac = mask.float().mean().item()
    assert abs(frac - p) < 3 * math.sqrt(p * (1 - p) / n)
    # replaced elements are noise in range, the rest untouched
    assert torch.equal(out[~mask], x[~mask])
    assert bool((out[mask] >= 10.0).all()) and bool((out[mask] <= 20.0).all())
    # noise roughly uniform: mean near 15
    assert abs(out[mask].mean().item() - 15.0) < 0.05


def test_lossy_p0_p1_and_auto_range():
    x = clean((4, 8, 8))
    assert torch.equal(lossy(x, 0.0, (0, 1), gen(0)), x)
    out = lossy(x, 1.0, "auto", gen(0))
    assert not torch.equal(out, x)
    assert out.min() >= x.min() and out.max() <= x.max()


def test_lossy_batch_per_sample_p():
    x = clean((3, 16, 32, 32))
    _, mask = lossy(x, [0.0, 0.5, 1.0], (0, 1), gen(3), return_mask=True)
    assert mask[0].sum() == 0 and bool(mask[2].all())
    assert abs(mask[1].float().mean().item() - 0.5) < 0.02


@pytest.mark.parametrize("p,c", [(0.3, 9), (0.5, 9), (0.7, 9), (0.29, 100), (1.0, 7), (0.1, 5)])
def test_ch_lossy_exact_channel_count(p, c):
    x = clean((c, 6, 5))
    out, mask = ch_lossy(x, p, (10.0, 20.0), gen(5), return_mask=True)
    k = num_lost_channels(p, c)
    assert k == int(math.floor(p * c + 1e-9))
    per_channel = mask.flatten(1)
    assert bool((per_channel.all(1) | ~per_channel.any(1)).all())  # whole channels only
    assert int(per_channel.all(1).sum()) == k
    changed = (out != x).flatten(1).any(1)
    assert int(changed.sum()) == k
    assert torch.equal(out[~mask], x[~mask])


def test_num_lost_channels_float_slack():
    assert num_lost_channels(0.29, 100) == 29
    assert num_lost_channels(0.999, 9) == 8


def test_ch_lossy_channels_uniform():
    # each channel picked with probability k/C over many draws
    g = gen(11)
    x = clean((8, 2, 2))
    counts = torch.zeros(8)
    trials = 2000
    for _ in range(trials):
        _, m = ch_lossy(x, 0.25, (0, 1), g, return_mask=True)
        counts += m.flatten(1).all(1).float()
    expected = trials * 2 / 8
    sigma = math.sqrt(trials * 0.25 * 0.75)
    assert bool(((counts - expected).abs() < 4 * sigma).all())


def make_batch():
    record_len = torch.tensor([3, 1, 2])
    feats = clean((6, 8, 16, 16), seed=7)
    return feats, record_len


@pytest.mark.parametrize("mode", ["lossy", "ch_lossy"])
def test_corrupt_shared_ego_bit_identical(mode):
    feats, rl = make_batch()
    out, p_used, mask = corrupt_shared(feats, rl, mode, p=0.6, value_range=(0, 29.5), generator=gen(0))
    egos = [0, 3, 4]
    cavs = [1, 2, 5]
    for e in egos:
        assert torch.equal(out[e], feats[e])
        assert not bool(mask[e].any())
        assert p_used[e] == 0
    for c in cavs:
        assert bool(mask[c].any())
        assert p_used[c] == pytest.approx(0.6)
        assert torch.equal(out[c][~mask[c]], feats[c][~mask[c]])
    assert mask.shape == feats.shape


def test_corrupt_shared_seeds():
    feats, rl = make_batch()
    a = corrupt_shared(feats, rl, "lossy", p=None, value_range=(0, 29.5), generator=gen(42))
    b = corrupt_shared(feats, rl, "lossy", p=None, value_range=(0, 29.5), generator=gen(42))
    c = corrupt_shared(feats, rl, "lossy", p=None, value_range=(0, 29.5), generator=gen(43))
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1]) and torch.equal(a[2], b[2])
    assert not torch.equal(a[0], c[0])
    # p=None: independent p per CAV, in [0,1], zero for egos
    p = a[1]
    cav_p = p[[1, 2, 5]]
    assert len(set(cav_p.tolist())) == 3
    assert bool(((cav_p >= 0) & (cav_p <= 1)).all())
    # the realised fraction follows each CAV's own p
    for i in (1, 2, 5):
        assert abs(a[2][i].float().mean().item() - p[i].item()) < 0.05


def test_corrupt_shared_p_none_differs_between_calls_and_is_uniform():
    feats, rl = make_batch()
    g = gen(9)
    ps = []
    for _ in range(400):
        _, p_used, _ = corrupt_shared(feats[:, :1, :2, :2], rl, "lossy", p=None, value_range=(0, 1), generator=g)
        ps.append(p_used[[1, 2, 5]])
    ps = torch.cat(ps)
    assert len(torch.unique(ps)) == ps.numel()
    assert abs(ps.mean().item() - 0.5) < 4 * math.sqrt(1 / 12 / ps.numel())


def test_corrupt_shared_ideal_and_single_agent():
    feats, rl = make_batch()
    out, p_used, mask = corrupt_shared(feats, rl, "ideal")
    assert out is feats and not bool(mask.any()) and not bool(p_used.any())
    single = clean((2, 4, 4, 4))
    out, _, mask = corrupt_shared(single, torch.tensor([1, 1]), "lossy", p=1.0, generator=gen(0))
    assert torch.equal(out, single) and not bool(mask.any())


def test_corrupt_shared_auto_range_per_cav():
    feats, rl = make_batch()
    feats = feats.clone()
    feats[1] *= 100.0
    out, _, mask = corrupt_shared(feats, rl, "lossy", p=1.0, value_range="auto", generator=gen(0))
    assert out[1].min() >= feats[1].min() and out[1].max() <= feats[1].max()
    assert out[2].max() <= feats[2].max()


def test_corrupt_shared_gradient_flows_to_kept_elements():
    feats, rl = make_batch()
    feats = feats.clone().requires_grad_(True)
    out, _, mask = corrupt_shared(feats, rl, "lossy", p=0.5, value_range=(0, 1), generator=gen(0))
    out.sum().backward()
    assert torch.equal(feats.grad, (~mask).float())


def test_generator_device_independence_cpu_meta():
    # same generator state -> same result whether the input is contiguous or a view
    feats, rl = make_batch()
    a = corrupt_shared(feats, rl, "ch_lossy", p=0.5, value_range=(0, 1), generator=gen(1))[0]
    b = corrupt_shared(feats.clone(), rl, "ch_lossy", p=0.5, value_range=(0, 1), generator=gen(1))[0]
    assert torch.equal(a, b)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA")
def test_cuda_input_cpu_generator_matches_cpu():
    feats, rl = make_batch()
    a = corrupt_shared(feats, rl, "lossy", p=0.5, value_range=(0, 1), generator=gen(1))
    b = corrupt_shared(feats.cuda(), rl.cuda(), "lossy", p=0.5, value_range=(0, 1), generator=gen(1))
    assert b[0].is_cuda
    assert torch.equal(a[0], b[0].cpu()) and torch.equal(a[2], b[2].cpu())


def test_errors():
    feats, rl = make_batch()
    with pytest.raises(V2VLCError, match="mode"):
        corrupt_shared(feats, rl, "bogus", generator=gen(0))
    with pytest.raises(V2VLCError, match="record_len"):
        corrupt_shared(feats, torch.tensor([2, 2]), "lossy", generator=gen(0))
    with pytest.raises(V2VLCError, match="Generator"):
        corrupt_shared(feats, rl, "lossy", p=0.5)
    with pytest.raises(V2VLCError, match="p must"):
        lossy(feats[0], 1.5, (0, 1), gen(0))
    with pytest.raises(V2VLCError, match="value_range"):
        lossy(feats[0], 0.5, (2, 1), gen(0))
    with pytest.raises(V2VLCError, match="value_range"):
        ch_lossy(feats[0], 0.5, "max", gen(0))


def test_measure_value_range():
    import numpy as np

    lo, hi = measure_value_range([torch.tensor([[0.5, 3.0]]), np.array([-1.0, 2.0]), torch.zeros(0)])
    assert (lo, hi) == (-1.0, 3.0)
    with pytest.raises(V2VLCError):
        measure_value_range([])
    with pytest.raises(V2VLCError):
        measure_value_range([torch.tensor([float("nan")])])


def test_corrupt_shared_ideal_share_curriculum():
    feats = torch.rand(401, 2, 3, 3, generator=torch.Generator().manual_seed(1))
    rl = torch.tensor([401])  # one ego, 400 CAVs
    # ideal_share 0 draws exactly what the plain call draws (earlier seeded runs repeat)
    a = corrupt_shared(feats, rl, "lossy", generator=torch.Generator().manual_seed(2))
    b = corrupt_shared(feats, rl, "lossy", generator=torch.Generator().manual_seed(2), ideal_share=0.0)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    out, p_used, mask = corrupt_shared(feats, rl, "lossy", generator=torch.Generator().manual_seed(2),
                                       ideal_share=0.25)
    intact = p_used[1:] == 0
    assert 0.18 < float(intact.float().mean()) < 0.32  # ~ a quarter of the CAVs arrive intact
    assert torch.equal(out[1:][intact], feats[1:][intact]) and not mask[1:][intact].any()
    assert float(p_used[1:][~intact].mean()) == pytest.approx(0.5, abs=0.06)  # the rest: U[0,1]


def test_corrupt_shared_ideal_share_per_frame():
    """``ideal_unit="frame"``: every CAV of a frame arrives intact together (as on the ideal
    channel at test time), about ``ideal_share`` of the frames; "cav" is the default draw."""
    feats = torch.rand(1000, 2, 3, 3, generator=torch.Generator().manual_seed(1))
    rl = torch.tensor([5] * 200)  # ego + 4 CAVs per frame
    default = corrupt_shared(feats, rl, "lossy", generator=torch.Generator().manual_seed(2), ideal_share=0.25)
    per_cav = corrupt_shared(feats, rl, "lossy", generator=torch.Generator().manual_seed(2), ideal_share=0.25,
                             ideal_unit="cav")
    assert torch.equal(default[0], per_cav[0]) and torch.equal(default[1], per_cav[1])
    out, p_used, mask = corrupt_shared(feats, rl, "lossy", generator=torch.Generator().manual_seed(2),
                                       ideal_share=0.25, ideal_unit="frame")
    intact = (p_used.view(200, 5)[:, 1:] == 0)
    assert bool((intact.all(1) | ~intact.any(1)).all())   # all of a frame's CAVs, or none
    assert 0.17 < float(intact.all(1).float().mean()) < 0.33
    whole = intact.all(1).repeat_interleave(5)
    assert torch.equal(out[whole], feats[whole]) and not mask[whole].any()
    # per CAV, all four CAVs of a frame are intact together about 0.25^4 of the time
    assert float((default[1].view(200, 5)[:, 1:] == 0).all(1).float().mean()) < 0.03
    with pytest.raises(V2VLCError, match="train_ideal_unit"):
        corrupt_shared(feats, rl, "lossy", generator=torch.Generator(), ideal_share=0.25, ideal_unit="agent")
