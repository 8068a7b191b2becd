"""Cooperative-batch helpers, the baseline fusion modules and the fusion registry.

A cooperative batch stacks the agents of all samples along dim 0: features (A, C, H, W)
with ``record_len`` (B,) the number of agents of each sample; the FIRST agent of each
sample is its ego. Every fusion module has
``forward(features, record_len, uncertainty=None) -> (B, C, H, W)``; baselines accept and
ignore ``uncertainty`` (only V2VAM uses it).

Registry names (``build_fusion``): "none", "avefuse", "fcooper", "attfuse", "v2vnet",
"v2vam" (options intra / inter / uncertainty / passes / ...; see ``models.v2vam.V2VAM``).
All modules here are vectorised over the batch with index_add / index_reduce: no Python
loop over samples, and no mixing of agents across samples.
"""

from __future__ import annotations

import inspect
import math

import torch
from torch import nn

from ..errors import ConfigError, V2VLCError


class FusionInputError(V2VLCError):
    """Features / record_len / uncertainty of a fusion call are inconsistent."""


# --------------------------------------------------------------------------- batch helpers
def check_record_len(features: torch.Tensor, record_len: torch.Tensor | list[int]) -> torch.Tensor:
    """Validate ``record_len`` against features (A, C, H, W); return it as a 1-D int64 tensor
    on the features' device. Raises FusionInputError when a sample has no agent or the
    counts do not add up to A."""
    if features.dim() != 4:
        raise FusionInputError(f"fusion: features must be (A, C, H, W), got shape {tuple(features.shape)}")
    rl = torch.as_tensor(record_len, dtype=torch.long, device=features.device).reshape(-1)
    if rl.numel() == 0:
        raise FusionInputError("fusion: record_len is empty (no sample in the batch)")
    if bool((rl < 1).any()):
        raise FusionInputError(f"fusion: record_len entries must be >= 1 (the ego), got {rl.tolist()}")
    if int(rl.sum()) != features.shape[0]:
        raise FusionInputError(
            f"fusion: record_len sums to {int(rl.sum())} but features hold {features.shape[0]} agents"
        )
    return rl


def ego_indices(record_len: torch.Tensor) -> torch.Tensor:
    """Row index (B,) of each sample's ego in the stacked agent dimension."""
    return torch.cumsum(record_len, 0) - record_len


def sample_index(record_len: torch.Tensor) -> torch.Tensor:
    """Sample id (A,) of every stacked agent."""
    return torch.repeat_interleave(torch.arange(record_len.numel(), device=record_len.device), record_len)


def non_ego_mask(record_len: torch.Tensor) -> torch.Tensor:
    """Bool (A,): True for the non-ego agents (CAVs)."""
    mask = torch.ones(int(record_len.sum()), dtype=torch.bool, device=record_len.device)
    mask[ego_indices(record_len)] = False
    return mask


def split_by_sample(features: torch.Tensor, record_len: torch.Tensor | list[int]) -> list[torch.Tensor]:
    """Split stacked agents (A, ...) into one (n_i, ...) view per sample."""
    rl = torch.as_tensor(record_len, dtype=torch.long).reshape(-1)
    if bool((rl < 1).any()) or int(rl.sum()) != features.shape[0]:
        raise FusionInputError(
            f"fusion: record_len {rl.tolist()} does not split {features.shape[0]} stacked agents"
        )
    return list(torch.split(features, [int(n) for n in rl.tolist()], dim=0))


def pad_by_sample(features: torch.Tensor, record_len: torch.Tensor | list[int]):
    """Regroup stacked agents (A, C, H, W) into (B, L, C, H, W), L = max agents, zero padded,
    with a bool mask (B, L) of the real agents (vectorised scatter)."""
    rl = check_record_len(features, record_len)
    b, L = rl.numel(), int(rl.max())
    sid = sample_index(rl)
    slot = torch.arange(features.shape[0], device=features.device) - ego_indices(rl)[sid]
    out = features.new_zeros((b, L) + tuple(features.shape[1:]))
    out[sid, slot] = features
    mask = torch.zeros(b, L, dtype=torch.bool, device=features.device)
    mask[sid, slot] = True
    return out, mask


