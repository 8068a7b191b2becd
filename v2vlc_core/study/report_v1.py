"""docs/RESULTS_v1.md from a study v1 results.json: the paper's four tables with our numbers next to
the paper's, and the AP-versus-loss curves as a PNG. Nothing here is typed by hand except the
paper's published numbers (study.paper.PAPER)."""

from __future__ import annotations

import json
from pathlib import Path

from ..errors import ResultsFormatError
from ..viz import method_colour, pyplot
from .paper import NAMES, PAPER


def _lookup(evals, config, scheme, split, channel):
    for e in evals:
        if (e["config"] == config and e["split"] == split and e["channel"] == channel and not e["sweep"]
                and (e["scheme"] == scheme or config == "cpu_none")):
            return e
    return None


def _fmt(v):
    return "–" if v is None else f"{v:.3f}"


def _row(evals, config, scheme, channel, paper):
    ours = []
    for split in ("test", "test_heldout"):
        e = _lookup(evals, config, scheme, split, channel)
        ours += [e["ap_50"] if e else None, e["ap_70"] if e else None]
    cells = [f"{_fmt(o)} ({_fmt(p)})" for o, p in zip(ours, paper or (None,) * 4)]
    return cells


def _table(evals, rows, scheme, channels, paper_table, title, base: dict | None = None):
    """A table of ours (paper) cells per split. With ``base`` (another study's results): only the
    rows ``evals`` has, and a last column with the base study's test AP@0.5 of the same cell."""
    extra = f" test AP@0.5 at {base['epochs']} epochs |" if base is not None else ""
    lines = [f"### {title}", "",
             "| Method | Channel | Twin test AP@0.5 | AP@0.7 | Held-out style AP@0.5 | AP@0.7 |" + extra,
             "|---|---|---|---|---|---|" + ("---|" if extra else "")]
    for config in rows:
        for ch in channels:
            if base is not None and _lookup(evals, config, scheme, "test", ch) is None:
                continue
            paper = None
            if paper_table is not None:
                p = PAPER[paper_table].get(config)
                paper = p.get(ch if ch != "ch_lossy" else "__") if isinstance(p, dict) else p
            line = f"| {NAMES[config]} | {ch} | " + " | ".join(_row(evals, config, scheme, ch, paper)) + " |"
            if base is not None:
                short = _lookup(base["evals"], config, scheme, "test", ch)
                line += f" {_fmt(short['ap_50'] if short else None)} |"
            lines.append(line)
    return lines + [""]


def plot_curves(results: dict, out_png: Path,
                title: str = "Digital-twin test split: AP versus feature loss probability") -> None:
    """AP@0.5 and AP@0.7 against a fixed Lossy p, with No Fusion as a line."""
    plt = pyplot()

    evals = [e for e in results["evals"] if e["sweep"]]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    series = {}
    for e in evals:
        key = (e["config"], e["scheme"])
        series.setdefault(key, []).append(e)
    for ax, metric in zip(axes, ("ap_50", "ap_70")):
        for (config, scheme), es in sorted(series.items()):
            es = sorted(es, key=lambda e: e["p"])
            label = f"{NAMES[config]} ({'Scheme I' if scheme == 'ideal' else 'Scheme II'})"
            if config == "cpu_none":
                ax.axhline(es[0][metric], color="black", ls="--", label="No Fusion")
                continue
            ax.plot([e["p"] for e in es], [e[metric] for e in es], marker="o", ms=3, label=label,
                    ls=":" if scheme == "ideal" else "-", color=method_colour(config))
        ax.set_xlabel("fixed loss probability p (Lossy)")
        ax.set_ylabel(metric.replace("ap_", "AP@0."))
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=7, frameon=False)
    fig.suptitle(title)
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110, bbox_inches="tight")
    plt.close(fig)


RESULT_KEYS = ("machine", "sizes", "epochs", "runs", "evals", "train_seconds_total", "wall_seconds_this_invocation")


