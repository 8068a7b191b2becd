"""Train (if needed) and ship the default checkpoints with their recorded AP.

    .venv/bin/python bench/ship_checkpoints.py [--data data/twin] [--epochs N] [--runs runs/ship]

One documented command for the shipped models (README "Shipped checkpoints"):
- cpu_v2vam_elcrn__lossy.pt : the default, ours: V2VAM + element-aware LCRN, fine-tuned in Scheme II
  from cpu_v2vam__ideal.pt (so that one is trained first);
- cpu_v2vam_elcrn_ego__lossy.pt : its capacity-matched ego-only control (same architecture, init and
  schedule, never sees a CAV);
- cpu_v2vam_lcrn__lossy.pt : the paper's V2VAM + LCRN trained in Scheme II;
- cpu_none__ideal.pt       : No Fusion (what `make demo` compares against);
- cpu_v2vam__ideal.pt      : V2VAM trained in Scheme I (collapses under loss in the paper);
- cpu_rt_v2vam_lcrn__lossy.pt : the paper's V2VAM + LCRN, Scheme II, at the CPU real-time scale
  (half widths);
  the runtime graph's default (scenarios/, `v2vlc bench runtime`);
- cpu_rt_v2vam__ideal.pt : V2VAM, Scheme I, at that scale (the ideal-channel yardstick there, and
  the start of cpu_rt_v2vam_elcrn, which is not shipped: see README);
- cpu_rt_none__ideal.pt    : No Fusion at that scale (the demo's like-for-like baseline).

Each is trained with `v2vlc train <config> --scheme S --data DATA/train --val DATA/validate`, then
evaluated on DATA/test and DATA/test_heldout (ideal and lossy with p ~ U[0,1], seed 0) and on the shipped small scene
tests/fixtures/twin_small/test (the figure tests/test_shipped_checkpoints.py reproduces). The
weights are stored without optimiser state in v2vlc_core/checkpoints/, the figures in
v2vlc_core/checkpoints/recorded_ap.json.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHIP_DIR = REPO / "v2vlc_core" / "checkpoints"
FIXTURE = REPO / "tests" / "fixtures" / "twin_small" / "test"
SHIPPED = [("cpu_v2vam_lcrn", "lossy"), ("cpu_none", "ideal"), ("cpu_v2vam", "ideal"),
           ("cpu_v2vam_elcrn", "lossy"), ("cpu_v2vam_elcrn_ego", "lossy"),
           ("cpu_rt_v2vam_lcrn", "lossy"), ("cpu_rt_none", "ideal"), ("cpu_rt_v2vam", "ideal")]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default="data/twin")
    ap.add_argument("--runs", default="runs/ship")
    ap.add_argument("--epochs", type=int, default=None, help="override the configs' train.epochs")
    ap.add_argument("--only", nargs="*", default=None, help="config__scheme names to (re)ship")
    ap.add_argument("--skip-train", action="store_true", help="ship what the run folders hold now")
    args = ap.parse_args(argv)
    from v2vlc_core.checkpoint import read_checkpoint, write_checkpoint
    from v2vlc_core.eval.evaluate import evaluate_checkpoint

    data, runs = Path(args.data), Path(args.runs)
    SHIP_DIR.mkdir(parents=True, exist_ok=True)
    rec_path = SHIP_DIR / "recorded_ap.json"
    recorded = json.loads(rec_path.read_text()) if rec_path.is_file() else {}
    for config, scheme in SHIPPED:
        name = f"{config}__{scheme}"
        if args.only and name not in args.only:
            continue
        run = runs / name
        cmd = [sys.executable, "-m", "v2vlc_core.cli.main", "train", config, "--scheme", scheme, "--data",
               str(data / "train"), "--val", str(data / "validate"), "--out", str(run)]
        if args.epochs:
            cmd += ["--epochs", str(args.epochs)]
        if not args.skip_train:
            print("[ship]", " ".join(cmd[2:]).replace("v2vlc_core.cli.main", "v2vlc"), flush=True)
            subprocess.run(cmd, check=True)
        state = read_checkpoint(run / "best.pt")
        slim = {k: v for k, v in state.items() if k in ("format", "config", "model", "scheme", "epoch",
                                                          "feature_range")}
        slim["history"] = {k: v for k, v in state["history"].items() if k != "config"}
        target = SHIP_DIR / f"{name}.pt"
        write_checkpoint(target, slim)
        entry = {"checkpoint": str(target.relative_to(REPO)), "config": config, "scheme": scheme,
                 "train_command": f"v2vlc train {config} --scheme {scheme} --data {data}/train --val "
                                  f"{data}/validate --out {run}" + (f" --epochs {args.epochs}" if args.epochs else ""),
                 "epoch": state["epoch"] + 1, "feature_range": state.get("feature_range")}
        for split_name, split_dir in (("test", data / "test"), ("heldout", data / "test_heldout"), ("fixture", FIXTURE)):
            if not split_dir.is_dir():
                continue
            for channel in ("ideal", "lossy"):
                res, _ = evaluate_checkpoint(target, split_dir, channel=channel, p=None, seed=0, progress=False)
                entry[f"{split_name}_{channel}"] = {k: res[k] for k in ("ap_30", "ap_50", "ap_70", "frames")}
                print(f"[ship] {name} {split_name} {channel}: AP50 {res['ap_50']:.3f} AP70 {res['ap_70']:.3f}",
                      flush=True)
        recorded[name] = entry
        rec_path.write_text(json.dumps(recorded, indent=2) + "\n")
    print(f"[ship] wrote {rec_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
