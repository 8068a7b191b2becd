"""LCRN: the LC-aware repair network (kernel-prediction encoder-decoder).

A small U-Net with skip connections looks at the damaged shared feature S (N, C, H, W)
and predicts, at every location, a k x k kernel K (N, k*k, H, W) SHARED across channels
(the paper's "tensor-wise filter", K in R^{(k x k) x h x w}); the repaired feature is

    S_hat[c, y, x] = sum_{i,j} K[(i, j), y, x] * S[c, y + i - r, x + j - r],  r = k // 2,

with zero padding (``apply_kernels``). Optionally it also predicts a per-location
log-scale (N, 1, H, W) of a Laplace distribution over the repair error; V2VAM uses it to
down-weight uncertain repaired locations.

Kernel normalisation (design decision, ``kernel_norm``): default "none" - the kernel is
used as predicted, as in the paper's K = Conv(S). Reasons: (1) the lossy channel REPLACES
elements by noise over the whole value range, so the repair often has to pull values
down towards 0 (empty space) where all taps of the neighbourhood are too large; a
convex combination (softmax over taps) can never leave the range of its taps, an
unnormalised kernel can (sum < 1). (2) The identity is exactly representable, and the
kernel head is initialised to it (zero weights, bias 1 on the centre tap), so an untrained
LCRN passes features through unchanged: clean (p = 0) CAV features are not blurred and
the detector trains from a sane start. The L1 / NLL repair loss against the clean
feature anchors the output scale, so the missing normalisation does not drift.
"softmax" (convex combination over the taps, as burst-denoising KPNs) is kept as an
option for ablation; it is initialised with 0.9 of the weight on the centre tap.

Works for any H, W (odd included): the decoder resizes each upsampled map to its skip's
size before concatenation.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from ...config import ExperimentConfig
from ...errors import ConfigError, V2VLCError


class RepairInputError(V2VLCError):
    """Inputs of the repair network or its losses have inconsistent shapes."""


_KERNEL_NORMS = ("none", "softmax")


def apply_kernels(
    features: torch.Tensor, kernels: torch.Tensor, k: int, method: str = "shift"
) -> torch.Tensor:
    """Kernel-prediction filtering: out[n,c,y,x] = sum_{i,j} K[n, i*k+j, y, x] * S[n, c, y+i-r, x+j-r].

    Args:
        features: S (N, C, H, W).
        kernels: K (N, k*k, H, W), tap (i, j) at index i*k + j (row offset i - r, column j - r),
            shared across the C channels.
        k: odd kernel size.
        method: "shift" (sum over k*k shifted views of the zero-padded input; memory O(CHW))
            or "unfold" (one (N, C, k*k, H, W) tensor; same result, more memory).
    """
    if k < 1 or k % 2 == 0:
        raise RepairInputError(f"apply_kernels: kernel size must be a positive odd integer, got {k}")
    if features.dim() != 4 or kernels.dim() != 4:
        raise RepairInputError(
            f"apply_kernels: expected features (N,C,H,W) and kernels (N,k*k,H,W), got "
            f"{tuple(features.shape)} and {tuple(kernels.shape)}"
        )
    n, c, h, w = features.shape
    if kernels.shape != (n, k * k, h, w):
        raise RepairInputError(
            f"apply_kernels: kernels must have shape {(n, k * k, h, w)} for features {tuple(features.shape)}, "
            f"got {tuple(kernels.shape)}"
        )
    r = k // 2
    if method == "unfold":
        patches = F.unfold(features, k, padding=r).view(n, c, k * k, h, w)
        return (patches * kernels[:, None]).sum(2)
    if method != "shift":
        raise RepairInputError(f"apply_kernels: method must be 'shift' or 'unfold', got {method!r}")
    padded = F.pad(features, (r, r, r, r))
    out = None
    for i in range(k):
        for j in range(k):
            term = kernels[:, i * k + j : i * k + j + 1] * padded[:, :, i : i + h, j : j + w]
            out = term if out is None else out + term
    return out


def repair_l1_loss(repaired: torch.Tensor, clean: torch.Tensor) -> torch.Tensor:
    """The paper's repair loss L_LC: mean absolute error between repaired and clean features."""
    if repaired.shape != clean.shape:
        raise RepairInputError(
            f"repair_l1_loss: shapes differ, {tuple(repaired.shape)} vs {tuple(clean.shape)}"
        )
    return (repaired - clean).abs().mean()


