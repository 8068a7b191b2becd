"""The stacked-agent layout of a cooperative batch, shared by every stage after the encoder.

A cooperative batch stacks the agents of all samples along dim 0: features (A, C, H, W)
with ``record_len`` (B,) the number of agents of each sample; the FIRST agent of each
sample is its ego, the others are its CAVs. The repair (which runs on the CAV rows), the
fusion modules, the detector and the ego-only evaluation control all index the batch
through these helpers, so the layout rule lives here once.
"""

from __future__ import annotations

import torch

from ..errors import V2VLCError


class FusionInputError(V2VLCError):
    """Features / record_len / uncertainty of a fusion call are inconsistent."""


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


def ego_only_features(clean: torch.Tensor, record_len) -> tuple[torch.Tensor, torch.Tensor]:
    """Each sample reduced to its ego agent: (the ego rows of ``clean`` (B, C, H, W), record_len
    all ones (B,)). The cooperation control: the same model with every CAV feature removed, fed to
    ``model.forward_features`` exactly like a batch built from the ego agent alone."""
    rl = torch.as_tensor(record_len, dtype=torch.long).reshape(-1).cpu()
    return clean[ego_indices(rl).to(clean.device)], torch.ones_like(rl)
