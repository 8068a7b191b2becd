"""Feature-level lossy-channel models of the paper (torch).

The paper ("Experiment details" and the "Different Lossy Communication Types" discussion)
simulates lossy V2V communication on the shared intermediate feature of every non-ego CAV:

* **Lossy** (used for Scheme II training and the main lossy tests): every element of the
  shared ``(C, H, W)`` tensor is independently selected with probability ``p`` and replaced by
  uniform noise over the value range of the original features.
* **Ch-Lossy**: ``floor(p * C)`` whole channels, chosen uniformly without replacement, are
  replaced by uniform noise over the same range.

``p`` is drawn ``~ U[0, 1]`` in training (here: independently per CAV per call, as the paper
describes; the authors' public code draws one p per batch and re-seeds on every call, see
shared/notes/paper-vs-reference-code.md). The ego feature is never touched.

``value_range`` is either an explicit ``(lo, hi)`` pair or the string ``"auto"``:

* ``(lo, hi)``: the measured range of the shared features for a config (the paper measured
  ``[0, 29.5]`` at OPV2V scale); use :func:`measure_value_range` over clean features of the
  training split to get it. This is the paper's setting and what training/eval should use.
* ``"auto"``: the min/max of the clean tensor being transmitted itself (per CAV feature),
  useful when no measured range is at hand. The range is taken from detached values.

Randomness only comes from the explicit ``torch.Generator``; numbers are drawn on the
generator's device (a CPU generator is fine for GPU inputs: the draws are moved), so a given
generator state gives the same corruption on any device.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np
import torch

from v2vlc_core.channel.spec import (
    AUTO,
    CH_LOSSY,
    DRAW_P,
    IDEAL,
    IDEAL_UNITS,
    LOSSY_REPEAT,
    MODEL_MODES,
    REPEAT_SEED,
    check_p,
    check_value_range,
)
from v2vlc_core.errors import ConfigError

# floor(p*C) with a tiny slack so that e.g. p=0.29, C=100 gives 29 and not 28 because of
# binary floating point (0.29*100 = 28.999999999999996).
_FLOOR_EPS = 1e-9


def _check_generator(generator: torch.Generator | None, where: str) -> torch.Generator:
    if not isinstance(generator, torch.Generator):
        raise ConfigError(f"{where}: an explicit torch.Generator is required, got {type(generator).__name__}")
    return generator


def _resolve_range(x: torch.Tensor, value_range, where: str) -> tuple[float, float]:
    """(lo, hi) floats from an explicit pair or "auto" (min/max of ``x``, detached)."""
    vr = check_value_range(value_range, where)
    if vr != AUTO:
        return vr
    if x.numel() == 0:
        return 0.0, 0.0
    xd = x.detach()
    return float(xd.min()), float(xd.max())


def _rand(shape, generator: torch.Generator, like: torch.Tensor) -> torch.Tensor:
    """U[0,1) float32 draws on the generator's device, moved to ``like``'s device."""
    u = torch.rand(tuple(shape), generator=generator, device=generator.device, dtype=torch.float32)
    return u.to(like.device)


def _as_batch(x: torch.Tensor, where: str) -> tuple[torch.Tensor, bool]:
    if not isinstance(x, torch.Tensor):
        raise ConfigError(f"{where}: expected a torch.Tensor, got {type(x).__name__}")
    if x.dim() == 3:
        return x.unsqueeze(0), True
    if x.dim() == 4:
        return x, False
    raise ConfigError(f"{where}: expected (C,H,W) or (N,C,H,W), got shape {tuple(x.shape)}")


def _per_sample_p(p, n: int, where: str) -> list[float]:
    if isinstance(p, torch.Tensor):
        p = p.detach().cpu().reshape(-1).tolist()
    if isinstance(p, (Sequence, np.ndarray)) and not isinstance(p, str):
        ps = [check_p(v, where) for v in p]
        if len(ps) != n:
            raise ConfigError(f"{where}: {len(ps)} p values for {n} feature maps")
        return ps
    return [check_p(p, where)] * n


def lossy(x: torch.Tensor, p, value_range, generator: torch.Generator, return_mask: bool = False):
    """The paper's "Lossy" channel: each element replaced with probability ``p`` by U[lo, hi].

    Args:
        x: ``(C, H, W)`` or ``(N, C, H, W)`` float tensor (N independent transmitted features).
        p: selection probability in [0, 1]; for 4-D input also a length-N sequence/tensor.
        value_range: ``(lo, hi)`` or ``"auto"`` (per feature map: its own min/max).
        generator: explicit ``torch.Generator`` (any device).
        return_mask: also return the bool mask of replaced elements (shape of ``x``).

    Returns:
        The corrupted tensor (new tensor, same shape/dtype/device; differentiable w.r.t. the
        kept elements), and the mask if ``return_mask``.
    """
    where = "corruption.lossy"
    g = _check_generator(generator, where)
    xb, squeeze = _as_batch(x, where)
    ps = _per_sample_p(p, xb.shape[0], where)
    n = xb.shape[0]
    los, his = [], []
    for i in range(n):
        lo, hi = _resolve_range(xb[i], value_range, where)
        los.append(lo)
        his.append(hi)
    shape = (n, *xb.shape[1:])
    sel_u = _rand(shape, g, xb)
    noise_u = _rand(shape, g, xb)
    pt = torch.tensor(ps, dtype=torch.float32, device=xb.device).view(n, 1, 1, 1)
    lo_t = torch.tensor(los, dtype=torch.float32, device=xb.device).view(n, 1, 1, 1)
    span = torch.tensor([h - lo for lo, h in zip(los, his)], dtype=torch.float32, device=xb.device)
    mask = sel_u < pt
    noise = (lo_t + span.view(n, 1, 1, 1) * noise_u).to(xb.dtype)
    out = torch.where(mask, noise, xb)
    if squeeze:
        out, mask = out[0], mask[0]
    return (out, mask) if return_mask else out


def num_lost_channels(p: float, c: int) -> int:
    """``floor(p * C)`` as Ch-Lossy uses it (with a 1e-9 slack against float round-off)."""
    return min(int(c), int(math.floor(float(p) * int(c) + _FLOOR_EPS)))


def ch_lossy(x: torch.Tensor, p, value_range, generator: torch.Generator, return_mask: bool = False):
    """The paper's "Ch-Lossy" channel: ``floor(p*C)`` whole channels replaced by U[lo, hi] noise.

    Channels are chosen uniformly without replacement (a ``randperm`` per feature map).
    Arguments and return values as :func:`lossy`; the mask marks the replaced channels.
    """
    where = "corruption.ch_lossy"
    g = _check_generator(generator, where)
    xb, squeeze = _as_batch(x, where)
    n, c, h, w = xb.shape
    ps = _per_sample_p(p, n, where)
    out = xb.clone()
    mask = torch.zeros((n, c, h, w), dtype=torch.bool, device=xb.device)
    for i in range(n):
        lo, hi = _resolve_range(xb[i], value_range, where)
        k = num_lost_channels(ps[i], c)
        perm = torch.randperm(c, generator=g, device=g.device)
        if k == 0:
            continue
        chans = perm[:k].to(xb.device)
        noise = (lo + (hi - lo) * _rand((k, h, w), g, xb)).to(xb.dtype)
        out[i, chans] = noise
        mask[i, chans] = True
    if squeeze:
        out, mask = out[0], mask[0]
    return (out, mask) if return_mask else out


def ego_indices(record_len: torch.Tensor, num_agents: int) -> torch.Tensor:
    """Index of the first agent (the ego) of each sample in the stacked agent batch."""
    rl = torch.as_tensor(record_len).detach().to("cpu", torch.long).reshape(-1)
    if rl.numel() == 0 or bool((rl < 1).any()):
        raise ConfigError(f"record_len must hold >= 1 agent per sample, got {rl.tolist()}")
    if int(rl.sum()) != int(num_agents):
        raise ConfigError(f"record_len sums to {int(rl.sum())} but the feature batch has {num_agents} agents")
    return torch.cumsum(rl, 0) - rl


def draw_intact(record_len: torch.Tensor, rows: torch.Tensor, share: float, unit: str,
                generator: torch.Generator) -> torch.Tensor:
    """Which of the stacked agent ``rows`` arrive intact in the training curriculum (bool, one per
    row): each with probability ``share``, drawn per row (``unit`` "cav") or once per sample and
    given to all its rows (``unit`` "frame"). "cav" draws exactly what earlier runs drew."""
    if unit not in IDEAL_UNITS:
        raise ConfigError(f"channel.train_ideal_unit: must be one of {IDEAL_UNITS}, got {unit!r}")
    g = generator
    if unit == "cav":
        return torch.rand(int(rows.numel()), generator=g, device=g.device, dtype=torch.float32).cpu() < share
    rl = torch.as_tensor(record_len).detach().to("cpu", torch.long).reshape(-1)
    per_sample = torch.rand(int(rl.numel()), generator=g, device=g.device, dtype=torch.float32).cpu() < share
    sample_of_row = torch.repeat_interleave(torch.arange(rl.numel()), rl)
    return per_sample[sample_of_row[rows.detach().to("cpu", torch.long)]]


def corrupt_shared(
    features: torch.Tensor,
    record_len: torch.Tensor,
    mode: str,
    p: float | None = None,
    value_range="auto",
    generator: torch.Generator | None = None,
    ideal_share: float = 0.0,
    ideal_unit: str = "cav",
):
    """Apply a lossy channel to the shared features of every non-ego agent.

    Args:
        features: ``(A, C, H, W)`` agents of all samples stacked; the first agent of each
            sample (per ``record_len``) is the ego and is returned bit-identical.
        record_len: ``(B,)`` number of agents per sample.
        mode: ``"ideal"`` (nothing changes), ``"lossy"`` or ``"ch_lossy"``; or ``"lossy_repeat"``
            (the reference code's Lossy, a probe: ``generator`` is replaced by one seeded with
            ``spec.REPEAT_SEED`` on every call, and ``p=None`` draws one p for all CAVs).
        p: ``None`` draws p ~ U[0,1] independently for every CAV on every call (training);
            a float in [0,1] uses that p for every CAV (evaluation).
        value_range: ``(lo, hi)`` (measured, e.g. the paper's (0, 29.5)) or ``"auto"``
            (each CAV's own clean-feature min/max).
        generator: explicit ``torch.Generator``; required unless mode is ``"ideal"``.
        ideal_share: with ``p=None``, each CAV's p is 0 (its feature arrives intact) with this
            probability and ~ U[0,1] otherwise (a training curriculum; 0: the paper's U[0,1], and
            then no extra numbers are drawn, so earlier seeded runs repeat exactly).
        ideal_unit: what one intact draw covers (:func:`draw_intact`): a CAV ("cav") or every
            CAV of a sample ("frame").

    Returns:
        ``(corrupted (A,C,H,W), p_used (A,) float32 with 0 for egos, mask (A,C,H,W) bool of
        replaced elements)``. In ``"ideal"`` mode ``corrupted`` is ``features`` itself.
    """
    where = "corruption.corrupt_shared"
    modes = (*MODEL_MODES, LOSSY_REPEAT)
    if mode not in modes:
        raise ConfigError(f"{where}: mode must be one of {modes}, got {mode!r}")
    if not isinstance(features, torch.Tensor) or features.dim() != 4:
        shape = tuple(features.shape) if isinstance(features, torch.Tensor) else type(features).__name__
        raise ConfigError(f"{where}: features must be an (A,C,H,W) tensor, got {shape}")
    a = features.shape[0]
    egos = ego_indices(record_len, a)
    p_used = torch.zeros(a, dtype=torch.float32, device=features.device)
    mask = torch.zeros(features.shape, dtype=torch.bool, device=features.device)
    if mode == IDEAL:
        return features, p_used, mask
    g = _check_generator(generator, where)
    if mode == LOSSY_REPEAT:
        if ideal_share > 0:
            raise ConfigError(f"{where}: {LOSSY_REPEAT} draws one p per call; ideal_share does not apply")
        g = torch.Generator(device=g.device).manual_seed(REPEAT_SEED)
    is_cav = torch.ones(a, dtype=torch.bool)
    is_cav[egos] = False
    cav_idx = torch.nonzero(is_cav).reshape(-1)
    n = int(cav_idx.numel())
    if n == 0:
        return features.clone(), p_used, mask
    if p is DRAW_P and mode == LOSSY_REPEAT:   # the reference code: one p per batch
        ps = torch.rand(1, generator=g, device=g.device, dtype=torch.float32).cpu().expand(n)
    elif p is DRAW_P:
        ps = torch.rand(n, generator=g, device=g.device, dtype=torch.float32).cpu()
        if ideal_share > 0:
            ps = ps.masked_fill(draw_intact(record_len, cav_idx, ideal_share, ideal_unit, g), 0.0)
    else:
        ps = torch.full((n,), check_p(p, where), dtype=torch.float32)
    idx = cav_idx.to(features.device)
    fn = ch_lossy if mode == CH_LOSSY else lossy
    corrupted_cav, mask_cav = fn(features[idx], ps, value_range, g, return_mask=True)
    # index_copy keeps the ego rows as exact copies and stays differentiable for the CAV rows.
    out = features.index_copy(0, idx, corrupted_cav)
    mask[idx] = mask_cav
    p_used[idx] = ps.to(features.device)
    return out, p_used, mask


def measure_value_range(features_iterable: Iterable) -> tuple[float, float]:
    """Global (min, max) over an iterable of feature tensors/arrays (clean shared features).

    This is how the paper's ``[0, 29.5]`` was obtained; pass the result as ``value_range``.
    """
    lo, hi, seen = math.inf, -math.inf, False
    for f in features_iterable:
        t = f.detach() if isinstance(f, torch.Tensor) else torch.as_tensor(np.asarray(f))
        if t.numel() == 0:
            continue
        if not bool(torch.isfinite(t).all()):
            raise ConfigError("measure_value_range: a feature tensor holds NaN or Inf")
        lo = min(lo, float(t.min()))
        hi = max(hi, float(t.max()))
        seen = True
    if not seen:
        raise ConfigError("measure_value_range: no (non-empty) feature tensors were given")
    return lo, hi
