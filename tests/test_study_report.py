"""The results page is generated from the study's JSON: tables carry our numbers next to the
paper's, the curve PNG is written, and every run's command is listed."""

import json

import pytest

from v2vlc_core.cli.main import main as cli
from v2vlc_core.errors import ResultsFormatError
from v2vlc_core.study.report_v1 import write_report

# the runs of the v1 study (docs/study/results.json)
SCHEME_I = ["cpu_none", "cpu_fcooper", "cpu_v2vnet", "cpu_attfuse", "cpu_v2vam", "cpu_v2vam_lcrn"]
SCHEME_II = ["cpu_fcooper", "cpu_v2vnet", "cpu_attfuse", "cpu_v2vam_lcrn", "cpu_avefuse", "cpu_v2vam_wo_intra",
             "cpu_v2vam_wo_inter", "cpu_v2vam", "cpu_avefuse_lcrn"]
RUNS = [(c, "ideal") for c in SCHEME_I] + [(c, "lossy") for c in SCHEME_II]
CURVE_P = tuple(round(0.1 * i, 1) for i in range(11))


def run_id(config, scheme):
    return f"{config}__{scheme}"


def _results():
    evals = []
    for k, (config, scheme) in enumerate(RUNS):
        for split in ("test", "test_heldout"):
            for ch in ("ideal", "lossy", "ch_lossy"):
                evals.append({"run": run_id(config, scheme), "config": config, "scheme": scheme, "split": split,
                              "channel": ch, "p": None, "sweep": False, "ap_30": 0.5, "ap_50": 0.01 * k,
                              "ap_70": 0.001 * k, "frames": 3, "command": "v2vlc eval ..."})
        for p in CURVE_P:
            evals.append({"run": run_id(config, scheme), "config": config, "scheme": scheme, "split": "test",
                          "channel": "lossy", "p": p, "sweep": True, "ap_30": 0.5, "ap_50": 0.5 - 0.3 * p,
                          "ap_70": 0.2, "frames": 3, "command": "v2vlc eval ..."})
    runs = {run_id(c, s): {"config": c, "scheme": s, "command": f"v2vlc train {c} --scheme {s}",
                           "train_seconds": 60.0, "best_val_ap_50": 0.3, "feature_range": [0.0, 9.0],
                           "checkpoint": "x.pt"} for c, s in RUNS}
    return {"machine": {"cpus": 2, "platform": "test", "python": "3.11"}, "sizes": {"train": [1, 2]},
            "epochs": 1, "seed": 0, "wall_seconds_this_invocation": 120.0, "train_seconds_total": 900.0,
            "runs": runs, "evals": evals}


def test_report_tables_curves_and_commands(tmp_path):
    res = tmp_path / "results.json"
    res.write_text(json.dumps(_results()))
    out = write_report(res, tmp_path / "docs" / "RESULTS.md", discussion="Plain words.")
    text = out.read_text()
    for title in ("Table I", "Table II", "Table III", "Table IV", "## Discussion"):
        assert title in text
    # Scheme II V2VAM+LCRN is RUNS index of ("cpu_v2vam_lcrn", "lossy"); its cell pairs ours with the paper's
    k = RUNS.index(("cpu_v2vam_lcrn", "lossy"))
    assert f"| V2VAM+LCRN | lossy | {0.01 * k:.3f} (0.841) |" in text
    assert (tmp_path / "docs" / "figures" / "ap_vs_loss.png").stat().st_size > 10_000
    assert all(f"v2vlc train {c} --scheme {s}" in text for c, s in RUNS)


