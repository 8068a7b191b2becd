"""V2VAM: the paper's V2V attention module (intra-vehicle + uncertainty-aware inter-vehicle
attention, each with two consecutive criss-cross attention passes, then F = max-pool +
avg-pool + conv + BN + ReLU).

    A_intra = CC2(CC1(H_e, H_e))                        Q, K, V from the ego
    A_inter = sum_i CC2'(H_e, CC1'(H_e, H_s_i))         Q from the ego, K, V from CAV i
    A_out   = ReLU(BN(conv([maxpool(A), avgpool(A)]))),  A = A_intra + A_inter

Uncertainty-aware inter-vehicle attention (the paper names it but does not define it; our
design): the LCRN predicts a per-location Laplace scale b = exp(log_scale) of its repair
(trained by a heteroscedastic NLL, ``lcrn.repair_laplace_nll``). The inter-vehicle logits
of every key location of CAV i get the bias ``-s * log b_i(y, x)`` with a learned
s = softplus(alpha) > 0 (initialised to 1). Because softmax(l - s log b) is proportional to
exp(l) * b^(-s), this is precision weighting of the keys: s = 1 weights each repaired
location by its inverse expected absolute error, s = 2 by inverse variance, and a location
with huge uncertainty gets (near) zero weight. The second pass's keys are first-pass
outputs (mixes of CAV locations); their uncertainty is carried as sum_j a_j log b_j (the
log of the attention-weighted geometric mean of the mixed scales), so the second pass is
uncertainty aware too and a location pass 1 ignored has no influence on pass 2. Switch: ``uncertainty=False``, or no uncertainty given (LCRN off), drops the bias.

Ablations (paper Table: "V2VAM w/o Intra", "V2VAM w/o Inter"): removing a branch replaces
its attention by the identity map (each location attends only to itself, raw features):
- intra=False: A_intra := H_e. The ego feature still enters (as it must: an ego-only
  frame would otherwise carry no information at all), without intra-vehicle context.
  ``intra_off="zero"`` gives A_intra := 0 instead (ego only through the inter queries).
- inter=False: A_inter := sum_i H_s_i (CAV features fused without attention or
  uncertainty). ``inter_off="zero"`` gives A_inter := 0 (CAVs unused; close to No Fusion).
A sample without CAVs gets A_inter = 0 in every mode.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from ...errors import ConfigError
from ..agents import cav_uncertainty, check_record_len, ego_indices, non_ego_mask, sample_index
from .attention import RecurrentCrissCross
from .state_norm import ChannelStateNorm

_OFF_MODES = ("identity", "zero")


class V2VAM(nn.Module):
    """V2V attention module; ``forward(features (A,C,H,W), record_len (B,), uncertainty=None)
    -> (B, C, H, W)``. ``uncertainty``: LCRN log-scale maps, (A, 1, H, W) with ego rows
    ignored, or (A - B, 1, H, W) for the non-ego agents in stacking order.

    Args:
        channels: C.
        intra / inter / uncertainty: switches of the three parts (see module docstring).
        passes: criss-cross passes per branch (2 = full context, the paper).
        qk_channels: d_k of the query/key projections (default C // 8).
        intra_off / inter_off: "identity" (default) or "zero", what replaces a removed branch.
        pool_kernel: window of the stride-1 max and average pooling of F.
        out_kernel: kernel of F's conv (2C -> C) followed by ReLU.
        uncertainty_init: initial s of the uncertainty bias (> 0).
        residual: CCNet's module form for each criss-cross pass, ``kv + gamma * attention`` with
            gamma learned from 0 (the paper adopts CCNet's CC modules; its formulas show the
            attention only). In the inter branch the pass-through of CAV i is gated by
            min(1, b_i^-s), so uncertain repaired locations are down-weighted there too.
            ``residual=False`` is the bare formula.
        inter_residual: with ``residual``, keep the pass-through in the inter branch too (default).
            False: the inter branch is the paper's bare A_inter while intra keeps its residual. Why
            it matters: without LCRN nothing gates the pass-through, so the raw (possibly corrupted)
            CAV feature always enters A; measured on the twin (Scheme II, V2VAM without LCRN,
            detection loss / validation AP@0.5 after 3 epochs): 1.22 / 0.10 with it, 0.93 / 0.25
            without it. With LCRN (pass-through gated) no gain: 0.73 / 0.41 vs 0.65 / 0.37 after 4.
        out_norm: BatchNorm between F's conv and its ReLU (default; the backbone's conv form).
        null_key: the inter branch's softmax gets a null key (zero value, learned logit), so a
            CAV whose keys are all uncertain contributes ~nothing (``attention.CrissCrossAttention``);
            with the uncertainty gate on the pass-through, a fully lost CAV then leaves A_inter ~0,
            the ego-only output.
        clean_norm: F's batch norm keeps a second set of running statistics for frames whose CAVs
            all arrived intact (``state_norm.ChannelStateNorm``; needs ``out_norm``).
    """

    def __init__(
        self,
        channels: int,
        intra: bool = True,
        inter: bool = True,
        uncertainty: bool = True,
        passes: int = 2,
        qk_channels: int | None = None,
        intra_off: str = "identity",
        inter_off: str = "identity",
        pool_kernel: int = 3,
        out_kernel: int = 3,
        uncertainty_init: float = 1.0,
        residual: bool = True,
        out_norm: bool = True,
        inter_residual: bool = True,
        null_key: bool = False,
        clean_norm: bool = False,
    ):
        super().__init__()
        for key, val in (("intra_off", intra_off), ("inter_off", inter_off)):
            if val not in _OFF_MODES:
                raise ConfigError(f"fusion.{key}: {val!r} is not one of {_OFF_MODES}")
        for key, val in (("pool_kernel", pool_kernel), ("out_kernel", out_kernel)):
            if val < 1 or val % 2 == 0:
                raise ConfigError(f"fusion.{key}: must be a positive odd integer, got {val}")
        if clean_norm and not out_norm:
            raise ConfigError("fusion.clean_norm: needs fusion.out_norm (the batch norm whose statistics it splits)")
        if uncertainty_init <= 0:
            raise ConfigError(f"fusion.uncertainty_init: must be > 0, got {uncertainty_init}")
        self.channels = channels
        self.use_intra = bool(intra)
        self.use_inter = bool(inter)
        self.use_uncertainty = bool(uncertainty)
        self.intra_off = intra_off
        self.inter_off = inter_off
        self.pool_kernel = pool_kernel
        self.intra_att = RecurrentCrissCross(channels, qk_channels, passes, residual) if self.use_intra else None
        self.inter_att = (RecurrentCrissCross(channels, qk_channels, passes, residual and inter_residual, null_key)
                          if self.use_inter else None)
        if self.use_inter and self.use_uncertainty:
            # softplus^-1(init): s = softplus(alpha) stays positive while training
            self.uncertainty_alpha = nn.Parameter(torch.tensor(math.log(math.expm1(uncertainty_init))))
        else:
            self.register_parameter("uncertainty_alpha", None)
        self.out_conv = nn.Conv2d(2 * channels, channels, out_kernel, padding=out_kernel // 2,
                                  bias=not out_norm)
        # BatchNorm between F's conv and its ReLU, as every conv of the PointPillars backbone has:
        # A = A_intra + sum_i A_inter_i grows with the number of CAVs, and without it the head
        # sees a differently scaled feature for every CAV count (measured: far slower training).
        if clean_norm:
            self.out_norm = ChannelStateNorm(channels, eps=1e-3, momentum=0.01)
        else:
            self.out_norm = nn.BatchNorm2d(channels, eps=1e-3, momentum=0.01) if out_norm else nn.Identity()

    def uncertainty_weight(self) -> torch.Tensor | None:
        """The learned s > 0 multiplying log b in the inter-attention logit bias (None if off)."""
        return None if self.uncertainty_alpha is None else F.softplus(self.uncertainty_alpha)

    # The three steps of forward. The runtime's ego (runtime.ego.EgoProcessor) calls them one
    # CAV at a time as features arrive: A_intra needs only the ego, each A_inter term only the
    # ego and that CAV, so only ``combine`` waits for the last CAV.
    def ego_context(self, ego: torch.Tensor) -> torch.Tensor:
        """A_intra of the egos (B, C, H, W) (the identity or zeros without the intra branch)."""
        if self.use_intra:
            return self.intra_att(ego)
        return ego if self.intra_off == "identity" else torch.zeros_like(ego)

    def cav_term(self, ego: torch.Tensor, cav: torch.Tensor, log_scale: torch.Tensor | None = None) -> torch.Tensor:
        """Each CAV's term of A_inter (N, C, H, W): CAV features (N, C, H, W), the ego of each
        one's sample (N, C, H, W), LCRN log-scales (N, 1, H, W) or None (ignored without
        ``uncertainty``)."""
        if not self.use_inter:
            return cav if self.inter_off == "identity" else torch.zeros_like(cav)
        u = log_scale if self.use_uncertainty else None
        s = self.uncertainty_weight() if u is not None else 1.0
        return self.inter_att(ego, cav, key_log_scale=u, uncertainty_weight=s)

    def combine(self, a_intra: torch.Tensor, a_inter: torch.Tensor, clean: torch.Tensor | None = None) -> torch.Tensor:
        """F(A_intra + A_inter): max-pool + avg-pool, conv, BN, ReLU -> (B, C, H, W). ``clean`` (B,)
        bool: the samples whose CAVs all arrived intact (used by a ``clean_norm`` batch norm only)."""
        fused = a_intra + a_inter
        k, p = self.pool_kernel, self.pool_kernel // 2
        pooled = torch.cat(
            [
                F.max_pool2d(fused, k, stride=1, padding=p),
                F.avg_pool2d(fused, k, stride=1, padding=p, count_include_pad=False),
            ],
            dim=1,
        )
        conv = self.out_conv(pooled)
        normed = self.out_norm(conv, clean) if isinstance(self.out_norm, ChannelStateNorm) else self.out_norm(conv)
        return F.relu(normed)

    def forward(self, features, record_len, uncertainty=None, clean=None):
        rl = check_record_len(features, record_len)
        ego = features[ego_indices(rl)]
        a_intra = self.ego_context(ego)
        cav = non_ego_mask(rl)
        cav_feat = features[cav]
        a_inter = torch.zeros_like(ego)
        if cav_feat.shape[0] > 0:
            u = (cav_uncertainty(uncertainty, rl, tuple(features.shape))
                 if self.use_inter and self.use_uncertainty else None)
            cav_sid = sample_index(rl)[cav]
            a_inter = a_inter.index_add(0, cav_sid, self.cav_term(ego[cav_sid], cav_feat, u))
        return self.combine(a_intra, a_inter, clean)
