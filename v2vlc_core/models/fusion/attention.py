"""Criss-cross attention (CCNet style), generic over query source and key/value source.

For every position (y, x) a criss-cross attention pass attends over the H + W - 1 key
positions that share its row or its column (the position itself counted once: the
column branch excludes row y), with scaled dot-product logits and ONE softmax over the
row and column keys together. Nothing of size (HW)^2 is ever built: the row logits are an
(N, H, W, W) tensor and the column logits an (N, H, W, H) tensor.

Design decisions (paper: LCRN + V2VAM, Eq. intra / inter attention):
- CrissCrossAttention itself has no residual and no learnable gamma: the paper's A_intra and
  A_inter are plain attention
  outputs, and V2VAM sums them before its pooling + conv head, so the module returns just
  the attended value. (CCNet adds ``gamma * out + x``; the paper does not.)
- ``logit_bias`` is a per-KEY-location additive bias (N, 1, H, W); V2VAM uses it to
  subtract a learned multiple of the repair uncertainty from the inter-vehicle logits.
- ``carry``: an optional per-key scalar map c (N, 1, H, W). The pass also returns
  sum_j a_j c_j, the attention-weighted mean of c over the same keys. V2VAM carries the
  LCRN log-scale u = log b this way: the carried value is the log of the attention-weighted
  geometric mean of the repair scales that went into each attended value, which the second
  pass uses as the uncertainty of its keys. (We tried log sum_j a_j b_j, the bound on the
  mixed absolute error, first: with precision weighting a_j ~ 1/b_j the product a_j b_j no
  longer vanishes for an ignored location, so the CONTENT of a hugely uncertain location
  leaked into pass 2 through its logit. The linear carry gives a location with ~0 weight
  ~0 influence, whatever it holds.)

Two passes give every output position a path to every input position. For SELF attention
(query source = key/value source) pass 2 uses pass 1's output as query and key/value, as
CCNet's recurrence does. For CROSS attention the query stays the ORIGINAL query feature
(the ego) in both passes and pass 2's key/value is pass 1's output: pass 1 gathers each
column/row of the other feature into the cross positions, pass 2 gathers those, so
out2[y0, x0] depends on kv[y, x] for every (y, x). (Feeding pass 1's output back as the
query while keeping kv fixed would NOT give full context: the values of pass 2 would still
come only from the cross of (y0, x0).)
"""

from __future__ import annotations

import math

import torch
from torch import nn

from ...errors import V2VLCError


class AttentionInputError(V2VLCError):
    """Inputs of an attention module have inconsistent shapes."""


def _check_maps(name: str, t: torch.Tensor | None, n: int, h: int, w: int) -> None:
    if t is None:
        return
    if t.dim() != 4 or t.shape[0] != n or t.shape[1] != 1 or t.shape[2:] != (h, w):
        raise AttentionInputError(
            f"criss-cross attention: {name} must have shape ({n}, 1, {h}, {w}), got {tuple(t.shape)}"
        )


def criss_cross_logits(
    q: torch.Tensor, k: torch.Tensor, logit_bias: torch.Tensor | None = None
) -> torch.Tensor:
    """Joint criss-cross logits (N, H, W, W + H) for projected queries/keys (N, d, H, W).

    Entry [..., :W] is the row key (y, x'), entry [..., W + y'] the column key (y', x); the
    column entry of the query's own row is -inf (the position is counted once, in the row).
    Logits are scaled by 1/sqrt(d) and ``logit_bias`` (N, 1, H, W) is added per key location.
    """
    n, d, h, w = q.shape
    scale = 1.0 / math.sqrt(d)
    row = torch.einsum("ndyx,ndyw->nyxw", q, k) * scale  # key (y, w)
    col = torch.einsum("ndyx,ndzx->nyxz", q, k) * scale  # key (z, x)
    if logit_bias is not None:
        b = logit_bias[:, 0]  # (N, H, W) indexed [n, y, x] of the key
        row = row + b[:, :, None, :]  # key (y, w): b[n, y, w]
        col = col + b.transpose(1, 2)[:, None, :, :]  # key (z, x): b[n, z, x] -> [n, 1, x, z]
    diag = torch.eye(h, dtype=torch.bool, device=q.device)[:, None, :]  # (H, 1, H): z == y
    col = col.masked_fill(diag, float("-inf"))
    return torch.cat([row, col], dim=-1)