def test_report_longer_schedule_section(tmp_path):
    base = _results()
    longer = _results()
    rows = {"cpu_none", "cpu_v2vam", "cpu_v2vam_wo_intra"}
    longer["epochs"] = 14
    longer["evals"] = [dict(e, ap_50=0.9) for e in longer["evals"] if e["config"] in rows]
    longer["runs"] = {k: v for k, v in longer["runs"].items() if v["config"] in rows}
    (tmp_path / "base.json").write_text(json.dumps(base))
    (tmp_path / "long.json").write_text(json.dumps(longer))
    text = write_report(tmp_path / "base.json", tmp_path / "docs" / "RESULTS.md",
                        longer=tmp_path / "long.json").read_text()
    section = text.split("## Longer schedule: 14 epochs")[1]
    table4 = section.split("### Table IV at 14 epochs")[1]
    k = RUNS.index(("cpu_v2vam", "lossy"))
    # the 14-epoch number with the paper's, and the 1-epoch number of the same row at the end
    assert "| V2VAM | lossy | 0.900 (0.709) |" in table4 and table4.count("| V2VAM |") == 1
    assert f"| {0.01 * k:.3f} |" in table4.split("| V2VAM |")[1].splitlines()[0]
    assert "| AveFuse |" not in section and "| F-Cooper |" not in section  # rows not re-run are left out
    table2 = section.split("### Table II at 14 epochs")[1].split("### Table IV")[0]
    assert "| No Fusion | ideal | 0.900 (0.679) |" in table2 and "| No Fusion | lossy |" in table2
    assert (tmp_path / "docs" / "figures" / "ap_vs_loss_14ep.png").stat().st_size > 10_000


def test_report_rejects_bad_results_files(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text('{"evals": []}')
    with pytest.raises(ResultsFormatError, match="missing machine, sizes, epochs, runs"):
        write_report(bad, tmp_path / "R.md")
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(ResultsFormatError, match="not a readable JSON"):
        write_report(tmp_path / "junk.json", tmp_path / "R.md")
    good = tmp_path / "good.json"
    good.write_text(json.dumps(_results()))
    # through the CLI: a clear one-line error and exit code 2, for the main file and for --longer
    assert cli(["study", "report", str(tmp_path / "nope.json"), "--out", str(tmp_path / "R.md")]) == 2
    assert cli(["study", "report", str(good), "--out", str(tmp_path / "R.md"), "--longer", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "no such results file" in err and "not a study results file" in err
    assert not (tmp_path / "R.md").exists()  # nothing half-written


def _gain(v, half=0.02):
    return {"value": v, "lo": v - half, "hi": v + half, "a": 0.5 + v, "b": 0.5}


def _cooperation():
    sweep = [{"p": round(0.1 * i, 1), "ap_50": 0.6 - 0.01 * i, "ap_70": 0.3,
              "cooperation_gain": {"ap_50": _gain(0.1 - 0.01 * i), "ap_70": _gain(0.05)}} for i in range(11)]
    split = {"split": "data/twin2/test", "method": "cpu_v2vam_elcrn", "frames": 80, "scenes": 4,
             "ego_only": {"ap_30": 0.6, "ap_50": 0.47, "ap_70": 0.28},
             "lossy": {"ap_30": 0.7, "ap_50": 0.546, "ap_70": 0.319,
                       "cooperation_gain": {"ap_50": _gain(0.073), "ap_70": _gain(0.04)}},
             "sweep": sweep,
             "reference": {"ap_50": 0.646, "ap_70": 0.364, "cooperation_gain": {"ap_50": _gain(0.26), "ap_70": _gain(0.19)}},
             "control": {"ap_50": 0.481, "ap_70": 0.299, "difference": {"ap_50": _gain(0.065), "ap_70": _gain(0.02)}},
             "repair": [{"p": p, "rel_l1_repaired": 0.5, "rel_l1_received": 5.0, "repaired_over_zero": 0.5,
                         "corr_repaired": 0.74, "corr_received": None} for p in (0.1, 0.3, 0.7)],
             "targets": [{"target": "gain >= 0.10", "met": False, "numbers": "+0.073"},
                         {"target": "never below ego-only", "met": True, "numbers": "-0.001"}],
             "compare": [{"method": "cpu_v2vam_lcrn", "scheme": "lossy", "sweep": sweep,
                          "lossy": {"ap_50": 0.491, "ap_70": 0.299,
                                    "cooperation_gain": {"ap_50": _gain(0.012), "ap_70": _gain(0.005)}},
                          "checked_minus_this": {"ap_50": _gain(0.055), "ap_70": _gain(0.02)}}]}
    return {"checkpoint": "x.pt", "machine": "test", "splits": [split]}


def test_report_cooperation_section(tmp_path):
    res, coop = tmp_path / "results.json", tmp_path / "coop.json"
    res.write_text(json.dumps(_results()))
    coop.write_text(json.dumps(_cooperation()))
    text = write_report(res, tmp_path / "docs" / "RESULTS.md", cooperation=coop).read_text()
    assert "## Cooperation controls" in text
    assert "| cpu_v2vam_elcrn, Lossy p ~ U[0,1] | 0.546 | 0.319 | +0.073 [+0.053, +0.093] |" in text
    assert "checked model minus it: +0.065 [+0.045, +0.085]" in text
    assert "| cpu_v2vam_lcrn (lossy) | 0.491 | 0.299 | +0.012 [-0.008, +0.032] |" in text
    assert "- **not met**: gain >= 0.10 (+0.073)" in text and "- met: never below ego-only" in text
    assert "| 0.1 | 0.500 | 5.000 | 0.500 | 0.740 | – |" in text  # an undefined correlation prints as –
    assert (tmp_path / "docs" / "figures" / "cooperation_vs_loss.png").stat().st_size > 10_000
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"splits": [{"split": "x"}]}))
    out = tmp_path / "docs2" / "RESULTS.md"
    with pytest.raises(ResultsFormatError, match="not a `v2vlc bench cooperation` result"):
        write_report(res, out, cooperation=bad)
    assert not out.exists() and not (tmp_path / "docs2").exists()  # nothing written


