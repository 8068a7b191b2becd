"""LCRN: kernel application vs an explicit loop, identity kernels, shapes for odd sizes,
identity initialisation, repair losses, and a short fit that lowers the repair loss."""

import pytest
import torch

from v2vlc_core.errors import ConfigError
from v2vlc_core.models.repair.lcrn import (
    LCRN,
    RepairInputError,
    apply_kernels,
    repair_l1_loss,
    repair_laplace_nll,
)


def _build(seed, *args, **kwargs):
    """Construct an LCRN with reproducible default init, without touching the global RNG."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return LCRN(*args, **kwargs)


def _rand(*shape, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(*shape, generator=g, dtype=torch.float64)


def _loop_filter(s, kern, k):
    n, c, h, w = s.shape
    r = k // 2
    out = torch.zeros_like(s)
    for b in range(n):
        for ch in range(c):
            for y in range(h):
                for x in range(w):
                    acc = 0.0
                    for i in range(k):
                        for j in range(k):
                            yy, xx = y + i - r, x + j - r
                            if 0 <= yy < h and 0 <= xx < w:
                                acc += float(kern[b, i * k + j, y, x]) * float(s[b, ch, yy, xx])
                    out[b, ch, y, x] = acc
    return out


@pytest.mark.parametrize("k", [1, 3, 5])
@pytest.mark.parametrize("method", ["shift", "unfold"])
def test_apply_kernels_equals_explicit_loop(k, method):
    s, kern = _rand(2, 3, 4, 5, seed=1), _rand(2, k * k, 4, 5, seed=2)
    torch.testing.assert_close(apply_kernels(s, kern, k, method=method), _loop_filter(s, kern, k))


def test_tap_order_is_row_major_offsets():
    # a single 1 at tap (i, j) = (0, 2) of a 3x3 kernel reads S[y - 1, x + 1]
    s = _rand(1, 2, 4, 4, seed=3)
    kern = torch.zeros(1, 9, 4, 4, dtype=torch.float64)
    kern[:, 0 * 3 + 2] = 1.0
    out = apply_kernels(s, kern, 3)
    torch.testing.assert_close(out[:, :, 1:, :3], s[:, :, :3, 1:])
    assert float(out[:, :, 0].abs().max()) == 0.0 and float(out[:, :, :, 3].abs().max()) == 0.0


@pytest.mark.parametrize("method", ["shift", "unfold"])
def test_identity_kernels_return_input_exactly(method):
    s = _rand(2, 4, 5, 7, seed=4).float() * 30
    kern = torch.zeros(2, 25, 5, 7)
    kern[:, 12] = 1.0
    assert torch.equal(apply_kernels(s, kern, 5, method=method), s)


@pytest.mark.parametrize("hw", [(7, 9), (5, 5), (1, 1), (2, 3), (13, 4)])
def test_lcrn_shapes_any_size_and_identity_init(hw):
    net = LCRN(6, kernel_size=5, base_channels=4, levels=3)
    x = torch.rand(3, 6, *hw, generator=torch.Generator().manual_seed(5)) * 29.5
    with torch.no_grad():
        repaired, log_scale = net(x)
    assert repaired.shape == x.shape and log_scale.shape == (3, 1) + hw
    # the kernel head starts as the exact identity: an untrained LCRN passes features through
    assert torch.equal(repaired, x)
    assert float(log_scale.abs().max()) < net.max_log_scale


def test_lcrn_options():
    x = torch.rand(2, 4, 6, 5, generator=torch.Generator().manual_seed(6))
    net = LCRN(4, kernel_size=3, base_channels=4, levels=2, predict_uncertainty=False)
    repaired, log_scale = net(x)
    assert log_scale is None and repaired.shape == x.shape
    soft = LCRN(4, kernel_size=3, base_channels=4, kernel_norm="softmax")
    kernels, _ = soft.predict(x)
    torch.testing.assert_close(kernels.sum(1), torch.ones(2, 6, 5))
    const = torch.full((2, 4, 6, 5), 7.0)
    out, _ = soft(const)
    torch.testing.assert_close(out[:, :, 1:-1, 1:-1], const[:, :, 1:-1, 1:-1])  # convex: constants kept
    empty, empty_scale = LCRN(4, base_channels=4)(torch.zeros(0, 4, 6, 5))
    assert empty.shape == (0, 4, 6, 5) and empty_scale.shape == (0, 1, 6, 5)
    for bad in ({"kernel_size": 4}, {"kernel_norm": "l1"}, {"levels": 0}):
        with pytest.raises(ConfigError):
            LCRN(4, **bad)
    with pytest.raises(RepairInputError):
        net(torch.zeros(1, 5, 6, 5))


def test_repair_losses_values():
    r = torch.tensor([[[[1.0, 2.0]], [[3.0, 5.0]]]])  # (1, 2, 1, 2)
    c = torch.tensor([[[[0.0, 2.0]], [[1.0, 1.0]]]])
    assert float(repair_l1_loss(r, c)) == pytest.approx((1 + 0 + 2 + 4) / 4)
    log_b = torch.tensor([[[[0.0, 1.0]]]])
    expected = ((1 / 1 + 0) + (0 / 2.718281828 + 1) + (2 / 1 + 0) + (4 / 2.718281828 + 1)) / 4
    assert float(repair_laplace_nll(r, c, log_b)) == pytest.approx(expected, rel=1e-6)
    with pytest.raises(RepairInputError):
        repair_laplace_nll(r, c, log_b[:, :, :, :1])
    with pytest.raises(RepairInputError):
        repair_l1_loss(r, c[:, :1])


def test_laplace_nll_minimised_at_mean_abs_error():
    r, c = _rand(1, 3, 2, 2, seed=7), _rand(1, 3, 2, 2, seed=8)
    mae = (r - c).abs().mean(1, keepdim=True)
    best = repair_laplace_nll(r, c, mae.log())
    for delta in (-0.2, 0.2):
        assert float(repair_laplace_nll(r, c, mae.log() + delta)) > float(best)


def test_short_fit_lowers_repair_loss():
    # toy lossy channel: 30 % of elements replaced by uniform noise; LCRN learns to repair
    g = torch.Generator().manual_seed(9)
    clean = torch.relu(torch.randn(4, 4, 8, 8, generator=g)).repeat_interleave(2, -1)[..., :8]
    mask = torch.rand(clean.shape, generator=g) < 0.3
    damaged = torch.where(mask, torch.rand(clean.shape, generator=g) * 3, clean)
    net = _build(10, 4, kernel_size=3, base_channels=8, levels=2)
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    for _ in range(40):
        repaired, log_scale = net(damaged)
        loss = repair_l1_loss(repaired, clean) + 0.1 * repair_laplace_nll(repaired, clean, log_scale)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        after = float(repair_l1_loss(net(damaged)[0], clean))
    assert after < 0.8 * float(repair_l1_loss(damaged, clean))
