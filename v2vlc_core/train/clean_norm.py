"""After training: the clean statistics of a ``fusion.clean_norm`` batch norm
(``models.fusion.state_norm.ChannelStateNorm``), averaged over clean training frames."""

from __future__ import annotations

from collections.abc import Iterable

import torch

from ..errors import ConfigError
from ..models.fusion.state_norm import ChannelStateNorm


def clean_norms(model) -> list[ChannelStateNorm]:
    """The model's batch norms with clean statistics (those of ``fusion.clean_norm``)."""
    return [m for m in model.modules() if isinstance(m, ChannelStateNorm)]


@torch.no_grad()
def calibrate_clean_norm(model, frames: Iterable[torch.Tensor]) -> int:
    """Replace the clean statistics of the model's ``ChannelStateNorm`` by their cumulative average
    over ``frames``: each one frame's clean shared features (A, C, H, W), ego first, fused as
    they are (the ideal channel). A frame counts only where the detector's own rule
    (``clean_frames``) would use the clean statistics, so they describe exactly what they will
    normalise. Weights and the trained statistics are untouched; returns the frames averaged."""
    norms = clean_norms(model)
    if not norms:
        raise ConfigError(f"{model.cfg.name}: no batch norm with clean statistics (fusion.clean_norm is off)")
    was_training = model.training
    model.eval()
    for norm in norms:
        norm.reset_clean_stats()
        norm.calibrating = True
    try:
        for features in frames:
            model.fuse(features, torch.tensor([features.shape[0]], dtype=torch.long))
    finally:
        for norm in norms:
            norm.calibrating = False
        model.train(was_training)
    counted = int(norms[0].clean_frames)
    if counted == 0:
        raise ConfigError(f"{model.cfg.name}: no calibration frame was judged clean (a frame needs a CAV whose "
                          f"predicted intact share is >= fusion.clean_norm_share = {model.cfg.fusion.clean_norm_share})")
    return counted
