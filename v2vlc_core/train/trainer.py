"""Training: Scheme I (ideal channel) and Scheme II (lossy channel) with the paper's optimiser.

Single process by default; under `torchrun` (WORLD_SIZE > 1) it runs torch DDP (gloo on CPU,
nccl on GPUs) with a DistributedSampler, and only rank 0 writes checkpoints and logs.
Checkpoints carry their config; `resume=True` continues from RUN_DIR/last.pt.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from tqdm import tqdm

from ..channel.offline import channel_step
from ..channel.spec import DRAW_P, parse_train_channel
from ..checkpoint import read_checkpoint, save_checkpoint, write_checkpoint
from ..config import ExperimentConfig, config_from_dict
from ..data.dataset import CoopDataset
from ..errors import ConfigError
from ..eval.evaluate import make_loader, run_inference_jobs, summarise
from ..models.detector import CooperativeDetector, seeded_detector
from .clean_norm import calibrate_clean_norm
from .frozen_features import FrozenFeatures

SCHEMES = {"ideal": "Scheme I", "lossy": "Scheme II"}


def _dist_info():
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    return world, rank


def _init_device(distributed: bool) -> torch.device:
    """The training device; under torchrun also the process group (nccl on GPUs, gloo on CPU)."""
    device = torch.device("cpu")
    if distributed:
        if torch.cuda.is_available():
            device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
            torch.cuda.set_device(device)
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    elif torch.cuda.is_available():
        device = torch.device("cuda")
    return device


@dataclass
class _Run:
    """The state of one training run: what a checkpoint saves and a resume restores."""

    model: CooperativeDetector
    optim: torch.optim.Optimizer
    sched: torch.optim.lr_scheduler.LRScheduler
    channel_gen: torch.Generator
    shuffle_gen: torch.Generator
    history: dict
    start_epoch: int = 0


def train(cfg: ExperimentConfig, scheme: str, data_dir: str | Path, out_dir: str | Path,
          val_dir: str | Path | None = None, resume: bool = True, epochs: int | None = None,
          max_frames: int = 0, progress: bool = True, log=print) -> dict:
    """Train `cfg` under `scheme` ("ideal" = Scheme I, "lossy" = Scheme II); returns the history.

    Writes RUN_DIR/last.pt every epoch, RUN_DIR/best.pt at the best validation AP@0.5 and
    RUN_DIR/history.json. The channel in Scheme II is `cfg.channel.train_mode` with p ~ U[0,1]
    drawn per CAV per frame from a generator seeded by `cfg.train.seed`.
    """
    if scheme not in SCHEMES:
        raise ConfigError(f"scheme must be one of {sorted(SCHEMES)}, got {scheme!r}")
    world, rank = _dist_info()
    distributed = world > 1
    device = _init_device(distributed)
    out_dir = Path(out_dir)
    is_main = rank == 0
    if is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
    n_epochs = cfg.train.epochs if epochs is None else epochs
    if n_epochs < 0 or (n_epochs == 0 and not cfg.train.init_from):
        raise ConfigError(f"train: epochs must be >= 1, or 0 with train.init_from (the weights taken as they "
                          f"are, then only the post-training steps), got {n_epochs}")
    run = _start_run(cfg, scheme, out_dir / "last.pt", device, rank, n_epochs, resume, is_main, log)
    train_model = run.model
    if distributed:
        train_model = torch.nn.parallel.DistributedDataParallel(run.model, find_unused_parameters=True)
    loader, sampler = _train_loader(cfg, data_dir, max_frames, run.shuffle_gen, world, rank)
    frozen = None
    if cfg.train.freeze_encoder:
        if distributed:
            raise ConfigError("train.freeze_encoder: not supported under torchrun (the cached features "
                              "are per process); train it in one process")
        show = progress and is_main
        frozen = (FrozenFeatures.cached(run.model, loader.dataset, device, cfg.train.feature_cache, show)
                  if cfg.train.feature_cache else FrozenFeatures.encode(run.model, loader.dataset, device, show))
    val_loader = None
    if val_dir is not None and is_main:
        val_loader = make_loader(val_dir, cfg, train=False, batch_size=1, max_frames=cfg.train.val_max_frames)

    channel_mode, train_p, packet = training_channel(cfg, scheme)
    # the ideal channel of Scheme I draws nothing, so train_ideal_share only acts in Scheme II
    channel = channel_step(cfg, channel_mode, p=train_p, generator=run.channel_gen,
                           ideal_share=cfg.channel.train_ideal_share, packet=packet,
                           ideal_unit=cfg.channel.train_ideal_unit)
    for epoch in range(run.start_epoch, n_epochs):
        t_epoch = time.perf_counter()
        if sampler is not None:
            sampler.set_epoch(epoch)
        batches = loader if frozen is None else frozen.epoch(cfg.train.batch_size, run.shuffle_gen)
        epoch_log = {"epoch": epoch + 1,
                     **_train_epoch(run, train_model, batches, channel, device, cfg.train.grad_clip,
                                    desc=f"epoch {epoch + 1}/{n_epochs}", progress=progress and is_main)}
        if val_loader is not None and ((epoch + 1) % cfg.train.val_every_epochs == 0 or epoch + 1 == n_epochs):
            frames = run_inference_jobs(run.model, val_loader, [(channel_mode, train_p)], seed=cfg.train.seed,
                                        progress=False, packet=packet)[0]
            val = summarise(frames)
            epoch_log.update({"val_ap_30": val["ap_30"], "val_ap_50": val["ap_50"], "val_ap_70": val["ap_70"]})
        # the epoch's wall time with its validation; `seconds` is its training steps alone
        epoch_log["wall_seconds"] = round(time.perf_counter() - t_epoch, 1)
        if is_main:
            _save_epoch(run, cfg, scheme, out_dir, epoch, epoch_log, validated=val_loader is not None)
            log(" ".join(f"{k}={v}" for k, v in epoch_log.items()))
    if is_main:
        if n_epochs == 0:
            _save_init_weights(run, cfg, scheme, out_dir)
        # summed over the epochs, so that a resumed run counts the epochs of every invocation
        run.history["train_seconds"] = round(sum(e.get("wall_seconds", e["seconds"]) for e in run.history["epochs"]), 1)
        _finish_checkpoints(run, cfg, data_dir, out_dir, max_frames, loader.dataset, device, frozen)
    if distributed:
        dist.barrier()
        dist.destroy_process_group()
    return run.history


def training_channel(cfg: ExperimentConfig, scheme: str):
    """(mode, p, packet spec) of the channel a run trains and validates under: Scheme I the ideal
    channel, Scheme II ``channel.train_channel`` when set (``v2vlc train --channel``), else
    ``channel.train_mode`` with p ~ U[0,1] per CAV feature (DRAW_P)."""
    if scheme == "ideal":
        return "ideal", DRAW_P, None
    if cfg.channel.train_channel:
        return parse_train_channel(cfg.channel.train_channel)
    return cfg.channel.train_mode, DRAW_P, None


def _start_run(cfg: ExperimentConfig, scheme: str, last: Path, device, rank: int, n_epochs: int,
               resume: bool, is_main: bool, log) -> _Run:
    """A fresh run (seeded init, optional ``train.init_from`` weights, seeded generators) or,
    with ``resume`` and an existing ``last``, the run restored from it."""
    tc = cfg.train
    # Seeded model init: identical weights on every rank and for every rerun.
    model = seeded_detector(cfg, tc.seed).to(device)
    if tc.init_from:
        loaded, kept = init_weights_from(model, tc.init_from)
        if is_main:
            log(f"initialised {loaded} tensors from {tc.init_from}; {kept} keep their seeded init")
    if tc.freeze_encoder:
        model.freeze_encoder()
    if tc.trainable:
        kept = model.train_only(tc.trainable)
        if is_main:
            log(f"train.trainable: {kept} parameter tensors train ({', '.join(tc.trainable)}); the rest stay fixed")
    optim = torch.optim.Adam([q for q in model.parameters() if q.requires_grad], lr=tc.lr,
                             weight_decay=tc.weight_decay)
    sched = lr_schedule(optim, tc, n_epochs)
    run = _Run(model, optim, sched, channel_gen=torch.Generator().manual_seed(tc.seed * 1000 + 17 + rank),
               shuffle_gen=torch.Generator().manual_seed(tc.seed),
               history={"config": cfg.name, "scheme": scheme, "epochs": [], "best_ap_50": -1.0})
    if resume and last.is_file():
        state = read_checkpoint(last)
        # compared as validated configs: a key added to the schema since (with its default) is no change
        if config_from_dict(state["config"], str(last)).to_dict() != cfg.to_dict() or state.get("scheme") != scheme:
            raise ConfigError(f"{last}: existing run has a different config or scheme; use a new --out "
                              "or pass --no-resume")
        model.load_state_dict(state["model"])
        optim.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        run.channel_gen.set_state(state["channel_rng"])
        run.shuffle_gen.set_state(state["shuffle_rng"])
        run.history = state["history"]
        run.start_epoch = state["epoch"] + 1
        if is_main:
            log(f"resumed {last} at epoch {run.start_epoch}/{n_epochs}")
    return run


def _train_loader(cfg: ExperimentConfig, data_dir, max_frames: int, shuffle_gen, world: int, rank: int):
    """(training loader, DistributedSampler or None): shuffled by ``shuffle_gen`` in one process,
    by a DistributedSampler seeded by ``train.seed`` under DDP."""
    tc = cfg.train
    # a frozen encoder's frames are encoded once, so their decoded points need not stay in memory
    dataset = CoopDataset(data_dir, cfg, train=True, max_frames=max_frames, cache=not tc.freeze_encoder)
    loader = make_loader(data_dir, cfg, train=True, batch_size=tc.batch_size, max_frames=max_frames,
                         shuffle=True, generator=shuffle_gen, num_workers=tc.num_workers, dataset=dataset)
    if world <= 1:
        return loader, None
    sampler = torch.utils.data.distributed.DistributedSampler(loader.dataset, num_replicas=world,
                                                              rank=rank, shuffle=True, seed=tc.seed)
    loader = make_loader(data_dir, cfg, train=True, batch_size=tc.batch_size, max_frames=max_frames,
                         sampler=sampler, num_workers=tc.num_workers, dataset=loader.dataset)
    return loader, sampler


def _train_epoch(run: _Run, train_model, batches, channel, device, grad_clip: float, desc: str,
                 progress: bool) -> dict:
    """One pass over the batches (a loader, or a frozen encoder's cached epoch whose batches carry
    their ``clean`` features): forward through ``channel``, loss, clipped Adam step; then the
    scheduler step. Returns the epoch's log entry (steps, learning rate, seconds, mean loss parts)."""
    model, optim = run.model, run.optim
    model.train()
    for norm in model.fixed_norms():  # frozen weights keep their batch-norm statistics too
        norm.eval()
    trained = [q for q in model.parameters() if q.requires_grad]
    sums: dict[str, float] = {}
    steps = 0
    t_epoch = time.perf_counter()
    bar = tqdm(batches, desc=desc, unit="step", disable=not progress, leave=False)
    for batch in bar:
        batch = _to_device(batch, device)
        if "clean" in batch:
            out = model.forward_features(batch["clean"], batch["record_len"], channel)
        else:
            out = train_model(batch, channel=channel)
        total, parts = model.loss(out, batch)
        optim.zero_grad(set_to_none=True)
        total.backward()
        torch.nn.utils.clip_grad_norm_(trained, grad_clip)
        optim.step()
        steps += 1
        for k, v in parts.items():
            sums[k] = sums.get(k, 0.0) + float(v.detach() if torch.is_tensor(v) else v)
        bar.set_postfix(loss=f"{float(total.detach()):.3f}")
    run.sched.step()
    return {"steps": steps, "lr": optim.param_groups[0]["lr"],
            "seconds": round(time.perf_counter() - t_epoch, 1),
            **{f"loss_{k}": round(v / max(1, steps), 5) for k, v in sums.items()}}


