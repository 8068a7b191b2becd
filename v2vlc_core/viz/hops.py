"""Where the time goes, as a picture: the p50 of every hop segment (``runtime.hops``) of one or
more graph runs, stacked along the CAV feature's path and along the ego's own.

    python -m v2vlc_core.viz.hops RUN.json[=LABEL] ... --out hops.png
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..runtime.hops import CAV_SEGMENTS, EGO_SEGMENTS
from . import pyplot


def plot_hops(runs: list[tuple[str, dict]], out_png) -> Path:
    """``runs``: (label, a run summary's ``hops_ms``). One bar pair per run: the CAV feature's
    path (top) and the ego's own (bottom), each segment its p50 in ms, in path order."""
    plt = pyplot()
    cmap = plt.get_cmap("tab20")
    colours = {name: cmap(i) for i, (name, _, _) in enumerate((*CAV_SEGMENTS, *EGO_SEGMENTS))}
    fig, ax = plt.subplots(figsize=(10, 0.9 * len(runs) + 1.6))
    ticks, labels, seen = [], [], set()
    for i, (label, hops) in enumerate(runs):
        for j, (side, segs, name) in enumerate((("cav", CAV_SEGMENTS, "CAV feature"), ("ego", EGO_SEGMENTS, "ego"))):
            y = i * 2.6 + j * 1.0
            left = 0.0
            for seg, _, _ in segs:
                v = (hops.get(side) or {}).get(seg, {}).get("p50")
                if v is None:
                    continue
                ax.barh(y, v, left=left, color=colours[seg], edgecolor="white", height=0.8,
                        label=seg if seg not in seen else None)
                seen.add(seg)
                if v >= 18:   # a label that fits its bar
                    ax.text(left + v / 2, y, f"{v:.0f}", ha="center", va="center", fontsize=7)
                left += v
            ticks.append(y)
            labels.append(f"{label}: {name}")
    ax.set_yticks(ticks, labels, fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel("ms after the replay published the scan (p50 of each segment)")
    ax.grid(axis="x", alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, frameon=False)
    fig.tight_layout()
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out_png


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m v2vlc_core.viz.hops", description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="v2vlc up --json files, each optionally =LABEL")
    ap.add_argument("--out", required=True, help="the PNG to write")
    args = ap.parse_args(argv)
    runs = []
    for item in args.runs:
        path, _, label = item.partition("=")
        hops = json.loads(Path(path).read_text()).get("hops_ms")
        if not hops:
            print(f"{path}: no hops_ms (a run before hop marks existed?)", file=sys.stderr)
            return 2
        runs.append((label or Path(path).stem, hops))
    print(f"wrote {plot_hops(runs, args.out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