def repair_laplace_nll(repaired: torch.Tensor, clean: torch.Tensor, log_scale: torch.Tensor) -> torch.Tensor:
    """Heteroscedastic repair loss: mean of |r - c| / b + log b with b = exp(log_scale)
    (the Laplace negative log-likelihood without its constant log 2). ``log_scale``
    (N, 1, H, W) is broadcast over channels. Its minimiser over b is b = |r - c| per location
    (mean over channels), so b learns the expected absolute repair error."""
    if repaired.shape != clean.shape:
        raise RepairInputError(
            f"repair_laplace_nll: shapes differ, {tuple(repaired.shape)} vs {tuple(clean.shape)}"
        )
    n, _, h, w = repaired.shape
    if log_scale is None or log_scale.shape != (n, 1, h, w):
        got = None if log_scale is None else tuple(log_scale.shape)
        raise RepairInputError(f"repair_laplace_nll: log_scale must be ({n}, 1, {h}, {w}), got {got}")
    err = (repaired - clean).abs()
    return (err * torch.exp(-log_scale) + log_scale).mean()


def _norm(ch: int) -> nn.GroupNorm:
    # GroupNorm: independent of the batch size and of how many agents a batch has
    groups = math.gcd(ch, 8)
    return nn.GroupNorm(groups, ch)


class _ConvBlock(nn.Sequential):
    def __init__(self, cin: int, cout: int):
        super().__init__(
            nn.Conv2d(cin, cout, 3, padding=1, bias=False),
            _norm(cout),
            nn.ReLU(inplace=True),
            nn.Conv2d(cout, cout, 3, padding=1, bias=False),
            _norm(cout),
            nn.ReLU(inplace=True),
        )