def _save_epoch(run: _Run, cfg: ExperimentConfig, scheme: str, out_dir: Path, epoch: int, epoch_log: dict,
                validated: bool) -> None:
    """Append the epoch to the history; write last.pt (resumable), best.pt (best validation
    AP@0.5, or every epoch without validation) and history.json."""
    history = run.history
    history["epochs"].append(epoch_log)
    improved = epoch_log.get("val_ap_50", -1.0) > history["best_ap_50"]
    if improved:
        history["best_ap_50"] = epoch_log["val_ap_50"]
    common = {"scheme": scheme, "history": history, "epoch": epoch}
    save_checkpoint(out_dir / "last.pt", run.model, cfg, optimizer=run.optim.state_dict(),
                    scheduler=run.sched.state_dict(), channel_rng=run.channel_gen.get_state(),
                    shuffle_rng=run.shuffle_gen.get_state(), **common)
    if improved or not validated:
        save_checkpoint(out_dir / "best.pt", run.model, cfg, **common)
    (out_dir / "history.json").write_text(json.dumps(history, indent=2))


def _save_init_weights(run: _Run, cfg: ExperimentConfig, scheme: str, out_dir: Path) -> None:
    """A run of 0 epochs: its init weights are its best.pt and last.pt (before the post-training
    steps); it has no validation AP of its own."""
    run.history["best_ap_50"] = None
    common = {"scheme": scheme, "history": run.history, "epoch": -1}
    save_checkpoint(out_dir / "last.pt", run.model, cfg, optimizer=run.optim.state_dict(),
                    scheduler=run.sched.state_dict(), channel_rng=run.channel_gen.get_state(),
                    shuffle_rng=run.shuffle_gen.get_state(), **common)
    save_checkpoint(out_dir / "best.pt", run.model, cfg, **common)