def test_packet_section_tables_and_the_kept_share():
    from v2vlc_core.study.report import packet_lines

    def row(loss, ap, gain, lo, hi):
        return {"loss": loss, "ap_50": ap, "ap_70": ap / 2, "gain": {"ap_50": {"value": gain, "lo": lo, "hi": hi}}}

    curve = [row(0.0, 0.6, 0.2, 0.1, 0.3), row(0.2, 0.55, 0.15, 0.05, 0.25), row(0.6, 0.38, -0.02, -0.05, -0.01)]
    result = {"loss": [0.0, 0.2, 0.6], "burst": 8.0, "mtu": 1200,
              "splits": [{"split": "data/x/test", "models": [
                  {"checkpoint": "ckpt/a.pt", "ego_only": {"ap_50": 0.4, "ap_70": 0.2},
                   "curves": {"bernoulli": curve, "bursty": curve}}]}]}
    lines = packet_lines(result, "figures/packet_loss.png")
    assert lines[0] == "## Packet loss of the shipped checkpoints (`v2vlc bench packet`)" and "![AP versus fragment loss](figures/packet_loss.png)" in lines
    assert "### test, bernoulli loss" in lines and "### test, bursty loss" in lines
    assert "| 20% | 0.550 / 0.275<br>+0.150 [+0.050, +0.250] |" in lines
    assert "| ego only | 0.400 / 0.200 |" in lines
    (kept,) = [ln for ln in lines if ln.startswith("test: ")]
    assert "a keeps 75% of its ideal-channel gain" in kept and "below its own ego-only output at 60% (bernoulli), 60% (bursty)" in kept


def test_a_target_ratio_next_to_its_threshold_is_not_rounded_onto_its_other_side():
    from v2vlc_core.study.report import ratio_text

    assert ratio_text(0.897, 0.90) == "89.7%"   # not "90%" next to "not met"
    assert ratio_text(0.894, 0.90) == "89%" and ratio_text(0.65, 0.70) == "65%"
    assert ratio_text(0.91, 0.90) == "91%" and ratio_text(0.90, 0.90) == "90%"
    assert ratio_text(0.6996, 0.70) == "70.0%"
