"""Criss-cross attention: equality with explicitly masked full attention, carried uncertainty,
and the one-pass / two-pass receptive field (gradient check)."""

import math

import pytest
import torch

from v2vlc_core.models.fusion.attention import AttentionInputError, CrissCrossAttention, RecurrentCrissCross


def _seeded(module, seed):
    """Re-draw every parameter from an explicit generator (no global seed), float64."""
    g = torch.Generator().manual_seed(seed)
    module = module.double()
    with torch.no_grad():
        for prm in module.parameters():
            prm.copy_(torch.randn(prm.shape, generator=g, dtype=prm.dtype) * 0.5)
    return module


def _rand(*shape, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(*shape, generator=g, dtype=torch.float64)


def _masked_full_attention(block, query_feat, kv_feat, logit_bias=None):
    """Reference: (HW x HW) scaled dot-product attention masked to the query's row and column."""
    n, c, h, w = kv_feat.shape
    q = block.query(query_feat).flatten(2)  # (N, d, HW)
    k = block.key(kv_feat).flatten(2)
    v = block.value(kv_feat).flatten(2)  # (N, C, HW)
    logits = torch.einsum("ndi,ndj->nij", q, k) / math.sqrt(q.shape[1])
    ys = torch.arange(h).repeat_interleave(w)
    xs = torch.arange(w).repeat(h)
    same = (ys[:, None] == ys[None, :]) | (xs[:, None] == xs[None, :])
    assert int(same[0].sum()) == h + w - 1
    if logit_bias is not None:
        logits = logits + logit_bias.flatten(2)  # (N, 1, HW): bias of key j
    logits = logits.masked_fill(~same, float("-inf"))
    a = torch.softmax(logits, -1)
    out = torch.einsum("nij,ncj->nci", a, v).view(n, c, h, w)
    return out, a, logits


@pytest.mark.parametrize("hw", [(3, 5), (4, 4), (1, 6), (5, 1)])
def test_equals_masked_full_attention(hw):
    h, w = hw
    block = _seeded(CrissCrossAttention(6, qk_channels=3), 20)
    qf, kvf = _rand(2, 6, h, w, seed=1), _rand(2, 6, h, w, seed=2)
    bias = _rand(2, 1, h, w, seed=3) * 3
    for query, kv, b in [(kvf, kvf, None), (qf, kvf, None), (qf, kvf, bias)]:
        got = block(query, kv, logit_bias=b)
        ref, _, _ = _masked_full_attention(block, query, kv, b)
        torch.testing.assert_close(got, ref, rtol=1e-10, atol=1e-10)


def test_carry_is_attention_weighted_mean():
    h, w = 4, 3
    block = _seeded(CrissCrossAttention(5, qk_channels=2), 21)
    qf, kvf = _rand(2, 5, h, w, seed=4), _rand(2, 5, h, w, seed=5)
    bias, carry = _rand(2, 1, h, w, seed=6), _rand(2, 1, h, w, seed=7)
    out, carried = block(qf, kvf, logit_bias=bias, carry=carry)
    _, a, _ = _masked_full_attention(block, qf, kvf, bias)
    ref = torch.einsum("nij,nj->ni", a, carry.flatten(1)).view(2, 1, h, w)
    torch.testing.assert_close(carried, ref, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(out, block(qf, kvf, logit_bias=bias))


def test_huge_key_bias_gives_zero_weight():
    h, w = 4, 5
    block = _seeded(CrissCrossAttention(4), 22)
    x = _rand(1, 4, h, w, seed=8)
    bias = torch.zeros(1, 1, h, w, dtype=torch.float64)
    bias[0, 0, 2, 3] = -1e4
    _, a, _ = _masked_full_attention(block, x, x, bias)
    assert float(a[0, :, 2 * w + 3].max().detach()) == 0.0
    # hence the value at that key no longer matters
    x2 = x.clone()
    x2[0, :, 2, 3] += 100.0
    q = _rand(1, 4, h, w, seed=9)
    torch.testing.assert_close(block(q, x, bias), block(q, x2, bias), rtol=0, atol=1e-12)


def _dependence(fn, inp, y0, x0):
    inp = inp.clone().requires_grad_(True)
    out = fn(inp)
    out[:, :, y0, x0].sum().backward()
    return inp.grad.abs().sum(dim=(0, 1)) > 0  # (H, W) bool


def _cross_mask(h, w, y0, x0):
    m = torch.zeros(h, w, dtype=torch.bool)
    m[y0, :] = True
    m[:, x0] = True
    return m


@pytest.mark.parametrize("mode", ["self", "cross_kv", "cross_query"])
def test_one_pass_sees_cross_two_passes_see_everything(mode):
    h, w, y0, x0 = 5, 6, 1, 4
    one = _seeded(RecurrentCrissCross(4, qk_channels=2, passes=1), 23)
    two = _seeded(RecurrentCrissCross(4, qk_channels=2, passes=2), 24)
    ego, cav = _rand(1, 4, h, w, seed=10), _rand(1, 4, h, w, seed=11)

    def runner(mod):
        if mode == "self":
            return lambda t: mod(t)
        if mode == "cross_kv":
            return lambda t: mod(ego, t)
        return lambda t: mod(t, cav)

    inp = ego if mode != "cross_kv" else cav
    dep1 = _dependence(runner(one), inp, y0, x0)
    dep2 = _dependence(runner(two), inp, y0, x0)
    cross = _cross_mask(h, w, y0, x0)
    if mode == "cross_query":
        # the query feature enters at the position itself in pass 1, at its cross after 2
        point = torch.zeros(h, w, dtype=torch.bool)
        point[y0, x0] = True
        assert torch.equal(dep1, point)
        assert torch.equal(dep2, cross)
    else:
        assert torch.equal(dep1, cross)
        assert bool(dep2.all())


def test_two_pass_uncertainty_makes_location_irrelevant():
    h, w = 4, 5
    rcc = _seeded(RecurrentCrissCross(4, qk_channels=2, passes=2), 24)
    ego, cav = _rand(1, 4, h, w, seed=12), _rand(1, 4, h, w, seed=13)
    u = torch.zeros(1, 1, h, w, dtype=torch.float64)
    u[0, 0, 1, 2] = 1e4
    cav2 = cav.clone()
    cav2[0, :, 1, 2] += 50.0
    a = rcc(ego, cav, key_log_scale=u)
    b = rcc(ego, cav2, key_log_scale=u)
    torch.testing.assert_close(a, b, rtol=0, atol=1e-12)
    assert not torch.allclose(rcc(ego, cav), rcc(ego, cav2))


def test_shape_errors():
    block = CrissCrossAttention(4)
    with pytest.raises(AttentionInputError):
        block(torch.zeros(1, 4, 3, 3), torch.zeros(1, 4, 3, 4))
    with pytest.raises(AttentionInputError):
        block(torch.zeros(1, 4, 3, 3), torch.zeros(1, 4, 3, 3), logit_bias=torch.zeros(1, 2, 3, 3))
    with pytest.raises(AttentionInputError):
        block(torch.zeros(1, 3, 3, 3), torch.zeros(1, 3, 3, 3))


def test_residual_form_starts_as_pass_through_and_keeps_full_context():
    """CCNet's module form kv + gamma * attention: identity at gamma = 0, full context after two
    passes once gamma is non-zero, and the pass-through is gated by the key uncertainty."""
    from v2vlc_core.models.fusion.attention import RecurrentCrissCross

    g = torch.Generator().manual_seed(3)
    q, kv = torch.randn(1, 8, 5, 6, generator=g), torch.randn(1, 8, 5, 6, generator=g)
    rcc = RecurrentCrissCross(8, 4, passes=2, residual=True)
    assert torch.equal(rcc(q, kv), kv) and torch.equal(rcc(q), q)
    with torch.no_grad():
        rcc.gammas.fill_(0.5)
    kv_req = kv.clone().requires_grad_(True)
    rcc(q, kv_req)[0, :, 0, 0].sum().backward()
    assert (kv_req.grad.abs().sum(1)[0] > 0).all()  # every key location reaches the corner
    u = torch.zeros(1, 1, 5, 6)
    u[0, 0, 2, 3] = 1e4  # one hopeless location
    with torch.no_grad():
        rcc.gammas.zero_()
    out = rcc(q, kv, key_log_scale=u, uncertainty_weight=1.0)
    assert torch.all(out[0, :, 2, 3] == 0) and torch.equal(out[0, :, 0, 0], kv[0, :, 0, 0])


def test_null_key_takes_the_weight_of_uniformly_uncertain_keys():
    ref = _seeded(CrissCrossAttention(4, 2), 7)
    block = CrissCrossAttention(4, 2, null_key=True).double()
    block.load_state_dict(ref.state_dict() | {"null_logit": torch.zeros((), dtype=torch.float64)})
    q, kv = _rand(1, 4, 3, 5, seed=8), _rand(1, 4, 3, 5, seed=9)
    with torch.no_grad():
        # with the null key at logit -inf it is the plain pass
        block.null_logit.fill_(float("-inf"))
        torch.testing.assert_close(block(q, kv), ref(q, kv))
        block.null_logit.zero_()
        # the null key is one more softmax entry with a zero value
        _, _, logits = _masked_full_attention(ref, q, kv)
        full = torch.cat([logits, torch.zeros(logits.shape[:-1] + (1,), dtype=logits.dtype)], -1)
        a = torch.softmax(full, -1)[..., :-1]
        v = ref.value(kv).flatten(2)
        expect = torch.einsum("nij,ncj->nci", a, v).view(1, 4, 3, 5)
        torch.testing.assert_close(block(q, kv), expect)
        # a bias that pushes EVERY key down sends the weight to the null key: output -> 0
        far = torch.full((1, 1, 3, 5), -60.0, dtype=torch.float64)
        assert float(block(q, kv, logit_bias=far).abs().max()) < 1e-12
        assert float(ref(q, kv, logit_bias=far).abs().max()) > 1e-3  # without it: unchanged mix
