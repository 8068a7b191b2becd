"""Cooperation under loss: does a model really use the other vehicles? (issue 11's targets)

    v2vlc bench cooperation -- [--checkpoint CKPT] [--reference CKPT] [--control CKPT]
                               [--compare CKPT ...] [--splits DIR ...] [--json OUT] [--plot PNG]

For each split (default: the twin test split and the held-out town style of data/twin2):
- the cooperation gain (AP with CAVs minus AP of the SAME model fed only the ego, same frames and
  ground truth; 95 % paired bootstrap over scenes, then frames) under Lossy with p ~ U[0,1] per
  CAV per frame, and at every fixed p in 0, 0.1, ..., 1.0 (p = 0 is the ideal channel: nothing is
  replaced), all in one pass over the split (``eval.controls.cooperation_checkpoint``);
- the same at the ideal channel for ``--reference`` (Scheme I V2VAM: the cooperation a clean
  channel allows), and the ratio of the two ideal gains;
- AP of ``--control`` (the capacity-matched ego-only model, trained without CAVs) under Lossy,
  when given, next to the checkpoint's own ego-only AP;
- the repair quality at p = 0.1, 0.3, 0.5, 0.7, 1.0 (``eval.controls.repair_stats_checkpoint``).
Then every target of issue 11 is printed as met / not met with the numbers behind it.
``--compare`` adds other checkpoints' Lossy sweeps (e.g. the paper's LCRN and Scheme I V2VAM) to
the JSON and to ``--plot``, a picture of the cooperation gain against p with its intervals.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CK = REPO / "v2vlc_core" / "checkpoints"
SWEEP = [round(0.1 * i, 1) for i in range(11)]
REPAIR_PS = (0.1, 0.3, 0.5, 0.7, 1.0)


def _coop(ckpt, split, channel, ps, bootstrap: int):
    """(cooperation record, the frames of its first run) of a checkpoint on a split."""
    from v2vlc_core.eval.controls import cooperation_frames, cooperation_record

    cfg, state, runs, ego_frames, t0 = cooperation_frames(ckpt, split, channel=channel, ps=ps, progress=False)
    return cooperation_record(runs, ego_frames, cfg, state, 0, ckpt, split, t0, bootstrap=bootstrap), runs[0][2]


def _difference(mine, theirs, bootstrap: int) -> dict:
    """Paired AP difference mine - theirs: the same frames and, with the same seed and data, the
    same corruption draws for both models."""
    from v2vlc_core.eval.bootstrap import bootstrap_ap_difference

    diff = bootstrap_ap_difference(mine, theirs, bootstrap=bootstrap)
    return {k: diff[k] for k in ("ap_30", "ap_50", "ap_70")}


def measure(ckpt, reference, control, split, bootstrap: int, no_fusion=None):
    """All measurements of one split (see the module docstring); returns (them, the checked
    model's Lossy U[0,1] frames, for --compare)."""
    from v2vlc_core.eval.controls import repair_stats_checkpoint
    from v2vlc_core.eval.evaluate import evaluate_checkpoint

    coop, mine = _coop(ckpt, split, "lossy", [None] + SWEEP, bootstrap)
    ref, _ = _coop(reference, split, "ideal", [None], bootstrap)
    out = {"split": str(split), "method": coop["method"], "frames": coop["frames"], "scenes": coop["scenes"],
           "ego_only": {k: coop["ego_only"][k] for k in ("ap_30", "ap_50", "ap_70")},
           "lossy": {k: coop["runs"][0][k] for k in ("ap_30", "ap_50", "ap_70", "cooperation_gain")},
           "sweep": [{"p": p, "ap_50": r["ap_50"], "ap_70": r["ap_70"], "cooperation_gain": r["cooperation_gain"]}
                     for p, r in zip(SWEEP, coop["runs"][1:])],
           "reference": {"checkpoint": str(reference), "ap_50": ref["runs"][0]["ap_50"],
                         "ap_70": ref["runs"][0]["ap_70"], "ego_only_ap_50": ref["ego_only"]["ap_50"],
                         "ego_only_ap_70": ref["ego_only"]["ap_70"], "cooperation_gain": ref["cooperation_gain"]},
           "repair": repair_stats_checkpoint(ckpt, split, ps=REPAIR_PS, progress=False)["per_p"]}
    if no_fusion:
        res, _ = evaluate_checkpoint(no_fusion, split, channel="ideal", progress=False)
        out["no_fusion"] = {"checkpoint": str(no_fusion), **{k: res[k] for k in ("ap_30", "ap_50", "ap_70")}}
    if control:
        res, theirs = evaluate_checkpoint(control, split, channel="lossy", p=None, seed=0, progress=False)
        out["control"] = {"checkpoint": str(control), **{k: res[k] for k in ("ap_30", "ap_50", "ap_70")},
                          "difference": _difference(mine, theirs, bootstrap)}
    return out, mine


def compared(mine, ckpt, split, bootstrap: int) -> dict:
    """Another checkpoint for --compare: its cooperation gain under Lossy U[0,1] and per fixed p,
    and the checked model's paired AP difference to it under Lossy U[0,1] (``mine``: the checked
    model's Lossy U[0,1] frames of this split)."""
    coop, theirs = _coop(ckpt, split, "lossy", [None] + SWEEP, bootstrap)
    return {"checkpoint": str(ckpt), "method": coop["method"], "scheme": coop["scheme"],
            "ego_only": {k: coop["ego_only"][k] for k in ("ap_50", "ap_70")},
            "lossy": {k: coop["runs"][0][k] for k in ("ap_50", "ap_70", "cooperation_gain")},
            "sweep": [{"p": p, "ap_50": r["ap_50"], "ap_70": r["ap_70"], "cooperation_gain": r["cooperation_gain"]}
                      for p, r in zip(SWEEP, coop["runs"][1:])],
            "checked_minus_this": _difference(mine, theirs, bootstrap)}


def targets(split: dict) -> list[tuple[str, bool, str]]:
    """(target, met, numbers) rows of issue 11 for one split."""
    rows = []
    g = split["lossy"]["cooperation_gain"]
    for key, need in (("ap_50", 0.10), ("ap_70", 0.05)):
        v = g[key]
        rows.append((f"Lossy U[0,1] gain {key} >= {need:.2f}, interval above 0",
                     v["value"] >= need and v["lo"] > 0,
                     f"{v['value']:+.3f} [{v['lo']:+.3f}, {v['hi']:+.3f}]"))
    worst = min(split["sweep"], key=lambda s: s["cooperation_gain"]["ap_50"]["lo"])
    lo = worst["cooperation_gain"]["ap_50"]["lo"]
    rows.append(("every fixed p: AP@0.5 gain lower bound > -0.01", lo > -0.01,
                 f"lowest bound {lo:+.3f} at p = {worst['p']:g}"))
    ideal = split["sweep"][0]["cooperation_gain"]
    for key in ("ap_50", "ap_70"):
        keep = [s for s in split["sweep"] if s["p"] <= 0.3]
        base = ideal[key]["value"]
        ratios = [s["cooperation_gain"][key]["value"] / base if base > 0 else float("nan") for s in keep]
        rows.append((f"p <= 0.3 keeps >= 70 % of the ideal gain ({key})", bool(ratios) and min(ratios) >= 0.7,
                     ", ".join(f"p={s['p']:g}: {r:.2f}" for s, r in zip(keep, ratios))))
        ref = split["reference"]["cooperation_gain"][key]["value"]
        ratio = base / ref if ref > 0 else float("nan")
        rows.append((f"ideal gain >= 70 % of Scheme I V2VAM's ({key})", ratio >= 0.7,
                     f"{base:+.3f} / {ref:+.3f} = {ratio:.2f}"))
    if "no_fusion" in split:
        # the paper's own ratio, (0.783 - 0.602) / (0.861 - 0.602): both gains over NO FUSION (0.602),
        # not over each model's own ego-only output (which differ: a Scheme I model's is weak)
        nf = split["no_fusion"]
        for key in ("ap_50", "ap_70"):
            mine, ref = split["sweep"][0][key] - nf[key], split["reference"][key] - nf[key]
            ratio = mine / ref if ref > 0 else float("nan")
            rows.append((f"(paper's definition) ideal gain over No Fusion >= 70 % of Scheme I V2VAM's ({key})",
                         ratio >= 0.7, f"{mine:+.3f} / {ref:+.3f} = {ratio:.2f}"))
    rep = {round(r["p"], 1): r for r in split["repair"]}
    r3, r7 = rep[0.3], rep[0.7]
    rows.append(("repair p=0.3: corr >= 0.8", (r3["corr_repaired"] or 0) >= 0.8, f"{r3['corr_repaired']:.3f}"))
    rows.append(("repair p=0.3: rel L1 <= 0.5 of zeros'", r3["repaired_over_zero"] <= 0.5,
                 f"{r3['repaired_over_zero']:.3f}"))
    rows.append(("repair p=0.7: corr >= 0.5", (r7["corr_repaired"] or 0) >= 0.5, f"{r7['corr_repaired']:.3f}"))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", default=str(CK / "cpu_v2vam_elcrn__lossy.pt"))
    ap.add_argument("--reference", default=str(CK / "cpu_v2vam__ideal.pt"),
                    help="Scheme I model whose ideal-channel gain is the yardstick")
    ap.add_argument("--control", default=None, help="capacity-matched ego-only checkpoint (optional)")
    ap.add_argument("--compare", nargs="*", default=[], help="other checkpoints whose Lossy sweeps to add")
    ap.add_argument("--splits", nargs="+", default=["data/twin2/test", "data/twin2/test_heldout"])
    ap.add_argument("--plot", default=None, help="write the gain-vs-p picture here (PNG)")
    ap.add_argument("--bootstrap", type=int, default=1000)
    ap.add_argument("--no-fusion", default=str(CK / "cpu_none__ideal.pt"),
                    help="No Fusion checkpoint for the paper's form of the ideal-gain ratio")
    ap.add_argument("--json", default=None)
    ap.add_argument("--merge", nargs="+", default=None,
                    help="only merge these per-split result files (one run per split, e.g. in parallel) "
                         "into --json / --plot")
    args = ap.parse_args(argv)
    for path in [args.checkpoint, args.reference, *args.splits, *args.compare, *(args.merge or [])] + \
            ([args.control] if args.control else []) + ([args.no_fusion] if args.no_fusion else []):
        if not Path(path).exists():
            print(f"bench cooperation: {path} does not exist (generate the splits with `v2vlc scenes "
                  "generate`, see README)", file=sys.stderr)
            return 2
    if args.merge:
        parts = [json.loads(Path(f).read_text()) for f in args.merge]
        result = {**parts[0], "splits": [s for part in parts for s in part["splits"]],
                  "wall_s": sum(part["wall_s"] for part in parts),
                  "all_targets_met": all(part["all_targets_met"] for part in parts)}
        return _write(result, args)
    t0 = time.perf_counter()
    result = {"checkpoint": args.checkpoint, "machine": f"{platform.platform()}, {platform.python_version()}",
              "splits": []}
    all_met = True
    for split in args.splits:
        print(f"[cooperation] {split} ...", file=sys.stderr, flush=True)
        m, mine = measure(args.checkpoint, args.reference, args.control, split, args.bootstrap, args.no_fusion)
        m["targets"] = [{"target": t, "met": ok, "numbers": n} for t, ok, n in targets(m)]
        m["compare"] = [compared(mine, c, split, args.bootstrap) for c in args.compare]
        result["splits"].append(m)
        e, lo = m["ego_only"], m["lossy"]
        print(f"\n{split} ({m['frames']} frames, {m['scenes']} scenes): Lossy U[0,1] AP@0.5 / AP@0.7 "
              f"{lo['ap_50']:.3f} / {lo['ap_70']:.3f}, same model ego-only {e['ap_50']:.3f} / {e['ap_70']:.3f}"
              + (f", capacity-matched ego-only model {m['control']['ap_50']:.3f} / {m['control']['ap_70']:.3f}"
                 if "control" in m else ""))
        if "control" in m:
            d5, d7 = m["control"]["difference"]["ap_50"], m["control"]["difference"]["ap_70"]
            print(f"  checked model minus the capacity-matched control: AP@0.5 {d5['value']:+.3f} "
                  f"[{d5['lo']:+.3f}, {d5['hi']:+.3f}], AP@0.7 {d7['value']:+.3f} [{d7['lo']:+.3f}, {d7['hi']:+.3f}]")
        print("  p     AP@0.5  gain [95 % interval]       AP@0.7  gain [95 % interval]")
        for s in m["sweep"]:
            g5, g7 = s["cooperation_gain"]["ap_50"], s["cooperation_gain"]["ap_70"]
            print(f"  {s['p']:.1f}   {s['ap_50']:.3f}  {g5['value']:+.3f} [{g5['lo']:+.3f}, {g5['hi']:+.3f}]   "
                  f"{s['ap_70']:.3f}  {g7['value']:+.3f} [{g7['lo']:+.3f}, {g7['hi']:+.3f}]")
        for c in m["compare"]:
            g5, g7 = c["lossy"]["cooperation_gain"]["ap_50"], c["lossy"]["cooperation_gain"]["ap_70"]
            d5, d7 = c["checked_minus_this"]["ap_50"], c["checked_minus_this"]["ap_70"]
            print(f"  vs {c['method']} ({c['scheme']}): its Lossy AP@0.5 / AP@0.7 {c['lossy']['ap_50']:.3f} / "
                  f"{c['lossy']['ap_70']:.3f}, its gain {g5['value']:+.3f} [{g5['lo']:+.3f}, {g5['hi']:+.3f}] / "
                  f"{g7['value']:+.3f} [{g7['lo']:+.3f}, {g7['hi']:+.3f}]; checked minus it {d5['value']:+.3f} "
                  f"[{d5['lo']:+.3f}, {d5['hi']:+.3f}] / {d7['value']:+.3f} [{d7['lo']:+.3f}, {d7['hi']:+.3f}]")
        for row in m["targets"]:
            all_met &= row["met"]
            print(f"  [{'met' if row['met'] else 'NOT met'}] {row['target']}: {row['numbers']}")
    result["wall_s"] = round(time.perf_counter() - t0, 1)
    result["all_targets_met"] = all_met
    print(f"\nall targets met: {all_met} ({result['wall_s']} s)")
    return _write(result, args)


def _relative(value):
    """Paths inside the repository written relative to it (the JSON is committed)."""
    if isinstance(value, dict):
        return {k: _relative(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_relative(v) for v in value]
    if isinstance(value, str) and value.startswith(str(REPO) + "/"):
        return value[len(str(REPO)) + 1:]
    return value


def _write(result: dict, args) -> int:
    result = _relative(result)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    if args.plot:
        from v2vlc_core.viz.cooperation import plot_cooperation

        plot_cooperation(result, args.plot)
        print(f"picture: {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