def criss_cross_aggregate(weights: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Apply joint criss-cross weights (N, H, W, W + H) to values (N, C, H, W) -> (N, C, H, W)."""
    w = v.shape[-1]
    a_row, a_col = weights[..., :w], weights[..., w:]
    return torch.einsum("nyxw,ncyw->ncyx", a_row, v) + torch.einsum("nyxz,nczx->ncyx", a_col, v)


class CrissCrossAttention(nn.Module):
    """One criss-cross attention pass: Q from ``query_feat``, K and V from ``kv_feat``.

    Args:
        channels: C of both inputs and of the output (V keeps C channels, as in the paper).
        qk_channels: d_k of the query/key projections (default C // 8, at least 1, as CCNet).
        null_key: add one key with a learned logit (from 0) and a zero value to every softmax.
            A logit bias only moves keys relative to each other; with the null key, keys that
            are ALL down-weighted (a CAV whose whole cross is uncertain) give their weight to
            nothing, so the pass outputs ~0 instead of a mix of unreliable values.
    """

    def __init__(self, channels: int, qk_channels: int | None = None, null_key: bool = False):
        super().__init__()
        if channels < 1:
            raise AttentionInputError(f"CrissCrossAttention: channels must be >= 1, got {channels}")
        d = qk_channels if qk_channels is not None else max(1, channels // 8)
        self.channels = channels
        self.qk_channels = d
        self.query = nn.Conv2d(channels, d, 1)
        self.key = nn.Conv2d(channels, d, 1)
        self.value = nn.Conv2d(channels, channels, 1)
        self.null_logit = nn.Parameter(torch.zeros(())) if null_key else None

    def attention_weights(
        self, query_feat: torch.Tensor, kv_feat: torch.Tensor, logit_bias: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Softmax weights (N, H, W, W + H) of the criss-cross keys; with the null key they sum
        to 1 minus the null key's weight."""
        logits = self.attention_logits(query_feat, kv_feat, logit_bias)
        if self.null_logit is None:
            return torch.softmax(logits, dim=-1)
        null = self.null_logit.expand(logits.shape[:-1] + (1,))
        return torch.softmax(torch.cat([logits, null], dim=-1), dim=-1)[..., :-1]

    def attention_logits(
        self, query_feat: torch.Tensor, kv_feat: torch.Tensor, logit_bias: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Joint row+column logits (N, H, W, W + H) (see ``criss_cross_logits``)."""
        return criss_cross_logits(self.query(query_feat), self.key(kv_feat), logit_bias)

    def forward(
        self,
        query_feat: torch.Tensor,
        kv_feat: torch.Tensor,
        logit_bias: torch.Tensor | None = None,
        carry: torch.Tensor | None = None,
    ):
        """Attend from ``query_feat`` (N, C, H, W) over the criss-cross of ``kv_feat`` (N, C, H, W).

        Returns the attended value (N, C, H, W); when ``carry`` (N, 1, H, W) is
        given, returns ``(attended, carried)`` with carried = sum_j a_j carry_j (N, 1, H, W).
        """
        if query_feat.dim() != 4 or query_feat.shape != kv_feat.shape:
            raise AttentionInputError(
                "criss-cross attention: query_feat and kv_feat must both be (N, C, H, W) of the same "
                f"shape, got {tuple(query_feat.shape)} and {tuple(kv_feat.shape)}"
            )
        n, c, h, w = kv_feat.shape
        if c != self.channels:
            raise AttentionInputError(f"criss-cross attention: expected {self.channels} channels, got {c}")
        _check_maps("logit_bias", logit_bias, n, h, w)
        _check_maps("carry", carry, n, h, w)
        weights = self.attention_weights(query_feat, kv_feat, logit_bias)
        out = criss_cross_aggregate(weights, self.value(kv_feat))
        if carry is None:
            return out
        return out, criss_cross_aggregate(weights, carry)


class RecurrentCrissCross(nn.Module):
    """``passes`` consecutive criss-cross attention modules (own weights each, as the paper's
    "two consecutive CC attention modules"); two passes give full-image context.

    Self mode (``kv_feat`` None): pass p attends from its input over its input; the next
    pass takes the output as both query and key/value (CCNet recurrence).
    Cross mode: every pass takes its query from the ORIGINAL ``query_feat``; pass 1 takes
    key/value from ``kv_feat``, later passes from the previous pass's output (see the module
    docstring for why this keeps the full-context property).

    Uncertainty: ``key_log_scale`` (N, 1, H, W) is a log-domain per-key uncertainty of the
    key/value source; each pass gets the logit bias ``-uncertainty_weight * u_p`` with
    u_1 = key_log_scale and u_{p+1} the attention-weighted mean of u_p (``carry``).

    Receptive field: self mode, every output sees every input after two passes. Cross
    mode, every output sees every ``kv_feat`` location after two passes, and the query
    feature at its own criss-cross (V2VAM's intra branch supplies the full ego context).
    """

    def __init__(self, channels: int, qk_channels: int | None = None, passes: int = 2, residual: bool = False,
                 null_key: bool = False):
        super().__init__()
        if passes < 1:
            raise AttentionInputError(f"RecurrentCrissCross: passes must be >= 1, got {passes}")
        self.passes = passes
        self.residual = bool(residual)
        self.blocks = nn.ModuleList(CrissCrossAttention(channels, qk_channels, null_key) for _ in range(passes))
        # CCNet's module form: out = kv + gamma * attention(q, kv), gamma learned from 0, so an
        # untrained module passes its key/value source through instead of mixing every location
        # with its whole row and column (which erases localisation and stalls detector training).
        self.gammas = nn.Parameter(torch.zeros(passes)) if self.residual else None

    def forward(
        self,
        query_feat: torch.Tensor,
        kv_feat: torch.Tensor | None = None,
        key_log_scale: torch.Tensor | None = None,
        uncertainty_weight: torch.Tensor | float = 1.0,
    ) -> torch.Tensor:
        """Run all passes; returns (N, C, H, W)."""
        self_mode = kv_feat is None
        x_q = query_feat
        x_kv = query_feat if self_mode else kv_feat
        u = key_log_scale
        out = x_kv
        for i, block in enumerate(self.blocks):
            last = i == len(self.blocks) - 1
            if u is None:
                out = block(x_q, x_kv)
            elif last or self.residual:
                # With the residual every location keeps its identity, so its uncertainty stays
                # its own (no carry); without it the next pass's keys are mixtures (carry).
                out = block(x_q, x_kv, logit_bias=-uncertainty_weight * u)
            else:
                out, u = block(x_q, x_kv, logit_bias=-uncertainty_weight * u, carry=u)
            if self.residual:
                skip = x_kv
                if u is not None:
                    # precision gate of the pass-through: min(1, b^-s); confident locations
                    # (b <= 1) pass unchanged, a location with huge b contributes nothing
                    skip = skip * torch.exp(-uncertainty_weight * torch.relu(u))
                out = skip + self.gammas[i] * out
            x_kv = out
            if self_mode:
                x_q = out
        return out
