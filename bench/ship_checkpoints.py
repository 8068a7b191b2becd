"""Train (if needed) and ship the default checkpoints with their recorded AP.

    .venv/bin/python bench/ship_checkpoints.py [--data data/twin] [--epochs N] [--runs runs/ship]
    .venv/bin/python bench/ship_checkpoints.py --data data/twin2 --from-study v3 --only NAME ...

One documented command for the shipped models (README "Shipped checkpoints"):
- cpu_v2vam_elcrn__lossy.pt : ours, V2VAM + element-aware LCRN, fine-tuned in Scheme II from
  cpu_v2vam__ideal.pt (so that one is trained first); the study's texts call its row "the default";
- cpu_v2vam_elcrn_cleannorm__lossy.pt : its weights with clean-channel statistics in the fusion's
  batch norm for frames that arrive intact (`v2vlc train cpu_v2vam_elcrn_cleannorm --epochs 0
  --init-from` it: only the calibration);
- cpu_v2vam_elcrn_frame_cleannorm__lossy.pt : the same calibration on the weights of ours trained
  with its intact curriculum drawn per frame (channel.train_ideal_unit: frame; study v3 trains
  those weights as cpu_v2vam_elcrn__lossy__frame_ideal, then calibrates them with 0 epochs);
- cpu_v2vam_elcrn_frame_known_mixed__lossy.pt : **the default**: those per-frame weights fine-tuned
  with known erasures on Lossy and the packet channel mixed, then calibrated the same way;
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

With --from-study, a checkpoint is not trained here but adopted from a finished run of that study
(its seed --seed): the committed copy under the study's records, or the run's own folder on this
machine; its entry records the study's training command and the record it comes from, and it is
evaluated on the same splits as the others, so the table compares like with like.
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
# config__scheme, as the study names its rows
SHIPPED = ["cpu_v2vam_lcrn__lossy", "cpu_none__ideal", "cpu_v2vam__ideal", "cpu_v2vam_elcrn__lossy",
           "cpu_v2vam_elcrn_cleannorm__lossy", "cpu_v2vam_elcrn_frame_cleannorm__lossy",
           "cpu_v2vam_elcrn_frame_known_mixed__lossy", "cpu_v2vam_elcrn_ego__lossy",
           "cpu_rt_v2vam_lcrn__lossy", "cpu_rt_none__ideal", "cpu_rt_v2vam__ideal"]


def study_checkpoint(study: str, name: str, seed: int) -> tuple[Path, str, str]:
    """(checkpoint, record path, training command) of study ``study``'s finished run ``name`` at
    ``seed``; a clear error where the run has not finished or its checkpoint is not here."""
    from v2vlc_core.study.records import checkpoint_copy_path, read_record, record_path
    from v2vlc_core.study.runner import run_dir
    from v2vlc_core.study.spec import load_spec

    spec = load_spec(study)
    run_id = f"{name}__s{seed}"
    rec = record_path(spec.records, run_id)
    if not rec.is_file():
        sys.exit(f"ship: study {spec.name} has no finished run {run_id} ({rec} missing)")
    folder = run_dir(spec, spec.run_by_key(name, seed))
    for path in (checkpoint_copy_path(spec.records, run_id), folder / "best.pt"):
        if path.is_file():
            return path, str(rec), read_record(rec)["train"]["command"]
    sys.exit(f"ship: {run_id} finished in study {spec.name}, but its checkpoint is neither committed "
             f"({checkpoint_copy_path(spec.records, run_id)}) nor on this machine ({folder})")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default="data/twin")
    ap.add_argument("--runs", default="runs/ship")
    ap.add_argument("--epochs", type=int, default=None, help="override the configs' train.epochs")
    ap.add_argument("--only", nargs="*", default=None, help="config__scheme names to (re)ship")
    ap.add_argument("--skip-train", action="store_true", help="ship what the run folders hold now")
    ap.add_argument("--from-study", default=None, metavar="STUDY",
                    help="adopt each checkpoint from this study's finished run instead of training it")
    ap.add_argument("--seed", type=int, default=0, help="with --from-study: the training seed of the run adopted")
    ap.add_argument("--ship-dir", default=str(SHIP_DIR), help="where the checkpoints and recorded_ap.json go")
    args = ap.parse_args(argv)
    from v2vlc_core.checkpoint import read_checkpoint, write_checkpoint
    from v2vlc_core.eval.evaluate import evaluate_checkpoint

    unknown = sorted(set(args.only or ()) - set(SHIPPED))
    if unknown:
        sys.exit(f"ship: not a shipped checkpoint: {', '.join(unknown)} (shipped: {', '.join(SHIPPED)})")
    data, runs, ship_dir = Path(args.data), Path(args.runs), Path(args.ship_dir).resolve()
    ship_dir.mkdir(parents=True, exist_ok=True)
    rec_path = ship_dir / "recorded_ap.json"
    recorded = json.loads(rec_path.read_text()) if rec_path.is_file() else {}
    for name in SHIPPED:
        config, scheme = name.split("__")
        if args.only and name not in args.only:
            continue
        run = runs / name
        cmd = [sys.executable, "-m", "v2vlc_core.cli.main", "train", config, "--scheme", scheme, "--data",
               str(data / "train"), "--val", str(data / "validate"), "--out", str(run)]
        if args.epochs:
            cmd += ["--epochs", str(args.epochs)]
        train_command = "v2vlc " + " ".join(cmd[3:])
        adopted = None
        if args.from_study:
            source, adopted, train_command = study_checkpoint(args.from_study, name, args.seed)
        else:
            source = run / "best.pt"
            if not args.skip_train:
                print("[ship]", train_command, flush=True)
                subprocess.run(cmd, check=True)
        state = read_checkpoint(source)
        slim = {k: v for k, v in state.items() if k in ("format", "config", "model", "scheme", "epoch",
                                                          "feature_range")}
        slim["history"] = {k: v for k, v in state["history"].items() if k != "config"}
        if adopted:
            # the study's cache of encoded training frames is a speed setting of its machine, not the model's
            slim["config"] = {**slim["config"], "train": {**slim["config"]["train"], "feature_cache": ""}}
        target = ship_dir / f"{name}.pt"
        write_checkpoint(target, slim)
        shown = target.relative_to(REPO) if target.is_relative_to(REPO) else target
        entry = {"checkpoint": str(shown), "config": config, "scheme": scheme,
                 "train_command": train_command, "epoch": state["epoch"] + 1,
                 "feature_range": state.get("feature_range")}
        if adopted:
            entry["study_record"] = adopted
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