def _finish_checkpoints(run: _Run, cfg: ExperimentConfig, data_dir, out_dir: Path, max_frames: int,
                        dataset, device, frozen: FrozenFeatures | None) -> None:
    """The post-training steps, for each checkpoint with ITS OWN weights (best.pt is usually an
    earlier epoch than last.pt): with ``fusion.clean_norm`` the clean statistics of its fusion's
    batch norm (the first ``train.clean_norm_frames`` training frames, clean), then the range of
    its shared feature, measured on the same unshuffled training batches for both (the shuffled
    loader would hand each measurement other frames). The model ends with the last epoch's
    weights. Rewrites history.json with both ranges and the calibration's frame count."""
    model, history = run.model, run.history
    range_loader = make_loader(data_dir, cfg, train=True, batch_size=cfg.train.batch_size, max_frames=max_frames,
                               dataset=dataset)
    for name in ("best.pt", "last.pt"):
        p = out_dir / name
        if p.is_file():
            state = read_checkpoint(p)
            model.load_state_dict(state["model"])
            if cfg.fusion.clean_norm:
                counted = calibrate_clean_norm(model, _clean_frames(model, cfg, data_dir, dataset, frozen, device))
                state["model"] = model.state_dict()
                history[f"clean_norm_frames_{p.stem}"] = counted
            state["feature_range"] = measure_feature_range(model, range_loader, device, max_batches=8)
            write_checkpoint(p, state)
            history[f"feature_range_{p.stem}"] = state["feature_range"]
    (out_dir / "history.json").write_text(json.dumps(history, indent=2))


