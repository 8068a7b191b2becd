"""Evaluation: run a model over a split under a channel and compute AP (the paper's protocol)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from ..channel.offline import channel_step
from ..channel.spec import IDEAL, PACKET, p_label
from ..config import ExperimentConfig
from ..data.dataset import Collate, CoopDataset
from ..models.agents import ego_only_features
from .ap import evaluate as ap_evaluate
from .ap import filter_to_range


def make_loader(data_dir, cfg: ExperimentConfig, train: bool, batch_size: int, max_frames: int = 0,
                shuffle: bool = False, generator=None, sampler=None, num_workers: int = 0, dataset=None):
    """DataLoader over a split folder with the cooperative collate. ``dataset``: an already built
    CoopDataset of this split, mode and config to reuse (it caches the decoded frames)."""
    ds = dataset if dataset is not None else CoopDataset(data_dir, cfg, train=train, max_frames=max_frames)
    return torch.utils.data.DataLoader(
        ds, batch_size=batch_size, shuffle=shuffle and sampler is None, sampler=sampler,
        generator=generator, num_workers=num_workers, collate_fn=Collate(cfg, train, cfg.train.seed),
        persistent_workers=num_workers > 0)


@torch.no_grad()
def run_inference(model, loader, channel: str = "ideal", p: float | None = None, seed: int = 0,
                  eval_range=None, progress: bool = True, desc: str = "eval") -> list[dict]:
    """Per-frame predictions and ground truth: a list of dicts in the dump format.

    `channel`/`p` corrupt every non-ego shared feature (p=None: p ~ U[0,1] per CAV per frame);
    the corruption draws from one generator seeded by `seed`, so a run is reproducible.
    """
    return run_inference_jobs(model, loader, [(channel, p)], seed=seed, eval_range=eval_range,
                              progress=progress, desc=desc)[0]


def _job(job, packet=None) -> tuple[str, float | None, bool, object]:
    """(channel, p, ego_only, packet) of a job given as (channel, p), (channel, p, ego_only) or
    (channel, p, ego_only, packet); ``packet`` defaults to the call's shared one."""
    channel, p = job[0], job[1]
    ego_only = bool(job[2]) if len(job) > 2 else False
    own = job[3] if len(job) > 3 else None
    return channel, p, ego_only, packet if own is None else own


@torch.no_grad()
def run_inference_jobs(model, loader, jobs, seed: int = 0, eval_range=None, progress: bool = True,
                       desc: str = "eval", codec: str = "raw", packet=None, encode=None,
                       layout: str = "chw") -> list[list[dict]]:
    """``run_inference`` for several jobs in one pass over the loader: every frame is encoded once
    and then run under each job. A job is ``(channel, p)``, ``(channel, p, ego_only)`` or
    ``(channel, p, ego_only, packet)`` (its own packet ``ChannelSpec``);
    ``ego_only=True`` runs the same model on each sample's ego feature alone
    (:func:`ego_only_features`; no CAVs, so the channel does nothing) against the same
    cooperative ground truth. Each job has its own generator seeded by `seed`, so job j gives
    exactly what ``run_inference(..., channel=c_j, p=p_j, seed=seed)`` gives.
    ``infer_ms`` of a frame is its encode time plus the job's own time (a full single-job frame).
    ``codec``: the CAVs' feature codec (encoded and decoded before the channel); ``packet``: the
    ``ChannelSpec`` of jobs whose channel is ``"packet"``; ``encode``: what turns a batch into its
    clean features (default ``model.encode_batch``; the study passes a memo shared by the runs
    of one frozen encoder); ``layout``: the CAVs' element order on the wire (packet jobs)."""
    model.eval()
    jobs = [_job(j, packet) for j in jobs]
    # ego-only: no CAV left to corrupt, so the channel is ideal whatever the job names
    steps = [channel_step(model.cfg, "ideal" if ego_only else channel, None if ego_only else p,
                          torch.Generator().manual_seed(seed), codec=codec, packet=job_packet, layout=layout)
             for channel, p, ego_only, job_packet in jobs]
    frames: list[list[dict]] = [[] for _ in jobs]
    bar = tqdm(loader, desc=desc, unit="batch", disable=not progress, leave=False)
    for batch in bar:
        t0 = time.perf_counter()
        clean = (encode or model.encode_batch)(batch)
        t_encode = time.perf_counter() - t0
        for j, (_, _, ego_only, _) in enumerate(jobs):
            t1 = time.perf_counter()
            feats, record_len = (ego_only_features(clean, batch["record_len"]) if ego_only
                                 else (clean, batch["record_len"]))
            dets = model.decode(model.forward_features(feats, record_len, steps[j]))
            dt = (t_encode + time.perf_counter() - t1) / max(1, len(dets))
            for b, (boxes, scores) in enumerate(dets):
                meta = batch["meta"][b]
                gt = batch["gt_boxes"][b][batch["gt_mask"][b]].cpu().numpy()
                if eval_range is not None:
                    gt = filter_to_range(gt, eval_range)
                frames[j].append({
                    "scenario": meta["scenario"], "timestamp": meta["timestamp"], "ego_id": meta["ego_id"],
                    "cav_ids": meta["cav_ids"][:1] if ego_only else meta["cav_ids"],
                    "pred_boxes": np.asarray(boxes, dtype=np.float64),
                    "pred_scores": np.asarray(scores, dtype=np.float64), "gt_boxes": gt.astype(np.float64),
                    "infer_ms": dt * 1000.0,
                })
    return frames


