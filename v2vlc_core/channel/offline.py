"""The channel of the offline pipelines: training, evaluation and the benches corrupt the shared
features between the detector's ``encode`` and ``fuse`` through :func:`channel_step`.

The detector knows no channel (``models.detector.CooperativeDetector.forward(batch, channel)``
calls whatever step it is handed); this module is the one place that binds the paper's
feature-level channel (``channel.corruption.corrupt_shared``: non-ego agents only, the ego
bit-identical) to it. Through the ROS graph the V2V link applies the channel instead.
"""

from __future__ import annotations

import numpy as np
import torch

from ..config import ExperimentConfig
from .corruption import corrupt_shared, ego_indices


def codec_round_trip(features: torch.Tensor, record_len: torch.Tensor, codec: str) -> torch.Tensor:
    """The CAV rows of ``features`` encoded with ``codec`` (``channel.codec``, as the CAV node
    sends them) and decoded (as the ego reads them); the ego rows untouched. ``raw`` is exact."""
    if codec == "raw":
        return features
    from .codec import decode_tensor, encode_tensor

    out = features.clone()
    egos = set(ego_indices(record_len, features.shape[0]).tolist())
    for i in range(features.shape[0]):
        if i in egos:
            continue
        arr = features[i].detach().cpu().numpy()
        payload, params = encode_tensor(arr, codec)
        dec, _ = decode_tensor(payload, "float32", arr.shape, codec, params)
        out[i] = torch.from_numpy(np.asarray(dec, dtype=np.float32)).to(features.device)
    return out


def channel_step(cfg: ExperimentConfig, mode: str = "ideal", p: float | None = None,
                 generator: torch.Generator | None = None, ideal_share: float = 0.0, codec: str = "raw"):
    """The ``channel`` argument of ``CooperativeDetector.forward`` / ``forward_features``.

    Args:
        cfg: the experiment config (its ``channel.value_range``: ``"auto"`` or ``[lo, hi]``).
        mode: ``"ideal"``, ``"lossy"`` or ``"ch_lossy"`` (checked by ``corrupt_shared`` on each call).
        p: loss probability; None draws p ~ U[0, 1] per CAV on every call (training).
        generator: the channel's torch.Generator (required unless ideal); each call draws from it
            in the order of the calls, so a seeded run repeats.
        ideal_share: with ``p=None``, the share of CAVs that arrive intact (training curriculum).
        codec: the feature codec the CAVs send with (:func:`codec_round_trip` before the channel).
    Returns:
        ``step(clean (A, C, H, W), record_len (B,)) -> {"received", "p_used", "lost_mask"}``
        (``corrupt_shared``'s three results under those names).
    """
    vr = cfg.channel.value_range
    value_range = vr if vr == "auto" else tuple(vr)

    def step(clean: torch.Tensor, record_len: torch.Tensor) -> dict:
        sent = codec_round_trip(clean, record_len, codec)
        received, p_used, lost = corrupt_shared(sent, record_len, mode, p=p, value_range=value_range,
                                                generator=generator, ideal_share=ideal_share)
        return {"received": received, "p_used": p_used, "lost_mask": lost}

    return step
