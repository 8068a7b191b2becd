"""Probe: where a clean-statistics checkpoint loses ideal-channel AP (``fusion.clean_norm``).

Evaluates a split on the ideal channel three ways - the same frames, seed and AP as ``v2vlc eval
CKPT --data SPLIT``:

- ``as_is``: the checkpoint as it is (the control);
- ``all_clean``: every frame with a CAV judged clean (``fusion.clean_norm_share`` near 0), so the
  rule's threshold cannot be what keeps a clean frame on the trained statistics;
- ``no_repair``: the CAV features fused as received, the repair's output replaced by its input
  (its predicted log-scale kept), so the repair cannot be what damages a clean feature.

It also prints the percentiles of the predicted intact share of the split's clean CAV features.

    python bench/probe_clean_path.py CKPT --data data/study2/test_heldout --json probe.json
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from v2vlc_core.checkpoint import load_model
from v2vlc_core.eval.evaluate import make_loader, run_inference_jobs, summarise

MODES = ("as_is", "all_clean", "no_repair")
SHARE_PERCENTILES = (0, 1, 5, 10, 50)


def probe(ckpt: str, data: str, modes=MODES) -> dict:
    """AP@0.3/0.5/0.7 of each mode on the ideal channel, and the clean features' intact shares."""
    model, cfg, _ = load_model(ckpt)
    if not cfg.fusion.clean_norm:
        raise SystemExit(f"{ckpt}: {cfg.name} has no clean-channel statistics (fusion.clean_norm is off)")
    threshold = cfg.fusion.clean_norm_share
    shares: list[float] = []
    repair_parts, mode = model.repair_parts, {"name": "as_is"}

    def patched(cav_features, erased=None):
        aux = repair_parts(cav_features, erased)
        if aux.get("log_scale") is not None and aux["log_scale"].shape[0]:
            shares.extend(model.intact_shares(aux["log_scale"]).tolist())
        if mode["name"] == "no_repair":
            aux["repaired"] = cav_features
        return aux

    model.repair_parts = patched
    loader = make_loader(data, cfg, train=False, batch_size=1)
    out: dict = {"checkpoint": ckpt, "data": data, "clean_norm_share": threshold, "modes": {}}
    for name in modes:
        mode["name"] = name
        model.cfg.fusion.clean_norm_share = 1e-6 if name == "all_clean" else threshold
        shares.clear()
        frames = run_inference_jobs(model, loader, [("ideal", None)], progress=False)[0]
        out["modes"][name] = {k: round(v, 4) for k, v in summarise(frames).items() if k.startswith("ap_")}
        if name == "as_is":
            out["intact_share_percentiles"] = {
                str(q): round(float(np.percentile(shares, q)), 4) for q in SHARE_PERCENTILES}
        print(name, out["modes"][name], flush=True)
    model.cfg.fusion.clean_norm_share = threshold
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint")
    ap.add_argument("--data", required=True, help="split folder, e.g. data/study2/test_heldout")
    ap.add_argument("--modes", default=",".join(MODES), help=f"comma list of {', '.join(MODES)}")
    ap.add_argument("--json", help="write the result here")
    args = ap.parse_args()
    modes = [m for m in args.modes.split(",") if m]
    unknown = sorted(set(modes) - set(MODES))
    if unknown:
        raise SystemExit(f"--modes: unknown {', '.join(unknown)} (known: {', '.join(MODES)})")
    result = probe(args.checkpoint, args.data, modes)
    print("intact share percentiles of the clean CAV features:", result.get("intact_share_percentiles"))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)


if __name__ == "__main__":
    main()
