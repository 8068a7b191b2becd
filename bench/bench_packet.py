"""Detection under packet loss, offline (`v2vlc bench packet`): AP@0.5 / AP@0.7 against the
fragment loss rate, Bernoulli and bursty (Gilbert-Elliott, mean burst --burst fragments), for
each checkpoint with its own ego-only control (the cooperation gain, a 95 % paired bootstrap
interval over scenes and frames). The channel is the link's packet channel
(``channel.offline.packet_loss``: raw float32 features in --mtu-byte fragments, a lost header or
trailer fragment loses the feature).

    v2vlc bench packet [--checkpoints CKPT ...] [--data DIR ...] [--loss 0 0.1 0.2 0.4 0.6]
                       [--burst 8] [--json OUT] [--plot PNG]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from v2vlc_core.channel.codec import LAYOUTS
from v2vlc_core.channel.spec import FRAGMENT_LOSS_KINDS, fragment_loss_spec
from v2vlc_core.checkpoint import load_model
from v2vlc_core.eval.bootstrap import bootstrap_ap_difference
from v2vlc_core.eval.evaluate import make_loader, run_inference_jobs, summarise

REPO = Path(__file__).resolve().parents[1]
CKPTS = REPO / "v2vlc_core" / "checkpoints"


def run_model(ckpt: Path, data: Path, args) -> dict:
    """One checkpoint on one split: the ego-only control, then AP and gain per loss model and rate."""
    model, _, _ = load_model(ckpt)
    loader = make_loader(data, model.cfg, train=False, batch_size=1, max_frames=args.max_frames)
    alone = run_inference_jobs(model, loader, [("ideal", None, True)], progress=False)[0]
    out = {"checkpoint": str(ckpt), "ego_only": {k: summarise(alone)[k] for k in ("ap_50", "ap_70")}, "curves": {}}
    for kind in FRAGMENT_LOSS_KINDS:
        rows = []
        for loss in args.loss:
            spec = fragment_loss_spec(kind, loss, args.burst, args.mtu)
            frames = run_inference_jobs(model, loader, [("packet", None)], progress=False, packet=spec,
                                        seed=args.seed, layout=args.layout)[0]
            gain = bootstrap_ap_difference(frames, alone, bootstrap=args.bootstrap)
            ap = summarise(frames)
            rows.append({"loss": loss, "ap_50": ap["ap_50"], "ap_70": ap["ap_70"],
                         "gain": {k: {x: gain[k][x] for x in ("value", "lo", "hi")} for k in ("ap_50", "ap_70")}})
            g5, g7 = rows[-1]["gain"]["ap_50"], rows[-1]["gain"]["ap_70"]
            print(f"  {ckpt.stem:28s} {kind:9s} loss {loss:4.2f}: AP@0.5 {ap['ap_50']:.4f} AP@0.7 {ap['ap_70']:.4f}"
                  f"  gain AP@0.5 {g5['value']:+.4f} [{g5['lo']:+.4f}, {g5['hi']:+.4f}]"
                  f"  AP@0.7 {g7['value']:+.4f} [{g7['lo']:+.4f}, {g7['hi']:+.4f}]", flush=True)
            if kind == "bursty" and loss == 0.0:
                rows[-1]["same_as"] = "bernoulli"
        out["curves"][kind] = rows
    return out


def plot(result: dict, path: Path) -> None:
    """AP@0.5 and AP@0.7 against the loss rate: per split one row, per checkpoint a colour,
    Bernoulli solid, bursty dashed, the ego-only control dotted."""
    from v2vlc_core.viz import method_colour, pyplot

    plt = pyplot()
    splits = result["splits"]
    fig, axes = plt.subplots(len(splits), 2, figsize=(11, 3.8 * len(splits)), squeeze=False)
    for row, sp in enumerate(splits):
        for col, key in enumerate(("ap_50", "ap_70")):
            ax = axes[row][col]
            for m in sp["models"]:
                name = Path(m["checkpoint"]).stem
                colour = method_colour(name)
                for kind, ls in (("bernoulli", "-"), ("bursty", "--")):
                    c = m["curves"][kind]
                    ax.plot([r["loss"] for r in c], [r[key] for r in c], ls, marker="o", ms=3, color=colour,
                            label=f"{name} ({kind})")
                ax.axhline(m["ego_only"][key], color=colour, ls=":", lw=1, label=f"{name}: its ego only")
            ax.set_title(f"{Path(sp['split']).name}: {key.replace('ap_', 'AP@0.')}")
            ax.set_xlabel("fragment loss rate")
            ax.grid(alpha=0.3)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=7, frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--checkpoints", nargs="+", default=[str(CKPTS / "cpu_v2vam_elcrn__lossy.pt")],
                    help="e.g. also a run of config cpu_v2vam_elcrn_packet (runs/<dir>/best.pt)")
    ap.add_argument("--data", nargs="+", default=[str(REPO / "data" / "twin2" / "test")])
    ap.add_argument("--loss", type=float, nargs="+", default=[0.0, 0.1, 0.2, 0.4, 0.6])
    ap.add_argument("--burst", type=float, default=8.0, help="mean burst length (fragments) of the bursty channel")
    ap.add_argument("--mtu", type=int, default=1200)
    ap.add_argument("--layout", default="chw", choices=LAYOUTS,
                    help="the features' element order on the wire: what a lost fragment takes")
    ap.add_argument("--max-frames", type=int, default=0)
    ap.add_argument("--bootstrap", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0, help="seed of the channel's draws")
    ap.add_argument("--json", default=None)
    ap.add_argument("--plot", default=None)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    result = {"loss": args.loss, "burst": args.burst, "mtu": args.mtu, "layout": args.layout, "splits": []}
    for d in args.data:
        print(f"{d}:", flush=True)
        result["splits"].append({"split": d, "models": [run_model(Path(c), Path(d), args) for c in args.checkpoints]})
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    if args.plot:
        plot(result, Path(args.plot))
    return 0


if __name__ == "__main__":
    sys.exit(main())