def _clean_frames(model, cfg: ExperimentConfig, data_dir, dataset, frozen: FrozenFeatures | None, device):
    """The clean shared features of the first ``train.clean_norm_frames`` training frames, one
    frame at a time: a frozen encoder's cached ones, else encoded now."""
    n = cfg.train.clean_norm_frames
    if frozen is not None:
        yield from (f.to(device) for f in frozen.features[:n])
        return
    for batch in make_loader(data_dir, cfg, train=True, batch_size=1, max_frames=n, dataset=dataset):
        with torch.no_grad():
            features = model.encode_batch(_to_device(batch, device))
        yield features


def init_weights_from(model: torch.nn.Module, checkpoint: str | Path) -> tuple[int, int]:
    """Copy into ``model`` every tensor of ``checkpoint`` whose name and shape match (e.g. the
    encoder, fusion and head of a Scheme I model into a model that adds a repair network);
    returns (tensors loaded, model tensors left at their init). A relative path is looked up
    from the working directory, then from the repository root (``v2vlc_core/checkpoints/...``)."""
    path = Path(checkpoint)
    if not path.is_file() and not path.is_absolute():
        path = Path(__file__).resolve().parents[2] / checkpoint
    if not path.is_file():
        raise ConfigError(f"train.init_from: no checkpoint at {checkpoint}")
    source = read_checkpoint(path)["model"]
    own = model.state_dict()
    match = {k: v for k, v in source.items() if k in own and own[k].shape == v.shape}
    if not match:
        raise ConfigError(f"train.init_from: {checkpoint} shares no tensor (name and shape) with this model")
    model.load_state_dict(match, strict=False)
    return len(match), len(own) - len(match)