def load_results(path: str | Path) -> dict:
    """A study's results.json, checked for the fields the report reads."""
    from ..eval.dump import read_json

    path = Path(path)
    results = read_json(path, "results file", "`v2vlc study run` writes <out>/results.json")
    missing = [k for k in RESULT_KEYS if not isinstance(results, dict) or k not in results]
    if missing:
        raise ResultsFormatError(f"{path}: not a study results file, missing {', '.join(missing)}")
    return results


TABLE_II_ROWS = ["cpu_none", "cpu_fcooper", "cpu_v2vnet", "cpu_attfuse", "cpu_v2vam_lcrn"]
ABLATION_ROWS = ["cpu_none", "cpu_avefuse", "cpu_v2vam_wo_intra", "cpu_v2vam_wo_inter", "cpu_v2vam", "cpu_avefuse_lcrn",
                 "cpu_v2vam_lcrn"]


def _longer_section(base: dict, longer_path: Path, out_md: Path) -> list[str]:
    """Tables II and IV for the rows of a second study with a longer schedule (``v2vlc study run
    --only ... --epochs N``) next to the same rows of the main study, its curves and its commands."""
    longer = load_results(longer_path)
    n, n0 = longer["epochs"], base["epochs"]
    png = out_md.parent / "figures" / f"ap_vs_loss_{n}ep.png"
    plot_curves(longer, png, title=f"Digital-twin test split, {n} epochs: AP versus feature loss probability")
    lines = [f"## Longer schedule: {n} epochs", "",
             f"Generated from `{longer_path}`. The same recipe, data and seed as above with `--epochs {n}` "
             f"(the learning-rate drop scales with it), for the runs listed below; the last column is the "
             f"same cell of the {n0}-epoch study above. Scheme II except No Fusion.", ""]
    lines += _table(longer["evals"], TABLE_II_ROWS, "lossy", ("ideal", "lossy"), "II",
                    f"Table II at {n} epochs - Scheme II (trained lossy)", base=base)
    lines += _table(longer["evals"], ABLATION_ROWS, "lossy", ("lossy",), "IV",
                    f"Table IV at {n} epochs - Ablation (Scheme II, tested Lossy)", base=base)
    lines += [f"![AP versus p at {n} epochs]({png.relative_to(out_md.parent)})", "", "Training runs:", ""]
    for r in longer["runs"].values():
        lines.append(f"- `{r['command']}` ({(r['train_seconds'] or 0) / 60:.1f} min, best val AP@0.5 "
                     f"{_fmt(r['best_val_ap_50'])})")
    return lines + [""]


def _interval(g: dict) -> str:
    return f"{g['value']:+.3f} [{g['lo']:+.3f}, {g['hi']:+.3f}]"