def summarise(frames: list[dict], opencood_order: bool = False) -> dict:
    """AP@0.3/0.5/0.7 of a list of frames."""
    res = ap_evaluate(frames, iou_thresholds=(0.3, 0.5, 0.7), opencood_order=opencood_order)
    return {k: v for k, v in res.items() if k != "precision_recall"} | {
        "frames": len(frames), "ordering": "opencood" if opencood_order else "global"}


def frames_to_json(frames: list[dict]) -> list[dict]:
    """The detections dump: boxes [x, y, z, l, w, h, yaw] in the ego LiDAR frame of the scene files."""
    return [{
        "scenario": f["scenario"], "timestamp": f["timestamp"], "ego_id": f["ego_id"],
        "cav_ids": list(f.get("cav_ids", [])),
        "pred_boxes": np.round(f["pred_boxes"], 6).tolist(), "pred_scores": np.round(f["pred_scores"], 6).tolist(),
        "gt_boxes": np.round(f["gt_boxes"], 6).tolist()} for f in frames]


def result_record(frames: list[dict], cfg: ExperimentConfig, state: dict, channel: str, p: float | None,
                  seed: int, checkpoint, data_dir, started: float, opencood_order: bool = False,
                  ego_only: bool = False) -> dict:
    """The evaluation JSON (`v2vlc eval --json`, the study's evals/): AP plus what produced it.
    ``ego_only``: the frames come from an ego-only job (no CAVs, so no channel): the record says
    ``"ego_only": true``, channel ``"none"`` and p None."""
    result = summarise(frames, opencood_order=opencood_order)
    if ego_only:
        channel, p_field = "none", None
    else:
        p_field = 0.0 if channel == IDEAL else None if channel == PACKET else p_label(p)
    result.update({
        "method": cfg.name, "scheme": state.get("scheme", "unknown"), "channel": channel,
        "p": p_field,
        "seed": seed, "checkpoint": str(checkpoint), "data": str(data_dir),
        "feature_range": state.get("feature_range"),
        "infer_ms_mean": float(np.mean([f["infer_ms"] for f in frames])) if frames else 0.0,
        "wall_s": round(time.perf_counter() - started, 2)})
    if ego_only:
        result["ego_only"] = True
    return result


def evaluate_checkpoint(ckpt: str | Path, data_dir: str | Path, channel: str = "ideal", p: float | None = None,
                        seed: int = 0, opencood_order: bool = False, max_frames: int = 0,
                        batch_size: int = 1, progress: bool = True, ego_only: bool = False, codec: str = "raw",
                        packet=None, layout: str = "chw"):
    """Load a checkpoint, evaluate it on a split; returns (result dict, frames). ``ego_only``: the
    same model with every CAV removed (:func:`ego_only_features`; channel and p unused);
    ``codec``: the CAVs' feature codec (the record says which); ``packet``: the packet channel's
    ``ChannelSpec`` when ``channel`` is ``"packet"`` (the record holds its keys); ``layout``: the
    features' element order on the wire (``channel.codec.LAYOUTS``; packet channel only)."""
    from ..checkpoint import load_model

    model, cfg, state = load_model(ckpt)
    loader = make_loader(data_dir, cfg, train=False, batch_size=batch_size, max_frames=max_frames)
    t0 = time.perf_counter()
    frames = run_inference_jobs(model, loader, [(channel, p, ego_only)], seed=seed, progress=progress,
                                codec=codec, packet=packet, layout=layout)[0]
    record = result_record(frames, cfg, state, channel, p, seed, ckpt, data_dir, t0, opencood_order,
                           ego_only=ego_only)
    record.update(channel_fields(channel, codec, packet, layout))
    return record, frames


def channel_fields(channel: str, codec: str = "raw", packet=None, layout: str = "chw") -> dict:
    """What a record adds about the channel beyond its mode and p: the CAVs' codec (when not raw),
    the wire layout (when not chw) and the packet channel's loss keys (when ``channel`` is
    ``"packet"``)."""
    out: dict = {}
    if codec != "raw":
        out["codec"] = codec
    if layout != "chw":
        out["layout"] = layout
    if packet is not None and channel == PACKET:
        out["packet"] = {k: v for k, v in packet.to_values().items()
                         if k in ("loss_model", "per", "ge_p", "ge_r", "ge_k", "ge_h", "mtu")}
    return out
