"""Probe: how much of a checkpoint's ideal-channel AP hangs on its fusion's batch-norm statistics.

A model fine-tuned under Lossy keeps running statistics averaged over what it saw in training
(mostly repaired, lossy CAV features). This recomputes the fusion module's batch-norm statistics
(a cumulative average, weights untouched) on the features of N training frames sent through one
channel, then evaluates a split on the ideal channel and under Lossy p ~ U[0,1] - the same
frames, seed and AP as ``v2vlc eval CKPT --data SPLIT --seed 0 --channel ...``. ``--calibrate
none`` evaluates the checkpoint as it is (the control).

    python bench/probe_fusion_norm.py CKPT --data data/study2/test_heldout --calibrate ideal
"""

from __future__ import annotations

import argparse
import json

import torch

from v2vlc_core.channel.offline import channel_step
from v2vlc_core.checkpoint import load_model
from v2vlc_core.eval.evaluate import make_loader, run_inference_jobs, summarise


def fusion_norms(model) -> list[torch.nn.Module]:
    """The batch norms of the model's fusion module."""
    return [m for m in model.fusion.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]


@torch.no_grad()
def recalibrate(model, cfg, train_dir: str, frames: int, channel: str, seed: int = 0) -> int:
    """Replace the fusion's batch-norm running statistics by their average over ``frames`` training
    frames sent through ``channel`` ("ideal" or "lossy"); returns the number of norms reset."""
    model.eval()
    norms = fusion_norms(model)
    for m in norms:
        m.reset_running_stats()
        m.momentum = None   # cumulative average over the calibration frames
        m.train()
    step = channel_step(cfg, channel, None, torch.Generator().manual_seed(seed))
    for batch in make_loader(train_dir, cfg, train=False, batch_size=1, max_frames=frames):
        model.forward_features(model.encode_batch(batch), batch["record_len"], step)
    model.eval()
    return len(norms)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint")
    ap.add_argument("--data", required=True, help="the split to evaluate")
    ap.add_argument("--train", default="data/study2/train", help="frames to calibrate on")
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--calibrate", choices=("none", "ideal", "lossy"), default="ideal")
    args = ap.parse_args(argv)
    model, cfg, _ = load_model(args.checkpoint)
    calibrated = args.calibrate != "none"
    reset = recalibrate(model, cfg, args.train, args.frames, args.calibrate) if calibrated else 0
    loader = make_loader(args.data, cfg, train=False, batch_size=1)
    frames = run_inference_jobs(model, loader, [("ideal", None), ("lossy", None)], seed=0, progress=False)
    out = {"checkpoint": args.checkpoint, "data": args.data, "calibrate": args.calibrate,
           "calibration_frames": args.frames if calibrated else 0, "norms_reset": reset}
    for name, f in zip(("ideal", "lossy__U"), frames):
        s = summarise(f)
        out[name] = {k: round(s[k], 4) for k in ("ap_30", "ap_50", "ap_70")}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