def cav_uncertainty(
    uncertainty: torch.Tensor | None, record_len: torch.Tensor, shape: tuple[int, ...]
) -> torch.Tensor | None:
    """Normalise an uncertainty argument to the non-ego agents: accepts (A, 1, H, W) (ego rows
    ignored) or (A - B, 1, H, W) (non-ego agents in stacking order); returns (A - B, 1, H, W)."""
    if uncertainty is None:
        return None
    a, _, h, w = shape
    n_cav = a - record_len.numel()
    if uncertainty.dim() != 4 or uncertainty.shape[1] != 1 or uncertainty.shape[2:] != (h, w):
        raise FusionInputError(
            f"fusion: uncertainty must be (N, 1, {h}, {w}), got {tuple(uncertainty.shape)}"
        )
    if uncertainty.shape[0] == a and a != n_cav:
        return uncertainty[non_ego_mask(record_len)]
    if uncertainty.shape[0] == n_cav:
        return uncertainty
    raise FusionInputError(
        f"fusion: uncertainty has {uncertainty.shape[0]} maps; expected {a} (all agents) or {n_cav} (non-ego)"
    )


def _segment_max(x: torch.Tensor, sid: torch.Tensor, n_seg: int) -> torch.Tensor:
    """Element-wise max of x (A, ...) over the agents of each segment -> (n_seg, ...)."""
    index = sid.view((-1,) + (1,) * (x.dim() - 1)).expand_as(x)
    out = x.new_full((n_seg,) + tuple(x.shape[1:]), float("-inf"))
    return out.scatter_reduce(0, index, x, "amax", include_self=True)


def _segment_softmax(scores: torch.Tensor, sid: torch.Tensor, n_seg: int) -> torch.Tensor:
    """Softmax of scores (A, ...) over the agents of each segment (sample) -> (A, ...)."""
    seg_max = _segment_max(scores, sid, n_seg)
    e = torch.exp(scores - seg_max[sid])
    denom = e.new_zeros((n_seg,) + tuple(e.shape[1:])).index_add(0, sid, e)
    return e / denom[sid]


# --------------------------------------------------------------------------- baselines
class NoFusion(nn.Module):
    """Ego feature only (single-vehicle baseline)."""

    def __init__(self, channels: int):
        super().__init__()
        self.channels = channels

    def forward(self, features, record_len, uncertainty=None):
        rl = check_record_len(features, record_len)
        return features[ego_indices(rl)]


class AveFuse(nn.Module):
    """Mean of all agents' features of the sample (ego included), then a 1x1 conv (the paper's
    AveFuse baseline)."""

    def __init__(self, channels: int):
        super().__init__()
        self.channels = channels
        self.conv = nn.Conv2d(channels, channels, 1)

    def forward(self, features, record_len, uncertainty=None):
        rl = check_record_len(features, record_len)
        sid = sample_index(rl)
        total = features.new_zeros((rl.numel(),) + tuple(features.shape[1:])).index_add(0, sid, features)
        mean = total / rl.to(features.dtype)[:, None, None, None]
        return self.conv(mean)


class FCooper(nn.Module):
    """F-Cooper: element-wise max over the sample's agents (no parameters)."""

    def __init__(self, channels: int):
        super().__init__()
        self.channels = channels

    def forward(self, features, record_len, uncertainty=None):
        rl = check_record_len(features, record_len)
        return _segment_max(features, sample_index(rl), rl.numel())


class AttFuse(nn.Module):
    """OPV2V AttFuse: at every location, scaled dot-product self-attention among the sample's
    agents' C-vectors (no projections, as in OPV2V); the ego row is returned:
    out = sum_j softmax_j(x_ego . x_j / sqrt(C)) x_j."""

    def __init__(self, channels: int):
        super().__init__()
        self.channels = channels

    def forward(self, features, record_len, uncertainty=None):
        rl = check_record_len(features, record_len)
        sid = sample_index(rl)
        ego = features[ego_indices(rl)][sid]  # (A, C, H, W) the ego of each agent's sample
        scores = (ego * features).sum(1) / math.sqrt(features.shape[1])  # (A, H, W)
        weights = _segment_softmax(scores, sid, rl.numel())
        weighted = features * weights[:, None]
        return features.new_zeros((rl.numel(),) + tuple(features.shape[1:])).index_add(0, sid, weighted)