def load_cooperation(path: str | Path) -> dict:
    """A ``v2vlc bench cooperation --json`` result, checked for the keys the report reads."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
        for split in data["splits"]:
            for key in ("split", "frames", "ego_only", "lossy", "sweep", "reference", "repair", "targets"):
                split[key]  # noqa: B018 - presence check
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ResultsFormatError(f"{path}: not a `v2vlc bench cooperation` result ({exc})") from exc
    return data


def _cooperation_section(path: Path, out_md: Path) -> list[str]:
    """The cooperation controls: gain over the same model ego-only (with intervals) per split, under
    Lossy U[0,1] and per fixed p, against the capacity-matched control and Scheme I V2VAM, the
    repair quality, issue 11's targets met or not, and the gain-vs-p picture."""
    from ..viz.cooperation import plot_cooperation

    data = load_cooperation(path)
    png = out_md.parent / "figures" / "cooperation_vs_loss.png"
    plot_cooperation(data, png)
    lines = ["## Cooperation controls: does the model use the other vehicles?", "",
             f"From `v2vlc bench cooperation` (`{path}`; checkpoint `{data['checkpoint']}`, {data['machine']}). "
             "Cooperation gain = AP with CAVs minus AP of the SAME model fed only the ego's feature, on the "
             "same frames and ground truth; brackets: 95 % paired bootstrap interval over scenes, then frames. "
             "An interval that contains 0 is a tie.", ""]
    for split in data["splits"]:
        name = Path(split["split"]).name
        lo, e, ref = split["lossy"], split["ego_only"], split["reference"]
        lines += [f"### {name} ({split['frames']} frames)", "",
                  "| run | AP@0.5 | AP@0.7 | gain AP@0.5 | gain AP@0.7 |", "|---|---|---|---|---|",
                  f"| {split.get('method', 'checked model')}, Lossy p ~ U[0,1] | {lo['ap_50']:.3f} | {lo['ap_70']:.3f} | "
                  f"{_interval(lo['cooperation_gain']['ap_50'])} | {_interval(lo['cooperation_gain']['ap_70'])} |",
                  f"| the same model, ego only | {e['ap_50']:.3f} | {e['ap_70']:.3f} | 0 | 0 |"]
        if "control" in split:
            c = split["control"]
            d = c.get("difference")
            lines.append(f"| capacity-matched ego-only model (trained without CAVs), Lossy | {c['ap_50']:.3f} | "
                         f"{c['ap_70']:.3f} | " + (f"checked model minus it: {_interval(d['ap_50'])} | "
                                                  f"{_interval(d['ap_70'])} |" if d else "- | - |"))
        lines += [f"| Scheme I V2VAM, ideal channel | {ref['ap_50']:.3f} | {ref['ap_70']:.3f} | "
                  f"{_interval(ref['cooperation_gain']['ap_50'])} | {_interval(ref['cooperation_gain']['ap_70'])} |",
                  "", "Gain per fixed p (p = 0: nothing replaced, the ideal channel):", "",
                  "| p | " + " | ".join(f"{s['p']:g}" for s in split["sweep"]) + " |",
                  "|---|" + "---|" * len(split["sweep"])]
        for key in ("ap_50", "ap_70"):
            lines.append(f"| gain {key.replace('ap_', 'AP@0.')} | " + " | ".join(
                _interval(s["cooperation_gain"][key]).replace(" [", "<br>[") for s in split["sweep"]) + " |")
        for comp in split.get("compare", []):
            lines.append(f"| {comp['method']} ({comp['scheme']}) AP@0.5 | " + " | ".join(
                f"{s['cooperation_gain']['ap_50']['value']:+.3f}" for s in comp["sweep"]) + " |")
        if split.get("compare"):
            lines += ["", "Other models under Lossy p ~ U[0,1] (their own gain, and the checked model's paired "
                      "AP difference to each):", "",
                      "| model | AP@0.5 | AP@0.7 | its gain AP@0.5 | its gain AP@0.7 | checked minus it AP@0.5 | AP@0.7 |",
                      "|---|---|---|---|---|---|---|"]
            for comp in split["compare"]:
                lo_c, d = comp["lossy"], comp["checked_minus_this"]
                lines.append(f"| {comp['method']} ({comp['scheme']}) | {lo_c['ap_50']:.3f} | {lo_c['ap_70']:.3f} | "
                             f"{_interval(lo_c['cooperation_gain']['ap_50'])} | {_interval(lo_c['cooperation_gain']['ap_70'])} | "
                             f"{_interval(d['ap_50'])} | {_interval(d['ap_70'])} |")
        lines += ["", "Repair quality over every CAV feature (relative L1 to the clean feature; zeros = 1):", "",
                  "| p | rel L1 repaired | rel L1 received | repaired / zeros | corr repaired | corr received |",
                  "|---|---|---|---|---|---|"]
        for r in split["repair"]:
            lines.append(f"| {r['p']:g} | {r['rel_l1_repaired']:.3f} | {r['rel_l1_received']:.3f} | "
                         f"{r['repaired_over_zero']:.3f} | {_fmt(r['corr_repaired'])} | {_fmt(r['corr_received'])} |")
        lines += ["", "Targets (issue 11):", ""]
        lines += [f"- {'met' if t['met'] else '**not met**'}: {t['target']} ({t['numbers']})" for t in split["targets"]]
        lines.append("")
    lines += [f"![cooperation gain versus p]({png.relative_to(out_md.parent)})", ""]
    return lines