def lr_schedule(optim: torch.optim.Optimizer, tc, n_epochs: int) -> torch.optim.lr_scheduler.LRScheduler:
    """The per-epoch learning-rate schedule of ``train.schedule`` for a run of ``n_epochs``:
    "step" multiplies by ``lr_gamma`` every ``lr_step_epochs`` (moved with ``--epochs``, see
    :func:`lr_step_epochs`); "cosine" ramps linearly over ``warmup_epochs`` then decays along a
    half cosine to ``lr_min_ratio`` times the base rate at the last epoch."""
    if tc.schedule == "step":
        return torch.optim.lr_scheduler.StepLR(optim, step_size=lr_step_epochs(tc.lr_step_epochs, tc.epochs, n_epochs),
                                               gamma=tc.lr_gamma)
    return torch.optim.lr_scheduler.LambdaLR(
        optim, lambda epoch: cosine_factor(epoch, n_epochs, tc.warmup_epochs, tc.lr_min_ratio))


def cosine_factor(epoch: int, n_epochs: int, warmup_epochs: int, min_ratio: float) -> float:
    """Multiplier of the base rate in ``epoch`` (0-based) of the "cosine" schedule."""
    warmup = min(warmup_epochs, n_epochs - 1)
    if epoch < warmup:
        return (epoch + 1) / (warmup + 1)
    span = max(1, n_epochs - 1 - warmup)
    progress = min(1.0, (epoch - warmup) / span)
    return min_ratio + (1.0 - min_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def lr_step_epochs(step: int, config_epochs: int, n_epochs: int) -> int:
    """The learning-rate drop of a run whose length is overridden (``--epochs``) sits at the same
    fraction of training as in the config (10 of 14 -> 4 of 6), so a short run still gets its
    low-rate phase; the config's own length keeps the config's step."""
    if n_epochs == config_epochs:
        return step
    return max(1, round(step * n_epochs / config_epochs))


@torch.no_grad()
def measure_feature_range(model, loader, device, max_batches: int = 8) -> list[float]:
    """Value range of the clean shared feature (the paper measured [0, 29.5] on OPV2V)."""
    model.eval()
    lo, hi = math.inf, -math.inf
    for i, batch in enumerate(loader):
        if i >= max_batches:
            break
        batch = _to_device(batch, device)
        feats = model.encode_batch(batch)
        lo, hi = min(lo, float(feats.min())), max(hi, float(feats.max()))
    return [round(lo, 4), round(hi, 4)] if np.isfinite(lo) else [0.0, 0.0]


def _to_device(batch: dict, device) -> dict:
    if device.type == "cpu":
        return batch
    return {k: (v.to(device) if torch.is_tensor(v) else v) for k, v in batch.items()}