class ConvGRUCell(nn.Module):
    """Convolutional GRU cell: h' = (1 - z) * h + z * tanh(W [x, r * h])."""

    def __init__(self, channels: int, kernel_size: int = 3):
        super().__init__()
        p = kernel_size // 2
        self.gates = nn.Conv2d(2 * channels, 2 * channels, kernel_size, padding=p)
        self.cand = nn.Conv2d(2 * channels, channels, kernel_size, padding=p)

    def forward(self, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        z, r = torch.sigmoid(self.gates(torch.cat([x, h], 1))).chunk(2, dim=1)
        n = torch.tanh(self.cand(torch.cat([x, r * h], 1)))
        return (1 - z) * h + z * n


class V2VNet(nn.Module):
    """V2VNet-style pairwise message passing, simplified to the ego node.

    The ego state starts as the ego feature; each of ``rounds`` rounds computes a message
    from every CAV j of the sample, m_j = ReLU(conv3x3([h_ego, x_j])), aggregates them by
    the mean (zero for an ego-only sample) and updates the ego state with a ConvGRU. The
    CAV nodes keep their own features (the full V2VNet also updates every CAV node; only the
    ego's state is read by the detector, so we spend no compute on the others). Mean
    aggregation makes it invariant to the order of the CAVs.
    """

    def __init__(self, channels: int, rounds: int = 2):
        super().__init__()
        if rounds < 1:
            raise ConfigError(f"fusion 'v2vnet': rounds must be >= 1, got {rounds}")
        self.channels = channels
        self.rounds = rounds
        self.message = nn.Sequential(nn.Conv2d(2 * channels, channels, 3, padding=1), nn.ReLU(inplace=True))
        self.gru = ConvGRUCell(channels)

    def forward(self, features, record_len, uncertainty=None):
        rl = check_record_len(features, record_len)
        eidx = ego_indices(rl)
        cav = non_ego_mask(rl)
        cav_feat = features[cav]
        cav_sid = sample_index(rl)[cav]
        n_cav = (rl - 1).clamp(min=1).to(features.dtype)[:, None, None, None]
        h = features[eidx]
        for _ in range(self.rounds):
            if cav_feat.shape[0] > 0:
                msg = self.message(torch.cat([h[cav_sid], cav_feat], 1))
                agg = h.new_zeros(h.shape).index_add(0, cav_sid, msg) / n_cav
            else:
                agg = torch.zeros_like(h)
            h = self.gru(agg, h)
        return h


# --------------------------------------------------------------------------- registry
def _v2vam_cls():
    from .v2vam import V2VAM  # lazy: v2vam imports the helpers above

    return V2VAM


_REGISTRY = {
    "none": lambda: NoFusion,
    "avefuse": lambda: AveFuse,
    "fcooper": lambda: FCooper,
    "attfuse": lambda: AttFuse,
    "v2vnet": lambda: V2VNet,
    "v2vam": _v2vam_cls,
}


def fusion_names() -> list[str]:
    """Names accepted by ``build_fusion``."""
    return list(_REGISTRY)


def build_fusion(name: str, channels: int, **options) -> nn.Module:
    """Build the fusion module ``name`` for ``channels``-channel features with ``options``
    (keyword arguments of its class). Raises ConfigError for an unknown name or option."""
    key = str(name).lower()
    if key not in _REGISTRY:
        raise ConfigError(f"model.fusion.name: unknown fusion {name!r}; expected one of {fusion_names()}")
    cls = _REGISTRY[key]()
    params = inspect.signature(cls.__init__).parameters
    allowed = [p for p in params if p not in ("self", "channels")]
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ConfigError(f"model.fusion: option(s) {unknown} not accepted by {key!r}; accepted: {allowed}")
    return cls(channels, **options)


def ego_only_features(clean: torch.Tensor, record_len) -> tuple[torch.Tensor, torch.Tensor]:
    """Each sample reduced to its ego agent: (the ego rows of ``clean`` (B, C, H, W), record_len
    all ones (B,)). The cooperation control: the same model with every CAV feature removed, fed to
    ``model.forward_features`` exactly like a batch built from the ego agent alone."""
    rl = torch.as_tensor(record_len, dtype=torch.long).reshape(-1).cpu()
    return clean[ego_indices(rl).to(clean.device)], torch.ones_like(rl)


__all__ = [
    "AttFuse",
    "AveFuse",
    "ConvGRUCell",
    "FCooper",
    "FusionInputError",
    "NoFusion",
    "V2VNet",
    "build_fusion",
    "cav_uncertainty",
    "check_record_len",
    "ego_indices",
    "ego_only_features",
    "fusion_names",
    "non_ego_mask",
    "pad_by_sample",
    "sample_index",
    "split_by_sample",
]