def write_report(results_path: str | Path, out_md: str | Path, discussion: str | None = None,
                 longer: str | Path | None = None, cooperation: str | Path | None = None) -> Path:
    """Write the results page (tables + curves) from results.json; returns its path.

    ``longer``: results.json of a longer-schedule study of some Scheme II rows (a section of its own).
    ``cooperation``: a ``v2vlc bench cooperation --json`` result (the cooperation-controls section).
    """
    results_path, out_md = Path(results_path), Path(out_md)
    results = load_results(results_path)
    if cooperation:
        load_cooperation(cooperation)  # checked before anything is written
    evals = results["evals"]
    png = out_md.parent / "figures" / "ap_vs_loss.png"
    plot_curves(results, png)
    m = results["machine"]
    lines = [
        "# Results on the digital twin (generated)", "",
        f"Generated by `v2vlc study report {results_path}` from the study's JSON; do not edit by hand. "
        "Each cell is **ours (paper)**: our CPU-scale model on the digital twin, and in brackets the "
        "paper's OPV2V number (CARLA towns / Culver City) for the same row. The twin's held-out town "
        "style plays the role of Culver City. AP uses rotated-BEV IoU, VOC all-point interpolation, a "
        "global sort by score. Lossy and Ch-Lossy draw p ~ U[0,1] per CAV per frame (seeded).", "",
        f"Machine: {m['cpus']} CPU cores, {m['platform']}, Python {m['python']}. Splits (scenes, frames per "
        f"scene): {results['sizes']}. Epochs per run: {results['epochs']}. Total training time "
        f"{results['train_seconds_total'] / 60:.1f} min; this invocation took "
        f"{results['wall_seconds_this_invocation'] / 60:.1f} min.", "",
    ]
    lines += _table(evals, ["cpu_none", "cpu_fcooper", "cpu_v2vnet", "cpu_attfuse", "cpu_v2vam"], "ideal",
                    ("ideal", "lossy"), "I", "Table I - Scheme I (trained ideal)")
    lines += _table(evals, TABLE_II_ROWS, "lossy",
                    ("ideal", "lossy"), "II", "Table II - Scheme II (trained lossy)")
    lines += _table(evals, ["cpu_fcooper", "cpu_v2vnet", "cpu_attfuse", "cpu_v2vam_lcrn"], "lossy",
                    ("lossy", "ch_lossy"), None, "Table III - Scheme II, Lossy vs Ch-Lossy (the paper gives no numbers here)")
    lines += ["### Table IV - Ablation (Scheme II, tested Lossy)", "",
              "| Method | Twin test AP@0.5 | AP@0.7 | Held-out style AP@0.5 | AP@0.7 |", "|---|---|---|---|---|"]
    for config in ABLATION_ROWS:
        lines.append(f"| {NAMES[config]} | " + " | ".join(_row(evals, config, "lossy", "lossy", PAPER["IV"][config])) + " |")
    lines += ["", "## AP versus loss probability", "", f"![AP versus p]({png.relative_to(out_md.parent)})", "",
              "Solid: Scheme II models; dotted: Scheme I; dashed: No Fusion. Fusion should never fall below "
              "the dashed line.", "", "## Commands", "", "Training runs:", ""]
    for r in results["runs"].values():
        lines.append(f"- `{r['command']}` ({(r['train_seconds'] or 0) / 60:.1f} min, best val AP@0.5 "
                     f"{_fmt(r['best_val_ap_50'])}, feature range {r['feature_range']})")
    lines += ["", "Every evaluation's own command is stored with it in results.json (`evals[].command`).", ""]
    if longer:
        lines += _longer_section(results, Path(longer), out_md)
    if cooperation:
        lines += _cooperation_section(Path(cooperation), out_md)
    if discussion:
        lines += ["## Discussion", "", discussion.strip(), ""]
    out_md.parent.mkdir(parents=True, exist_ok=True)
    out_md.write_text("\n".join(lines))
    return out_md
