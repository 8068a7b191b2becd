"""Picture of the cooperation controls: gain over the model's own ego-only output against p."""

from __future__ import annotations

from pathlib import Path

from . import method_colour, pyplot


def plot_cooperation(result: dict, path) -> None:
    """Cooperation gain (AP@0.5 and AP@0.7) against p from a ``v2vlc bench cooperation`` result:
    one panel per split and threshold, the checked checkpoint and every compared one, shaded 95 %
    intervals; 0 is each model's own ego-only output."""
    plt = pyplot()

    splits = result["splits"]
    fig, axes = plt.subplots(len(splits), 2, figsize=(10, 3.6 * len(splits)), squeeze=False)
    for row, split in enumerate(splits):
        method = split.get("method", Path(result["checkpoint"]).stem)
        curves = [(f"{method} (checked)", split["sweep"], method_colour(method))]
        curves += [(f"{c['method']} ({c['scheme']})", c["sweep"], method_colour(c["method"]))
                   for c in split.get("compare", [])]
        for col, key in enumerate(("ap_50", "ap_70")):
            ax = axes[row][col]
            for label, sweep, colour in curves:
                ps = [s["p"] for s in sweep]
                g = [s["cooperation_gain"][key] for s in sweep]
                ax.plot(ps, [x["value"] for x in g], "o-", ms=3, color=colour, label=label)
                ax.fill_between(ps, [x["lo"] for x in g], [x["hi"] for x in g], color=colour, alpha=0.18)
            ax.axhline(0.0, color="black", lw=0.8)
            ax.set_title(f"{Path(split['split']).name}: gain in {key.replace('ap_', 'AP@0.')} over own ego-only")
            ax.set_xlabel("Lossy p (fixed for every CAV)")
            ax.grid(alpha=0.3)
        axes[row][0].set_ylabel("AP with CAVs - AP ego-only")
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(3, len(labels)), frameon=False)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
