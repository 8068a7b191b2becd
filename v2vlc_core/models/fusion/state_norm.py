"""A batch norm with a second set of running statistics for frames whose CAV features all arrived
intact (``fusion.clean_norm``).

Why: a model fine-tuned under Lossy keeps in its fusion's batch norm running statistics averaged
over what training fed it - mostly repaired, damaged CAV features (with the per-CAV intact draw,
a frame whose every CAV is intact is rare). On the ideal channel its fused feature is scaled
differently, and its AP@0.7 there fell below its own under Lossy. Recomputing only these
statistics on clean frames removed most of that dip (``bench/probe_fusion_norm.py``); this norm
keeps both sets and uses the clean one for the frames the detector judges clean
(``CooperativeDetector.clean_frames``), the trained one for all others. The affine weights are
shared: only the statistics differ.

The clean statistics are set after training by :func:`v2vlc_core.train.clean_norm.calibrate_clean_norm`
(a cumulative average over training frames on the ideal channel); until then, and in training
mode, the norm is the plain ``BatchNorm2d`` it extends.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class ChannelStateNorm(nn.BatchNorm2d):
    """``BatchNorm2d`` plus clean-frame running statistics; ``forward(x (B, C, H, W), clean (B,)
    bool or None)``. Rows with ``clean`` true use the clean statistics once they are calibrated."""

    def __init__(self, channels: int, eps: float = 1e-3, momentum: float = 0.01):
        super().__init__(channels, eps=eps, momentum=momentum)
        self.register_buffer("clean_mean", torch.zeros(channels))
        self.register_buffer("clean_var", torch.ones(channels))
        # frames the clean statistics average over; 0 = not calibrated (the trained statistics serve all)
        self.register_buffer("clean_frames", torch.zeros((), dtype=torch.long))
        self.calibrating = False

    @property
    def calibrated(self) -> bool:
        return int(self.clean_frames) > 0

    def reset_clean_stats(self) -> None:
        self.clean_mean.zero_()
        self.clean_var.fill_(1.0)
        self.clean_frames.zero_()

    def forward(self, x: torch.Tensor, clean: torch.Tensor | None = None) -> torch.Tensor:
        if clean is None or not bool(clean.any()):
            return super().forward(x)
        if self.calibrating:
            self._accumulate(x[clean])
            return super().forward(x)
        if self.training or not self.calibrated:
            return super().forward(x)
        clean_out = F.batch_norm(x, self.clean_mean, self.clean_var, self.weight, self.bias, False, 0.0, self.eps)
        return torch.where(clean.view(-1, 1, 1, 1), clean_out, super().forward(x))

    @torch.no_grad()
    def _accumulate(self, x: torch.Tensor) -> None:
        """Add each frame of ``x`` (N, C, H, W) to the cumulative averages of its per-channel mean
        and unbiased variance (what BatchNorm's running statistics average, one frame a batch)."""
        for frame in x:
            flat = frame.flatten(1)
            n = int(self.clean_frames) + 1
            self.clean_mean += (flat.mean(1) - self.clean_mean) / n
            self.clean_var += (flat.var(1, unbiased=True) - self.clean_var) / n
            self.clean_frames.fill_(n)