class UNetTrunk(nn.Module):
    """The repair networks' encoder-decoder with skip connections: (N, C, H, W) -> (N, base, H, W).

    Level l works at stride 2^l with base * 2^l channels; the decoder resizes each upsampled map
    to its skip's size, so any H, W (odd included) works."""

    def __init__(self, channels: int, base_channels: int, levels: int):
        super().__init__()
        widths = [base_channels * 2**i for i in range(levels)]
        self.enc = nn.ModuleList([_ConvBlock(channels, widths[0])])
        self.down = nn.ModuleList()
        for i in range(1, levels):
            self.down.append(nn.Conv2d(widths[i - 1], widths[i - 1], 3, stride=2, padding=1))
            self.enc.append(_ConvBlock(widths[i - 1], widths[i]))
        self.dec = nn.ModuleList(
            _ConvBlock(widths[i] + widths[i - 1], widths[i - 1]) for i in range(levels - 1, 0, -1)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips = []
        h = self.enc[0](x)
        for down, enc in zip(self.down, self.enc[1:]):
            skips.append(h)
            h = enc(down(h))
        for dec in self.dec:
            skip = skips.pop()
            h = F.interpolate(h, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            h = dec(torch.cat([h, skip], 1))
        return h


def _check_repair_args(kernel_size: int, levels: int, base_channels: int) -> None:
    """The arguments both repair networks share: an odd kernel size, 1..4 U-Net levels, a width."""
    if kernel_size < 1 or kernel_size % 2 == 0:
        raise ConfigError(f"model.lcrn.kernel_size: must be a positive odd integer, got {kernel_size}")
    if levels not in (1, 2, 3, 4):
        raise ConfigError(f"model.lcrn.levels: must be 1..4, got {levels}")
    if base_channels < 1:
        raise ConfigError(f"model.lcrn.base_channels: must be >= 1, got {base_channels}")


def _trunk_keys_hook(state_dict, prefix, *args):
    """Checkpoints written before the U-Net moved into ``trunk`` name its layers
    ``<prefix>enc.*`` / ``down.*`` / ``dec.*``; rename them so those checkpoints still load."""
    for key in [k for k in state_dict if k.startswith(prefix)]:
        rest = key[len(prefix):]
        if rest.split(".", 1)[0] in ("enc", "down", "dec"):
            state_dict[prefix + "trunk." + rest] = state_dict.pop(key)


class LCRN(nn.Module):
    """LC-aware repair network.

    Args:
        channels: C of the shared feature.
        kernel_size: k of the predicted per-location kernels (paper: 5).
        base_channels: width of the first U-Net level (doubles per level).
        levels: U-Net levels (2 or 3; level l works at stride 2^l).
        predict_uncertainty: also predict a per-location log-scale of the repair error.
        kernel_norm: "none" (default, see module docstring) or "softmax".
        max_log_scale: the log-scale is softly bounded to (-max, max) by max * tanh(raw / max).
    """

    def __init__(
        self,
        channels: int,
        kernel_size: int = 5,
        base_channels: int = 32,
        levels: int = 3,
        predict_uncertainty: bool = True,
        kernel_norm: str = "none",
        max_log_scale: float = 8.0,
    ):
        super().__init__()
        _check_repair_args(kernel_size, levels, base_channels)
        if kernel_norm not in _KERNEL_NORMS:
            raise ConfigError(f"model.lcrn.kernel_norm: {kernel_norm!r} is not one of {_KERNEL_NORMS}")
        if max_log_scale <= 0:
            raise ConfigError(f"model.lcrn: max_log_scale must be > 0, got {max_log_scale}")
        self.channels = channels
        self.kernel_size = kernel_size
        self.kernel_norm = kernel_norm
        self.predict_uncertainty = predict_uncertainty
        self.max_log_scale = float(max_log_scale)
        self.trunk = UNetTrunk(channels, base_channels, levels)
        self._register_load_state_dict_pre_hook(_trunk_keys_hook)
        kk = kernel_size * kernel_size
        self.kernel_head = nn.Conv2d(base_channels, kk, 1)
        nn.init.zeros_(self.kernel_head.weight)
        with torch.no_grad():
            bias = torch.zeros(kk)
            if kernel_norm == "none":
                bias[kk // 2] = 1.0  # exact identity at initialisation
            elif kk > 1:
                bias[kk // 2] = math.log(0.9 * (kk - 1) / 0.1)  # softmax weight 0.9 on the centre tap
            self.kernel_head.bias.copy_(bias)
        self.scale_head = nn.Conv2d(base_channels, 1, 1) if predict_uncertainty else None

    def predict(self, x: torch.Tensor):
        """Return (kernels (N, k*k, H, W) after normalisation, raw log-scale or None)."""
        h = self.trunk(x)
        kernels = self.kernel_head(h)
        if self.kernel_norm == "softmax":
            kernels = torch.softmax(kernels, dim=1)
        log_scale = None
        if self.scale_head is not None:
            m = self.max_log_scale
            log_scale = m * torch.tanh(self.scale_head(h) / m)
        return kernels, log_scale

    def forward(self, x: torch.Tensor):
        """Repair damaged features x (N, C, H, W) -> (repaired (N, C, H, W), log_scale (N, 1, H, W) or None)."""
        if x.dim() != 4 or x.shape[1] != self.channels:
            raise RepairInputError(f"LCRN: expected input (N, {self.channels}, H, W), got {tuple(x.shape)}")
        if x.shape[0] == 0:
            empty = x.new_zeros((0, 1) + tuple(x.shape[2:])) if self.predict_uncertainty else None
            return x, empty
        kernels, log_scale = self.predict(x)
        return apply_kernels(x, kernels, self.kernel_size), log_scale


def lost_mask_bce(lost_logits: torch.Tensor, lost_mask: torch.Tensor) -> torch.Tensor:
    """Mean binary cross-entropy of the element-aware LCRN's lost/kept logits (N, C, H, W)
    against the channel's true mask of replaced elements (N, C, H, W) bool."""
    if lost_logits.shape != lost_mask.shape:
        raise RepairInputError(
            f"lost_mask_bce: shapes differ, {tuple(lost_logits.shape)} vs {tuple(lost_mask.shape)}"
        )
    return F.binary_cross_entropy_with_logits(lost_logits, lost_mask.to(lost_logits.dtype))


class _KeptStage(nn.Module):
    """One detection stage of ElementLCRN: a U-Net over its input, then one small MLP per channel
    (grouped 1x1 convs) on channel c's element x, x over the map's maximum, log x, [x == 0] and
    ``context`` features the U-Net decodes for c -> kept logit of every element. Each channel has
    its own clean distribution, so each gets its own threshold function."""

    own_inputs = 4

    def __init__(self, in_channels: int, channels: int, base_channels: int, levels: int, hidden: int, context: int):
        super().__init__()
        self.context = context
        self.trunk = UNetTrunk(in_channels, base_channels, levels)
        self.context_head = nn.Conv2d(base_channels, context * channels, 1)
        self.kept_head = nn.Sequential(
            nn.Conv2d((self.own_inputs + context) * channels, hidden * channels, 1, groups=channels),
            nn.ReLU(inplace=True),
            nn.Conv2d(hidden * channels, channels, 1, groups=channels),
        )

    def forward(self, inp: torch.Tensor, own: torch.Tensor):
        """inp: the U-Net's input; own (N, C, 4, H, W) the per-element inputs -> (logits, trunk output)."""
        h = self.trunk(inp)
        n, c, _, hh, ww = own.shape
        ctx = self.context_head(h).view(n, c, self.context, hh, ww)
        return self.kept_head(torch.cat([own, ctx], 2).view(n, -1, hh, ww)), h


class ElementLCRN(nn.Module):
    """Element-aware LC repair network (our design; ``lcrn.design: element``).

    Why not the paper's kernel alone: the Lossy channel replaces single ELEMENTS (one channel at
    one location) by noise, and the paper's kernel is shared by all C channels of a location, so
    it can only weight whole neighbourhoods - it cannot drop the noisy channels of a location and
    keep its clean ones. Trained under loss it learned to shrink everything (kernels summing to
    ~0.08: the zero predictor; shared/notes/lossy-feature-statistics.md). Noise is, however, very
    detectable per element (a clean zero that turned positive, a value far above the clean
    distribution), so this network predicts per element:

        k[n,c,y,x] = sigmoid(kept logit)   probability that the element arrived intact
        fill       = ReLU(K * (k . S) + D)  K: the paper's per-location k x k kernel, applied to
                                            the KEPT part of the input only; D: a per-element
                                            correction decoded from the U-Net (zero at init)
        S_hat      = k . S + (1 - k) . fill

    Kept elements pass through unchanged, lost ones are rebuilt from kept neighbours and from the
    other channels. The kept probabilities come from ``stages`` detection stages (``_KeptStage``):
    stage 1 looks at the damaged feature; every later stage at [k . S, k] of the stage before,
    where the noise it found is already removed, so its context is far cleaner (measured on real
    shared features: shared/notes/lossy-feature-statistics.md). Every stage's logits are trained by a BCE
    against the channel's true mask (``lost_mask_bce``; the mask is known in training), the
    repaired feature by the paper's L1.

    The uncertainty it exports is ``log_scale = -log(mean_c k)``: minus the log of the predicted
    share of intact channels at each location (0 on a clean location, up to -log(1e-3) where
    everything is lost), so V2VAM's bias ``-s log_scale`` and gate ``exp(-s log_scale)`` weigh
    each CAV location by (intact share)^s.
    """

    min_kept_share = 1e-3
    known_logit = 20.0   # |kept logit| of a known erasure

    def __init__(self, channels: int, kernel_size: int = 5, base_channels: int = 32, levels: int = 3,
                 predict_uncertainty: bool = True, hidden: int = 16, context: int = 8, stages: int = 2):
        super().__init__()
        _check_repair_args(kernel_size, levels, base_channels)
        if stages < 1:
            raise ConfigError(f"model.lcrn.stages: must be >= 1, got {stages}")
        self.channels = channels
        self.kernel_size = kernel_size
        self.predict_uncertainty = predict_uncertainty
        self.stages = nn.ModuleList(
            _KeptStage(channels if i == 0 else 2 * channels, channels, base_channels, levels, hidden, context)
            for i in range(stages))
        kk = kernel_size * kernel_size
        self.kernel_head = nn.Conv2d(base_channels, kk, 1)
        nn.init.zeros_(self.kernel_head.weight)
        with torch.no_grad():
            self.kernel_head.bias.fill_(1.0 / kk)  # fill starts as the mean of the kept neighbourhood
        self.fill_head = nn.Conv2d(base_channels, channels, 1)
        nn.init.zeros_(self.fill_head.weight)
        nn.init.zeros_(self.fill_head.bias)

    def repair_parts(self, x: torch.Tensor, erased: torch.Tensor | None = None) -> dict:
        """All outputs for damaged features x (N, C, H, W): ``repaired``, ``kept`` (N, C, H, W)
        probabilities of the last stage, ``lost_logits`` (N, C, H, W) (minus its kept logits),
        ``lost_logits_stages`` (every stage's), ``log_scale`` (N, 1, H, W) or None. ``erased``
        (N, C, H, W) bool: elements the receiver knows were lost (their bytes never arrived):
        every stage's kept probability is 0 there, and the fill rebuilds them."""
        if x.dim() != 4 or x.shape[1] != self.channels:
            raise RepairInputError(f"ElementLCRN: expected input (N, {self.channels}, H, W), got {tuple(x.shape)}")
        if erased is not None:
            if tuple(erased.shape) != tuple(x.shape):
                raise RepairInputError(f"ElementLCRN: erased mask {tuple(erased.shape)} does not match {tuple(x.shape)}")
            erased = erased.to(torch.bool)
        top = x.detach().amax(dim=(1, 2, 3), keepdim=True).clamp_min(1e-6)
        # the shared feature is a ReLU output, exactly 0 at half its elements, while the channel's
        # noise is continuous and never exactly 0: [x == 0] marks an element as intact for sure
        own = torch.stack([x, x / top, torch.log(x.clamp_min(1e-3)), (x == 0).to(x.dtype)], 2)
        inp = x
        lost_stages = []
        for stage in self.stages:
            kept_logits, h = stage(inp, own)
            if erased is not None:   # known: lost for sure (the BCE sees a confident logit)
                kept_logits = kept_logits.masked_fill(erased, -self.known_logit)
            lost_stages.append(-kept_logits)
            kept = torch.sigmoid(kept_logits)
            if erased is not None:   # exactly 0: no ~1e-9 gradients through the sigmoid (denormals: 10x slower)
                kept = kept.masked_fill(erased, 0.0)
            inp = torch.cat([kept * x, kept], 1)
        kept_part = kept * x
        fill = F.relu(apply_kernels(kept_part, self.kernel_head(h), self.kernel_size) + self.fill_head(h))
        repaired = kept_part + (1.0 - kept) * fill
        log_scale = None
        if self.predict_uncertainty:
            share = kept.mean(1, keepdim=True).clamp_min(self.min_kept_share)
            log_scale = -torch.log(share)
        return {"repaired": repaired, "kept": kept, "lost_logits": lost_stages[-1],
                "lost_logits_stages": tuple(lost_stages), "log_scale": log_scale}

    def forward(self, x: torch.Tensor, erased: torch.Tensor | None = None):
        """Repair damaged features x (N, C, H, W) (``erased``: :meth:`repair_parts`) ->
        (repaired (N, C, H, W), log_scale (N, 1, H, W) or None)."""
        if x.dim() == 4 and x.shape[0] == 0:
            empty = x.new_zeros((0, 1) + tuple(x.shape[2:])) if self.predict_uncertainty else None
            return x, empty
        parts = self.repair_parts(x, erased)
        return parts["repaired"], parts["log_scale"]


def build_lcrn(cfg: ExperimentConfig) -> nn.Module:
    """The repair network of ``cfg.lcrn.design``: the paper's kernel LCRN or our element-aware one."""
    c = cfg.feature_shape[0]
    lc = cfg.lcrn
    if lc.design == "element":
        return ElementLCRN(c, kernel_size=lc.kernel_size, base_channels=lc.base_channels,
                           predict_uncertainty=lc.uncertainty)
    return LCRN(c, kernel_size=lc.kernel_size, base_channels=lc.base_channels, predict_uncertainty=lc.uncertainty)
