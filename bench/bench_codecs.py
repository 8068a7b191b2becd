"""The shared feature's codecs against the link budget (`v2vlc bench codecs`): bytes per CAV per
frame and the AP change against raw float32, with a 95 % paired bootstrap interval over scenes
and frames, on the same frames (the codec runs between the CAV's encoder and the ego's fusion,
offline: ``channel.offline.codec_round_trip``, the same encode / decode as the graph's nodes).

    v2vlc bench codecs [--checkpoint CKPT] [--data DIR ...] [--codecs raw fp16 ...]
                       [--max-frames N] [--budget-kb 75] [--json OUT]

A codec meets the budget when its mean payload is <= --budget-kb and its AP@0.7 change against
raw is within --ap-tolerance (0.01) at both ends of its interval.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from v2vlc_core.channel.codec import encode_tensor
from v2vlc_core.checkpoint import load_model
from v2vlc_core.eval.bootstrap import bootstrap_ap_difference
from v2vlc_core.eval.evaluate import make_loader, run_inference_jobs, summarise
from v2vlc_core.models.agents import non_ego_mask

REPO = Path(__file__).resolve().parents[1]
DEFAULT_CKPT = REPO / "v2vlc_core" / "checkpoints" / "cpu_rt_v2vam_lcrn__lossy.pt"


@torch.no_grad()
def payload_bytes(model, loader, codecs, max_features: int = 40) -> dict[str, float]:
    """Mean encoded payload of a CAV feature per codec, over the first ``max_features`` CAV features."""
    sizes = {c: [] for c in codecs}
    seen = 0
    for batch in loader:
        clean = model.encode_batch(batch)
        for i in torch.nonzero(non_ego_mask(batch["record_len"])).reshape(-1).tolist():
            arr = clean[i].cpu().numpy()
            for c in codecs:
                sizes[c].append(len(encode_tensor(arr, c)[0]))
            seen += 1
        if seen >= max_features:
            break
    return {c: float(np.mean(v)) if v else 0.0 for c, v in sizes.items()}


def run_split(model, data: Path, codecs, args) -> dict:
    """Per codec on one split: AP, bytes, the paired difference against raw."""
    loader = make_loader(data, model.cfg, train=False, batch_size=1, max_frames=args.max_frames)
    frames = {c: run_inference_jobs(model, loader, [("ideal", None)], progress=False, codec=c)[0] for c in codecs}
    nbytes = payload_bytes(model, loader, codecs)
    rows = []
    for c in codecs:
        diff = bootstrap_ap_difference(frames[c], frames["raw"], bootstrap=args.bootstrap)
        ap = summarise(frames[c])
        d7 = diff["ap_70"]
        rows.append({"codec": c, "bytes_per_cav": nbytes[c], "ap_50": ap["ap_50"], "ap_70": ap["ap_70"],
                     "vs_raw": {k: diff[k] for k in ("ap_50", "ap_70")},
                     "meets_budget": bool(nbytes[c] <= args.budget_kb * 1000
                                          and max(abs(d7["lo"]), abs(d7["hi"])) <= args.ap_tolerance)})
    return {"split": str(data), "frames": len(frames["raw"]), "codecs": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--checkpoint", default=str(DEFAULT_CKPT), help="the model whose shared feature is coded")
    ap.add_argument("--data", nargs="+", default=[str(REPO / "data" / "twin2" / "test")], help="split folders")
    ap.add_argument("--codecs", nargs="+", default=["raw", "fp16", "int8", "zlib+raw", "zlib+fp16", "zlib+int8",
                                                    "sparse+raw", "sparse+fp16", "sparse+int8"])
    ap.add_argument("--max-frames", type=int, default=0, help="0: every frame of the split")
    ap.add_argument("--budget-kb", type=float, default=75.0, help="bytes per CAV per frame the link allows (kB)")
    ap.add_argument("--ap-tolerance", type=float, default=0.01, help="allowed AP@0.7 change against raw")
    ap.add_argument("--bootstrap", type=int, default=1000)
    ap.add_argument("--json", default=None, help="write the result here")
    args = ap.parse_args(argv)
    codecs = ["raw"] + [c for c in args.codecs if c != "raw"]
    torch.set_num_threads(1)
    model, _, _ = load_model(args.checkpoint)
    result = {"checkpoint": args.checkpoint, "budget_kb": args.budget_kb, "ap_tolerance": args.ap_tolerance,
              "splits": [run_split(model, Path(d), codecs, args) for d in args.data]}
    for sp in result["splits"]:
        print(f"{sp['split']} ({sp['frames']} frames):")
        for r in sp["codecs"]:
            d5, d7 = r["vs_raw"]["ap_50"], r["vs_raw"]["ap_70"]
            print(f"  {r['codec']:10s} {r['bytes_per_cav'] / 1000:7.1f} kB  AP@0.5 {r['ap_50']:.4f} "
                  f"({d5['value']:+.4f} [{d5['lo']:+.4f}, {d5['hi']:+.4f}])  AP@0.7 {r['ap_70']:.4f} "
                  f"({d7['value']:+.4f} [{d7['lo']:+.4f}, {d7['hi']:+.4f}])  "
                  f"{'meets' if r['meets_budget'] else 'misses'} the budget")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
