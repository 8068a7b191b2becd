"""Repair quality of the received CAV features: how close the repaired feature is to the clean one.

Over every CAV feature (the non-ego agents; the ego is never sent) of a set of
``CooperativeDetector.forward_features`` outputs (keys ``clean``, ``received``, ``repaired``,
``cav_index``, ``p_used``):

* relative L1 against the clean feature, ``sum|y - c| / sum|c|``, of the repaired feature, of the
  corrupted (received) one and of the zero predictor (y = 0). The zero predictor's is 1 by
  construction: it is the reference, and ``repaired_over_zero`` says how much of that error the
  repair removes (1: no better than sending nothing; above 1: worse);
* Pearson correlation of the repaired and of the received feature with the clean one, over all
  elements of each CAV feature, then averaged over features (``corr_*``), and pooled over all
  elements of all features (``corr_*_pooled``).

Pooled values (``rel_l1_*``, ``corr_*_pooled``) weight every element equally; the per-feature
means weight every transmitted feature equally. A model without LCRN has no repair: its
"repaired" feature is the received one (``repaired_is: "received"``).
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import torch

from ..channel.offline import channel_step
from ..channel.spec import FEATURE_MODES, LOSSY, p_label
from .ap import EvalError


def _cav_tensors(out: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, bool]:
    """(clean, received, repaired) CAV features (N, ...) as float64 CPU tensors, and whether the
    repaired ones come from a repair (False: the model has none, repaired = received)."""
    try:
        cav = torch.as_tensor(out["cav_index"], dtype=torch.long).reshape(-1).cpu()
        clean = out["clean"].detach().cpu()[cav].double()
        received = out["received"].detach().cpu()[cav].double()
    except (KeyError, TypeError, AttributeError) as exc:
        raise EvalError(f"repair stats: a forward_features output needs clean, received and cav_index ({exc})") from exc
    rep = out.get("repaired")
    has_repair = rep is not None
    repaired = rep.detach().cpu().double() if has_repair else received
    if repaired.shape != clean.shape:
        raise EvalError(f"repair stats: repaired {tuple(repaired.shape)} does not match the clean CAV "
                        f"features {tuple(clean.shape)}")
    return clean, received, repaired, has_repair


class RepairStats:
    """Accumulates the statistics of :mod:`repair_stats` output by output (no features are kept:
    a split's worth of features would not fit in memory at paper scale)."""

    def __init__(self):
        self.n_features = 0
        self.has_repair: set[bool] = set()
        self.p_used: list[float] = []
        # per feature: n, sum|c|, sum|r-c|, sum|x-c|, means (c, r, x), centred sums Scc, Srr, Sxx, Src, Sxc
        self._rows: list[np.ndarray] = []

    def add(self, out: dict) -> None:
        """Add the CAV features of one forward_features output."""
        clean, received, repaired, has_repair = _cav_tensors(out)
        self.has_repair.add(has_repair)
        if out.get("p_used") is not None:
            cav = torch.as_tensor(out["cav_index"], dtype=torch.long).reshape(-1).cpu()
            self.p_used += [float(v) for v in torch.as_tensor(out["p_used"]).detach().cpu()[cav]]
        for c, x, r in zip(clean.flatten(1), received.flatten(1), repaired.flatten(1)):
            mc, mr, mx = c.mean(), r.mean(), x.mean()
            dc, dr, dx = c - mc, r - mr, x - mx
            self._rows.append(np.array([
                c.numel(), c.abs().sum(), (r - c).abs().sum(), (x - c).abs().sum(), mc, mr, mx,
                (dc * dc).sum(), (dr * dr).sum(), (dx * dx).sum(), (dr * dc).sum(), (dx * dc).sum()],
                dtype=np.float64))
            self.n_features += 1

    def result(self) -> dict:
        """The statistics (keys in the module docstring; None where undefined, e.g. no CAVs)."""
        repaired_is = ("lcrn" if self.has_repair == {True} else "received" if self.has_repair == {False}
                       else "mixed")
        res: dict = {"cav_features": self.n_features, "repaired_is": repaired_is,
                     "p_used_mean": float(np.mean(self.p_used)) if self.p_used else None}
        keys = ("elements", "rel_l1_repaired", "rel_l1_received", "rel_l1_zero", "repaired_over_zero",
                "rel_l1_repaired_feature_mean", "rel_l1_received_feature_mean", "corr_repaired",
                "corr_repaired_pooled", "corr_received", "corr_received_pooled", "corr_undefined_features")
        if not self._rows:
            return res | dict.fromkeys(keys)
        a = np.stack(self._rows)
        n, l1c, l1r, l1x, mc, mr, mx, scc, srr, sxx, src, sxc = a.T
        res["elements"] = int(n.sum())
        pooled_c = l1c.sum()
        res["rel_l1_repaired"] = _ratio(l1r.sum(), pooled_c)
        res["rel_l1_received"] = _ratio(l1x.sum(), pooled_c)
        res["rel_l1_zero"] = _ratio(pooled_c, pooled_c)  # sum|0 - c| / sum|c|: 1 unless c is all zero
        res["repaired_over_zero"] = (None if res["rel_l1_zero"] is None
                                     else res["rel_l1_repaired"] / res["rel_l1_zero"])
        with np.errstate(divide="ignore", invalid="ignore"):
            res["rel_l1_repaired_feature_mean"] = _nanmean(l1r / l1c)
            res["rel_l1_received_feature_mean"] = _nanmean(l1x / l1c)
            corr_r = src / np.sqrt(srr * scc)
            corr_x = sxc / np.sqrt(sxx * scc)
        res["corr_repaired"] = _nanmean(corr_r)
        res["corr_received"] = _nanmean(corr_x)
        res["corr_undefined_features"] = int((~np.isfinite(corr_r) | ~np.isfinite(corr_x)).sum())
        # pooled moments from the per-feature ones (exact: within- plus between-feature parts)
        big_n = n.sum()
        gc, gr, gx = (n * mc).sum() / big_n, (n * mr).sum() / big_n, (n * mx).sum() / big_n
        pcc = scc.sum() + (n * (mc - gc) ** 2).sum()
        prr = srr.sum() + (n * (mr - gr) ** 2).sum()
        pxx = sxx.sum() + (n * (mx - gx) ** 2).sum()
        prc = src.sum() + (n * (mr - gr) * (mc - gc)).sum()
        pxc = sxc.sum() + (n * (mx - gx) * (mc - gc)).sum()
        res["corr_repaired_pooled"] = _ratio(prc, np.sqrt(prr * pcc))
        res["corr_received_pooled"] = _ratio(pxc, np.sqrt(pxx * pcc))
        return res


def _ratio(num, den) -> float | None:
    return float(num / den) if den > 0 and np.isfinite(den) else None


def _nanmean(v: np.ndarray) -> float | None:
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else None


def repair_stats(outputs: Iterable[dict]) -> dict:
    """Repair-quality statistics (module docstring) over ``CooperativeDetector.forward_features``
    output dicts; an iterable, so a caller can stream them."""
    acc = RepairStats()
    for out in outputs:
        acc.add(out)
    return acc.result()


@torch.no_grad()
def collect_repair_stats(model, loader, channel: str = LOSSY, ps=(0.1, 0.3, 0.5, 0.7, 1.0), seed: int = 0,
                         progress: bool = True, desc: str = "repair", encode=None) -> list[dict]:
    """:func:`repair_stats` of a model over a split for each loss probability in ``ps`` (None:
    p ~ U[0,1] per CAV). Every frame is encoded once and run under each p; each p has its own
    generator seeded by ``seed``, so p's corruption is the one ``run_inference(..., channel, p,
    seed)`` draws. Returns one dict per p (``p``, ``channel`` and the statistics). ``encode``: what
    turns a batch into its clean features (default ``model.encode_batch``; the study's memo)."""
    from tqdm import tqdm

    if channel not in FEATURE_MODES:
        raise EvalError(f"repair stats: channel must be one of {FEATURE_MODES} (ideal has nothing to repair), "
                        f"got {channel!r}")
    model.eval()
    ps = list(ps)
    steps = [channel_step(model.cfg, channel, p, torch.Generator().manual_seed(seed)) for p in ps]
    accs = [RepairStats() for _ in ps]
    for batch in tqdm(loader, desc=desc, unit="batch", disable=not progress, leave=False):
        clean = (encode or model.encode_batch)(batch)
        for step, acc in zip(steps, accs):
            acc.add(model.forward_features(clean, batch["record_len"], step))
    return [{"p": p_label(p), "channel": channel} | acc.result()
            for p, acc in zip(ps, accs)]
