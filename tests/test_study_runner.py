"""The study runner on a tiny study: splits generated, runs trained in dependency order, one
record per run with intervals and matched frames, dependency checkpoints kept, and resumption:
a finished run is never redone, a trained one is only evaluated, a changed spec is refused."""

import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from v2vlc_core.checkpoint import read_checkpoint
from v2vlc_core.cli.main import main as cli
from v2vlc_core.errors import ConfigError
from v2vlc_core.eval.bootstrap import fast_ap
from v2vlc_core.study.records import MatchedRecord, checkpoint_copy_path, read_records, record_path
from v2vlc_core.study.runner import run_state, run_study
from v2vlc_core.study.spec import spec_from_dict

REPO = Path(__file__).resolve().parents[1]


def _raw(tmp_path, epochs=1):
    return {
        "name": "tiny", "data": {"root": str(tmp_path / "data"), "seed": 5,
                                 "splits": {"train": [1, 2], "validate": [1, 2], "test": [2, 2], "test_heldout": [1, 2]}},
        "out": str(tmp_path / "runs"), "records": str(tmp_path / "records"), "seeds": [0],
        "pretrain": {"config": "cpu_none", "epochs": epochs},
        "fusion": {"epochs": 1, "set": {"train.schedule": "cosine"}},
        "eval": {"bootstrap": 20, "sweep_p": [0.0, 1.0], "repair_p": [0.5]},
        "packet": {"rates": [0.5], "burst": 4},
        "runs": [{"config": "cpu_v2vam", "scheme": "ideal", "sweep": True},
                 {"config": "cpu_v2vam_elcrn", "scheme": "lossy", "init": "cpu_v2vam__ideal", "packet": True,
                  "repair": True}],
    }


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("study")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    spec = spec_from_dict(_raw(tmp))
    logs = []
    written = run_study(spec, log=logs.append)
    return tmp, spec, written, logs


def test_every_run_gets_a_record_with_intervals(finished):
    tmp, spec, written, logs = finished
    assert [r["run_id"] for r in written] == ["cpu_none__ideal__s0", "cpu_v2vam__ideal__s0", "cpu_v2vam_elcrn__lossy__s0"]
    assert any("v2vlc scenes generate" in line for line in logs)
    recs = read_records(spec.records)
    assert set(recs) == {r["run_id"] for r in written}
    v2vam = recs["cpu_v2vam__ideal__s0"]
    assert set(v2vam["evals"]) == {"test__ideal", "test__lossy__U", "test__ch_lossy__U", "test_heldout__ideal",
                                   "test_heldout__lossy__U", "test_heldout__ch_lossy__U", "test__ego_only",
                                   "test_heldout__ego_only", "test__lossy__0.0", "test__lossy__1.0"}
    assert "test__ego_only" not in recs["cpu_none__ideal__s0"]["evals"]  # no CAVs to remove
    packet_tags = {f"{s}__packet_{k}__0.5" for s in ("test", "test_heldout") for k in ("bernoulli", "bursty")}
    assert packet_tags <= set(recs["cpu_v2vam_elcrn__lossy__s0"]["evals"])
    assert not any("packet" in t for t in v2vam["evals"])   # only rows with `packet: true`
    repair = recs["cpu_v2vam_elcrn__lossy__s0"]["repair"]
    assert set(repair) == {"test", "test_heldout"} and "repair" not in v2vam
    for split, r in repair.items():
        (s,) = r["per_p"]
        assert s["p"] == 0.5 and s["cav_features"] > 0 and s["repaired_is"] == "lcrn" and -1 <= s["corr_repaired"] <= 1
        assert r["command"].endswith(f"/{split} --seed 0 --repair-stats --p-sweep 0.5")
    for cell in v2vam["evals"].values():
        lo, hi = cell["ci"]["ap_50"]
        assert lo <= cell["ap_50"] <= hi and cell["scenes"] == (2 if cell["split"] == "test" else 1)
        assert cell["command"].startswith("v2vlc eval ")
    # p = 0 replaces nothing: the ideal channel's AP
    assert v2vam["evals"]["test__lossy__0.0"]["ap_50"] == v2vam["evals"]["test__ideal"]["ap_50"]
    assert v2vam["train"]["command"].startswith("v2vlc train cpu_v2vam --scheme ideal")
    assert v2vam["init_from_run"] == "cpu_none__ideal__s0"


def test_matched_frames_reproduce_the_recorded_ap(finished):
    tmp, spec, _, _ = finished
    rec = read_records(spec.records)["cpu_v2vam__ideal__s0"]
    m = MatchedRecord(spec.records + "/matched/cpu_v2vam__ideal__s0.npz")
    assert set(m.tags()) == set(rec["evals"])
    for tag, cell in rec["evals"].items():
        ap = fast_ap(m.matched(tag))   # scores kept in steps of 1/65535
        assert ap[1] == pytest.approx(cell["ap_50"], abs=1e-4) and ap[2] == pytest.approx(cell["ap_70"], abs=1e-4)
    assert len(m.keys("test")) == 4 and [g.tolist() for g in m.groups("test")] == [[0, 1], [2, 3]]


def test_dependants_start_from_the_kept_checkpoints_with_the_encoder_frozen(finished):
    tmp, spec, _, _ = finished
    pre = checkpoint_copy_path(spec.records, "cpu_none__ideal__s0")
    v2vam = checkpoint_copy_path(spec.records, "cpu_v2vam__ideal__s0")
    assert pre.is_file() and v2vam.is_file()
    assert not checkpoint_copy_path(spec.records, "cpu_v2vam_elcrn__lossy__s0").exists()  # nothing starts from it
    ours = read_checkpoint(tmp / "runs/runs/cpu_v2vam_elcrn__lossy__s0/best.pt")
    assert ours["config"]["train"]["init_from"] == str(v2vam) and ours["config"]["train"]["freeze_encoder"]
    assert ours["config"]["train"]["schedule"] == "cosine"
    source = read_checkpoint(pre)["model"]
    assert all(torch.equal(ours["model"][k], v) for k, v in source.items() if k.startswith(("vfe.", "backbone.", "shrink.")))


def test_a_finished_run_that_becomes_a_dependency_later_gets_its_checkpoint_kept(finished, tmp_path):
    """A row added later that starts from a finished run with no kept copy: the copy is made from
    the run's folder; without that folder (another machine) a clear error says how to go on."""
    from v2vlc_core.study.runner import init_checkpoint, run_dir

    tmp, spec, _, _ = finished
    raw = _raw(tmp)
    raw["runs"].append({"config": "cpu_v2vam_elcrn", "scheme": "lossy", "tag": "later",
                        "init": "cpu_v2vam_elcrn__lossy"})
    later = spec_from_dict(raw)
    run, dep = later.run_by_key("cpu_v2vam_elcrn__lossy__later", 0), later.run_by_key("cpu_v2vam_elcrn__lossy", 0)
    kept = checkpoint_copy_path(later.records, dep.run_id)
    assert not kept.exists()
    try:
        assert init_checkpoint(later, run) == kept
        assert kept.read_bytes() == (run_dir(later, dep) / "best.pt").read_bytes()
    finally:
        kept.unlink(missing_ok=True)
    raw["out"] = str(tmp_path / "elsewhere")   # the run folders are not on this machine
    with pytest.raises(ConfigError, match="finished before anything started from it"):
        init_checkpoint(spec_from_dict(raw), run)


def test_resume_redoes_nothing_done_and_refuses_a_changed_spec(finished):
    tmp, spec, _, _ = finished
    logs = []
    assert run_study(spec, log=logs.append) == []
    assert sum("done" in line for line in logs) == 3
    # a trained run without its record is evaluated again, not retrained
    path = record_path(spec.records, "cpu_v2vam_elcrn__lossy__s0")
    before = json.loads(path.read_text())
    path.unlink()
    ckpt = tmp / "runs/runs/cpu_v2vam_elcrn__lossy__s0/best.pt"
    mtime = ckpt.stat().st_mtime_ns
    assert run_state(spec, spec.runs[-1]) == "trained"
    again = run_study(spec, only=["cpu_v2vam_elcrn__lossy"], log=lambda _: None)
    assert ckpt.stat().st_mtime_ns == mtime
    assert again[0]["evals"]["test__lossy__U"]["ap_50"] == before["evals"]["test__lossy__U"]["ap_50"]
    # a setting that only changes speed (the shared feature cache) keeps the records
    fast = _raw(tmp)
    fast["fusion"]["set"] = {**fast["fusion"]["set"], "train.feature_cache": str(tmp / "cache")}
    assert run_study(spec_from_dict(fast), log=lambda _: None) == []
    # the same records under other settings are not silently reused
    changed = spec_from_dict(_raw(tmp, epochs=2))
    with pytest.raises(ConfigError, match="other settings"):
        run_study(changed, log=lambda _: None)


def test_a_packet_evaluation_is_what_its_recorded_command_gives(finished, tmp_path):
    """The record's command of a packet evaluation (its loss model and rate in --channel's keys)
    run alone through the CLI gives the recorded AP: the study and `v2vlc eval` share one channel."""
    tmp, spec, _, _ = finished
    rec = read_records(spec.records)["cpu_v2vam_elcrn__lossy__s0"]
    for tag in ("test__packet_bernoulli__0.5", "test__packet_bursty__0.5"):
        cell = rec["evals"][tag]
        args = cell["command"].split()[1:]
        assert "--channel" in args and args[args.index("--channel") + 1].startswith("packet:")
        out = tmp_path / f"{tag}.json"
        assert cli(args + ["--json", str(out)]) == 0
        got = json.loads(out.read_text())
        assert got["ap_50"] == pytest.approx(cell["ap_50"], abs=1e-6) and got["ap_70"] == pytest.approx(cell["ap_70"], abs=1e-6)
    # the two loss models at the same mean rate are different channels
    assert rec["evals"]["test__packet_bernoulli__0.5"]["command"] != rec["evals"]["test__packet_bursty__0.5"]["command"]


def test_the_repair_quality_is_what_its_recorded_command_gives(finished, tmp_path):
    tmp, spec, _, _ = finished
    r = read_records(spec.records)["cpu_v2vam_elcrn__lossy__s0"]["repair"]["test"]
    out = tmp_path / "repair.json"
    assert cli(r["command"].split()[1:] + ["--json", str(out)]) == 0
    (got,) = json.loads(out.read_text())["per_p"]
    for stat in ("corr_repaired", "repaired_over_zero", "cav_features"):
        assert got[stat] == pytest.approx(r["per_p"][0][stat], rel=1e-6)


@pytest.mark.parametrize("patch, message", [
    ({"seeds": []}, "seeds"),
    ({"runs": [{"config": "cpu_nope"}]}, "cpu_nope"),
    ({"runs": [{"config": "cpu_v2vam", "scheme": "lossy", "init": "cpu_v2vam__ideal"}]}, "no run cpu_v2vam__ideal"),
    ({"runs": [{"config": "cpu_v2vam", "init": "none", "freeze_encoder": True}]}, "freeze_encoder"),
    ({"runs": [{"config": "cpu_v2vam"}, {"config": "cpu_v2vam"}]}, "listed twice"),
    ({"runs": [{"config": "cpu_v2vam", "epoch": 3}]}, "unknown key"),
    ({"eval": {"sweep_p": [1.5]}}, "sweep_p"),
    ({"packet": None}, "need the study's `packet` section"),
    ({"targets": [{"text": "t", "kind": "best", "a": "cpu_v2vam__ideal", "at_least": 0.5}]}, "kind"),
    ({"targets": [{"text": "t", "kind": "value", "a": "cpu_nope__ideal", "at_least": 0.5}]}, "no row"),
    ({"targets": [{"text": "t", "kind": "gain_floor", "a": "cpu_v2vam__ideal", "at_least": 0.0}]}, "cells"),
    ({"targets": [{"text": "t", "kind": "value", "a": "cpu_v2vam__ideal", "at_least": "high"}]}, "at_least"),
    ({"targets": [{"text": "t", "kind": "repair", "a": "cpu_v2vam__ideal", "stat": "corr_repaired", "p": 0.3}]},
     "one of at_least / at_most"),
    ({"targets": [{"text": "t", "kind": "repair", "a": "cpu_v2vam__ideal", "stat": "mse", "p": 0.3, "at_least": 0}]},
     "stat in"),
    ({"targets": [{"text": "t", "kind": "value", "a": "cpu_v2vam__ideal", "at_least": 0, "base": "cpu_none__ideal"}]},
     "only for the gain targets"),
    ({"targets": [{"text": "t", "kind": "gain", "a": "cpu_v2vam__ideal", "at_least": 0, "base": "cpu_nope__ideal"}]},
     "no row"),
    ({"eval": {"repair_p": [0.0]}}, "repair_p"),
    ({"packet": {"rates": [0.0]}}, "rates"),
    ({"packet": {"rates": [0.2], "burst": 0.5}}, "burst"),
    ({"fusion": {"init": "none"}}, "fusion.init"),
    ({"fusion": {"init": "cpu_nope__ideal"}}, "no run cpu_nope__ideal"),
    ({"fusion": {"init": "cpu_v2vam__ideal"}}, "starts from itself"),
])
def test_bad_specs_are_refused_on_load(tmp_path, patch, message):
    with pytest.raises(ConfigError, match=message):
        spec_from_dict({**_raw(tmp_path), **patch})


def test_study_cli_refuses_unknown_runs_before_any_work(capsys):
    assert cli(["study", "run", "--quick", "--only", "cpu_nope__ideal"]) == 2
    assert cli(["study", "run", "nope_study"]) == 2
    err = capsys.readouterr().err
    assert "unknown run(s) ['cpu_nope__ideal']" in err and "study nope_study not found" in err


def test_report_from_the_records(finished):
    from v2vlc_core.study.report import write_study_report
    tmp, spec, _, _ = finished
    claims = [{"text": "ours gains from the CAVs", "a": "cpu_v2vam_elcrn__lossy", "cell": "lossy__U", "b_cell": "ego_only"},
              {"text": "p = 0 is the ideal channel", "a": "cpu_v2vam__ideal", "cell": "lossy__0.0", "b_cell": "ideal",
               "splits": ["test"]},
              {"text": "a row nobody ran", "a": "cpu_v2vam__ideal", "b": "cpu_fcooper__ideal", "cell": "ideal"}]
    targets = [{"text": "T-value-met", "kind": "value", "a": "cpu_v2vam__ideal", "at_least": 0.0},
               {"text": "T-value-missed", "kind": "value", "a": "cpu_v2vam__ideal", "at_least": 1.01, "metric": "ap_70"},
               {"text": "T-floor-met", "kind": "gain_floor", "a": "cpu_v2vam__ideal", "cells": ["lossy__0.0", "lossy__1.0"],
                "at_least": -1.01, "splits": ["test"]},
               {"text": "T-gain-missed", "kind": "gain", "a": "cpu_v2vam_elcrn__lossy", "cell": "lossy__U", "at_least": 1.01},
               {"text": "T-ratio-self", "kind": "gain_ratio", "a": "cpu_v2vam__ideal", "cell": "ideal", "at_least": 1.0},
               {"text": "T-gain-base", "kind": "gain", "a": "cpu_v2vam__ideal", "cell": "ideal", "base": "cpu_none__ideal",
                "at_least": -2.0, "splits": ["test"]},
               {"text": "T-pending", "kind": "value", "a": "cpu_fcooper__ideal", "at_least": 0.1},
               {"text": "T-repair", "kind": "repair", "a": "cpu_v2vam_elcrn__lossy", "stat": "corr_repaired", "p": 0.5,
                "at_least": -1.0},
               {"text": "T-repair-missed", "kind": "repair", "a": "cpu_v2vam_elcrn__lossy", "stat": "repaired_over_zero",
                "p": 0.5, "at_most": -1.0}]
    raw = _raw(tmp)
    raw["runs"] = raw["runs"] + [{"config": "cpu_fcooper", "scheme": "ideal"}]
    spec = spec_from_dict({**raw, "claims": claims, "targets": targets})
    out = write_study_report(spec, tmp / "docs" / "RESULTS.md")
    text = out.read_text()
    for title in ("Table I", "Table II", "Table III", "Table IV", "## Cooperation controls", "## Claims",
                  "## Packet loss (the study's packet channel)", "### twin test, bursty fragment loss"):
        assert title in text
    assert (tmp / "docs" / "figures" / "packet_loss_tiny.png").stat().st_size > 10_000
    rec = read_records(spec.records)["cpu_v2vam__ideal__s0"]["evals"]["test__ideal"]
    assert f"| V2VAM | ideal | 1/1 | {rec['ap_50']:.3f} [{rec['ci']['ap_50'][0]:.2f}, {rec['ci']['ap_50'][1]:.2f}] (0.926) |" in text
    assert "- **not supported (tie)**: p = 0 is the ideal channel" in text  # identical cells: [0, 0]
    assert "- **pending**: a row nobody ran" in text
    assert "Not finished yet (1" in text and "`cpu_fcooper__ideal__s0`" in text
    assert (tmp / "docs" / "figures" / "ap_vs_loss_tiny.png").stat().st_size > 10_000
    rows = {line.split(" | ")[0][2:]: line for line in text.splitlines() if line.startswith("| T-")}
    assert rows["T-value-met"].count("**met**") == 2 and f"{rec['ap_50']:.3f}" in rows["T-value-met"]
    assert rows["T-value-missed"].count("**not met**") == 2
    assert "**met**: lowest bound" in rows["T-floor-met"] and rows["T-floor-met"].endswith("| – |")   # test only
    assert rows["T-gain-missed"].count("**not met**") == 2
    assert rows["T-ratio-self"].count("**met**: 100%") + rows["T-ratio-self"].count("not positive") == 2
    assert rows["T-pending"].count("**pending**") == 2
    none_ideal = read_records(spec.records)["cpu_none__ideal__s0"]["evals"]["test__ideal"]["ap_50"]
    assert f"{rec['ap_50'] - none_ideal:+.3f} [" in rows["T-gain-base"]   # against No Fusion, not ego-only
    assert rows["T-repair"].count("**met**") == 2 and rows["T-repair-missed"].count("**not met**") == 2
    assert "## Repair quality" in text
    # the cooperation table also compares each row with itself fed noise (p = 1) and with No Fusion
    evals = read_records(spec.records)["cpu_v2vam__ideal__s0"]["evals"]
    none_lossy = read_records(spec.records)["cpu_none__ideal__s0"]["evals"]["test__lossy__U"]["ap_50"]
    (row,) = [line for line in text.splitlines() if line.startswith("| V2VAM (Scheme I) |")]
    cells = row.strip("|").split(" | ")
    assert len(cells) == 9
    assert cells[7].startswith(f"{evals['test__lossy__U']['ap_50'] - evals['test__lossy__1.0']['ap_50']:+.3f}")
    assert cells[8].startswith(f"{evals['test__lossy__U']['ap_50'] - none_lossy:+.3f}")
    (ours,) = [line for line in text.splitlines() if line.startswith("| V2VAM+ELCRN (ours, trained statistics) (Scheme II) |")]
    assert ours.strip("|").split(" | ")[7] == "–"   # not evaluated at fixed p


def test_the_report_cli_writes_the_studys_own_page_by_default(finished, tmp_path, monkeypatch):
    """docs/RESULTS.md is the index of the study pages: `study report` without --out must not overwrite it."""
    import yaml

    tmp = finished[0]
    spec_file = tmp_path / "tiny.yaml"
    spec_file.write_text(yaml.safe_dump(_raw(tmp)))
    monkeypatch.chdir(tmp_path)
    assert cli(["study", "report", str(spec_file)]) == 0
    assert (tmp_path / "docs" / "RESULTS_tiny.md").read_text().startswith("# Results on the digital twin: study tiny")
    assert not (tmp_path / "docs" / "RESULTS.md").exists()


@pytest.mark.parametrize("diffs, expect, verdict", [
    ([{"lo": 0.01, "hi": 0.05}, {"lo": 0.02, "hi": 0.03}], "greater", "supported"),
    ([{"lo": 0.01, "hi": 0.05}, {"lo": -0.01, "hi": 0.03}], "greater", "not supported (tie)"),
    ([{"lo": 0.01, "hi": 0.05}, {"lo": -0.05, "hi": -0.01}], "greater", "contradicted"),
    ([{"lo": -0.05, "hi": -0.01}], "less", "supported"),
    ([{"lo": 0.01, "hi": 0.05}], "less", "contradicted"),
    ([None, {"lo": 0.01, "hi": 0.05}], "greater", "pending"),
    # the seeds must agree with what the intervals over frames say
    ([{"lo": 0.01, "hi": 0.05, "per_seed": {0: 0.04, 1: 0.02}}], "greater", "supported"),
    ([{"lo": 0.01, "hi": 0.05, "per_seed": {0: 0.06, 1: -0.01}}], "greater", "not supported (seeds disagree)"),
    ([{"lo": -0.05, "hi": -0.01, "per_seed": {0: -0.03, 1: 0.01}}], "less", "not supported (seeds disagree)"),
    ([{"lo": -0.05, "hi": -0.01, "per_seed": {0: -0.03, 1: -0.01}}], "greater", "contradicted"),
    ([{"lo": -0.05, "hi": -0.01, "per_seed": {0: -0.05, 1: 0.01}}], "greater", "not supported (seeds disagree)"),
    ([{"lo": 0.01, "hi": 0.05, "per_seed": {0: 0.03}}], "greater", "supported"),   # one common seed: no check
    ([{"lo": -0.01, "hi": 0.05, "per_seed": {0: 0.03, 1: 0.02}}], "greater", "not supported (tie)"),
])
def test_claim_verdicts(diffs, expect, verdict):
    from v2vlc_core.study.report import claim_verdict
    assert claim_verdict(diffs, expect) == verdict


def test_per_seed_differences_pair_the_seeds_both_rows_have():
    from v2vlc_core.study.report import per_seed_differences

    def run(seed, **evals):
        return {"seed": seed, "evals": {tag: {"ap_70": ap} for tag, ap in evals.items()}}

    a = [run(0, test__ideal=0.60), run(1, test__ideal=0.50), run(2, test__ideal=0.40)]
    b = [run(0, test__ideal=0.55), run(1, test__ideal=0.52), run(3, test__ideal=0.10)]
    assert per_seed_differences(a, "test__ideal", b, "test__ideal", "ap_70") == pytest.approx({0: 0.05, 1: -0.02})
    # a gain over the same row's other cell pairs each run with itself; a run lacking the cell is left out
    gain = [run(0, test__ideal=0.6, test__ego_only=0.4), run(1, test__ideal=0.5)]
    assert per_seed_differences(gain, "test__ideal", gain, "test__ego_only", "ap_70") == pytest.approx({0: 0.2})


def test_a_difference_of_two_rows_is_paired_on_their_shared_seeds(finished, tmp_path):
    """A row's extra seed does not enter its difference from a row without that seed (nor a ratio
    of their gains); two rows without a shared seed have no difference yet."""
    import shutil

    from v2vlc_core.study.records import matched_path
    from v2vlc_core.study.report import StudyResults

    tmp, spec, _, _ = finished
    raw = {**_raw(tmp), "records": str(tmp_path / "records"), "out": str(tmp_path / "runs")}
    shutil.copytree(spec.records, raw["records"])
    copy = spec_from_dict(raw)
    # seed 1 of V2VAM: seed 0's matched frames, its recorded AP 0.2 higher
    rec = json.loads(record_path(copy.records, "cpu_v2vam__ideal__s0").read_text())
    rec.update(run_id="cpu_v2vam__ideal__s1", seed=1)
    for e in rec["evals"].values():
        e["ap_50"] += 0.2
    record_path(copy.records, "cpu_v2vam__ideal__s1").write_text(json.dumps(rec))
    shutil.copyfile(matched_path(copy.records, "cpu_v2vam__ideal__s0"), matched_path(copy.records, "cpu_v2vam__ideal__s1"))
    res = StudyResults(copy)
    assert res.seeds("cpu_v2vam__ideal", "ideal", "test") == {0, 1}
    paired = res.difference("cpu_v2vam__ideal", "ideal", "cpu_v2vam_elcrn__lossy", "ideal", "test", "ap_50")
    seed0 = res.difference("cpu_v2vam__ideal", "ideal", "cpu_v2vam_elcrn__lossy", "ideal", "test", "ap_50", {0})
    assert paired["value"] == pytest.approx(seed0["value"]) and paired["n_a"] == paired["n_b"] == 1
    assert list(paired["per_seed"]) == [0]
    # the same row's two cells pair both seeds
    assert res.difference("cpu_v2vam__ideal", "ideal", "cpu_v2vam__ideal", "ego_only", "test", "ap_50")["n_a"] == 2
    # a row whose only seed is one the other lacks: no difference
    record_path(copy.records, "cpu_v2vam__ideal__s0").unlink()
    res = StudyResults(copy)
    assert res.difference("cpu_v2vam__ideal", "ideal", "cpu_v2vam_elcrn__lossy", "ideal", "test", "ap_50") is None


def test_a_record_times_every_epoch_with_its_validation(finished):
    tmp, spec, written, logs = finished
    for rec in read_records(spec.records).values():
        epochs = rec["train"]["epochs"]
        assert epochs and all(e["wall_seconds"] >= e["seconds"] >= 0 for e in epochs)
        # the training time is the sum of the epochs' (a resumed run counts every invocation's)
        assert rec["train"]["seconds"] == pytest.approx(sum(e["wall_seconds"] for e in epochs), abs=0.1 * len(epochs))


def test_a_study_adopts_the_same_finished_run_of_a_study_it_reuses(finished, tmp_path):
    import yaml

    from v2vlc_core.study.runner import adopt_run
    from v2vlc_core.study.timing import study_time

    tmp, spec, _, _ = finished
    source = tmp_path / "tiny.yaml"
    source.write_text(yaml.safe_dump(_raw(tmp)))

    def reusing(**pretrain):
        raw = {**_raw(tmp), "name": "reuser", "out": str(tmp_path / "runs"), "records": str(tmp_path / "records"),
               "reuse": [str(source)], "runs": [{"config": "cpu_v2vam", "scheme": "ideal"}]}
        raw["pretrain"] = {**raw["pretrain"], **pretrain}
        return spec_from_dict(raw)

    other = reusing(epochs=2)   # not the same pretraining: nothing to adopt
    assert not adopt_run(other, other.runs[0], log=lambda _: None)
    assert not record_path(other.records, "cpu_none__ideal__s0").exists()

    mine = reusing()
    logs = []
    assert adopt_run(mine, mine.runs[0], log=logs.append) and "adopted from study tiny" in logs[0]
    theirs = read_records(spec.records)["cpu_none__ideal__s0"]
    adopted = read_records(mine.records)["cpu_none__ideal__s0"]
    assert adopted["adopted_from"] == "tiny" and adopted["study"] == "reuser"
    assert adopted["evals"] == theirs["evals"] and adopted["spec"] == theirs["spec"]
    # its dependants start from the same weights; its matched frames pair it with this study's runs
    assert checkpoint_copy_path(mine.records, "cpu_none__ideal__s0").read_bytes() == \
        checkpoint_copy_path(spec.records, "cpu_none__ideal__s0").read_bytes()
    assert MatchedRecord(tmp_path / "records/matched/cpu_none__ideal__s0.npz").groups("test")
    assert run_state(mine, mine.runs[0]) == "done"
    # its training and evaluation are not this study's time
    t = study_time(mine, read_records(mine.records))
    assert t.adopted == 1 and t.train_wall_s == 0.0 and t.eval_s == 0.0


def test_a_run_of_the_same_identity_but_another_lineage_is_not_adopted(finished, tmp_path):
    """A record names its init by row: ours starts from ``cpu_v2vam__ideal`` in both studies, but
    where that row starts from another run (study v3: F-Cooper, not the pretraining) it is not the
    same run and is trained again; with the same chain it is adopted."""
    import yaml

    from v2vlc_core.study.runner import adopt_run, same_lineage, spec_of_run

    tmp, spec, _, _ = finished
    source = tmp_path / "tiny.yaml"
    source.write_text(yaml.safe_dump(_raw(tmp)))

    def reusing(name, **fusion):
        raw = {**_raw(tmp), "name": name, "out": str(tmp_path / name), "records": str(tmp_path / name / "records"),
               "reuse": [str(source)]}
        raw["fusion"] = {**raw["fusion"], **fusion}
        if fusion:
            raw["runs"] = [{"config": "cpu_fcooper", "scheme": "ideal", "init": "pretrain", "freeze_encoder": False},
                           *raw["runs"]]
        return spec_from_dict(raw)

    ours = "cpu_v2vam_elcrn__lossy"
    other = reusing("elsewhere", init="cpu_fcooper__ideal")
    run = other.run_by_key(ours, 0)
    assert spec_of_run(other, run) == read_records(spec.records)[f"{ours}__s0"]["spec"]   # the same identity
    assert not same_lineage(other, run, spec) and not adopt_run(other, run, log=lambda _: None)
    assert not record_path(other.records, f"{ours}__s0").exists()
    same = reusing("same")
    assert same_lineage(same, same.run_by_key(ours, 0), spec)
    assert adopt_run(same, same.run_by_key(ours, 0), log=lambda _: None)


def test_a_study_cannot_reuse_itself_or_a_missing_study(tmp_path):
    with pytest.raises(ConfigError, match="itself"):
        spec_from_dict({**_raw(tmp_path), "reuse": ["tiny"]})
    with pytest.raises(ConfigError, match="not found"):
        spec_from_dict({**_raw(tmp_path), "reuse": ["no_such_study"]})


def test_a_repeat_row_is_also_evaluated_under_the_reference_codes_draw(tmp_path):
    """``repeat: true`` adds the ``lossy_repeat`` evaluation on both test splits and enters the
    run's identity; the records of rows without it keep theirs."""
    from v2vlc_core.study.runner import eval_args, spec_of_run
    from v2vlc_core.study.spec import eval_jobs, job_tag

    raw = _raw(tmp_path)
    raw["runs"].append({"config": "cpu_fcooper", "scheme": "lossy", "tag": "repeat", "repeat": True,
                        "set": {"channel.train_mode": "lossy_repeat"}})
    spec = spec_from_dict(raw)
    plain, repeat = spec.run_by_key("cpu_v2vam__ideal", 0), spec.run_by_key("cpu_fcooper__lossy__repeat", 0)
    tags = {job_tag(*job) for job in eval_jobs(spec, repeat)}
    assert {"test__lossy_repeat__U", "test_heldout__lossy_repeat__U", "test__lossy__U"} <= tags
    assert not any("repeat" in job_tag(*job) for job in eval_jobs(spec, plain))
    assert spec_of_run(spec, repeat)["repeat"] is True and "repeat" not in spec_of_run(spec, plain)
    assert eval_args(spec, tmp_path / "best.pt", "test", "lossy_repeat", None, False)[-2:] == [
        "--channel", "lossy_repeat"]


def test_fusion_runs_start_from_the_studys_fusion_init_unless_their_row_says_otherwise(tmp_path):
    """``fusion.init`` names the run every fusion run starts from by default (study v3: Scheme I
    F-Cooper); a row's own ``init`` wins; the pretraining keeps its own."""
    raw = _raw(tmp_path)
    raw["fusion"]["init"] = "cpu_fcooper__ideal"
    raw["runs"] = [{"config": "cpu_fcooper", "scheme": "ideal", "init": "pretrain", "freeze_encoder": False},
                   {"config": "cpu_v2vam", "scheme": "ideal"},
                   {"config": "cpu_v2vam_elcrn", "scheme": "lossy", "init": "cpu_v2vam__ideal"}]
    spec = spec_from_dict(raw)
    dep = {r.key: spec.dependency(r).key if spec.dependency(r) else None for r in spec.runs}
    assert dep == {"cpu_none__ideal": None, "cpu_fcooper__ideal": "cpu_none__ideal",
                   "cpu_v2vam__ideal": "cpu_fcooper__ideal", "cpu_v2vam_elcrn__lossy": "cpu_v2vam__ideal"}
    frozen = {r.key: r.freeze_encoder for r in spec.runs}
    assert frozen == {"cpu_none__ideal": False, "cpu_fcooper__ideal": False, "cpu_v2vam__ideal": True,
                      "cpu_v2vam_elcrn__lossy": True}


def test_the_shipped_specs_load_and_quick_reuses_v2s_very_pretraining():
    from v2vlc_core.study.runner import spec_of_run
    from v2vlc_core.study.spec import SPEC_DIR, load_spec

    specs = {p.stem: load_spec(p.stem) for p in SPEC_DIR.glob("*.yaml")}
    assert {"v2", "v3", "quick"} <= set(specs)
    quick, v2, v3 = specs["quick"], specs["v2"], specs["v3"]
    assert quick.reuse == ("v2",) and v3.reuse == ("v2",)
    # the same identity, or `study run --quick` would train an 82-minute pretraining of its own
    assert spec_of_run(quick, quick.pretrain_run(0)) == spec_of_run(v2, v2.pretrain_run(0))
    # v3 adopts v2's pretraining and its Scheme I V2VAM trained with its encoder
    for key in ("cpu_none__ideal", "cpu_v2vam__ideal__unfrozen"):
        assert spec_of_run(v3, v3.run_by_key(key, 0)) == spec_of_run(v2, v2.run_by_key(key, 0)), key


def test_the_report_caches_each_runs_resampled_ap_and_recomputes_a_damaged_entry(finished, tmp_path, monkeypatch):
    from v2vlc_core.study import report
    from v2vlc_core.study.report import write_study_report
    tmp, _, _, _ = finished
    spec = spec_from_dict({**_raw(tmp), "out": str(tmp_path / "runs")})   # a cache of this test's own
    first = write_study_report(spec, tmp_path / "a" / "RESULTS.md").read_text()
    cached = sorted((tmp_path / "runs" / "report_cache").glob("*.npy"))
    assert cached and any(p.name.startswith("cpu_v2vam__ideal__s0__test__ideal__") for p in cached)
    cached[0].write_bytes(b"not an array")   # damaged: recomputed, not trusted
    stale = cached[0].with_name(cached[0].name[:-len("0" * 20 + ".npy")] + "f" * 20 + ".npy")
    stale.write_bytes(cached[1].read_bytes())   # the same evaluation under an old digest: pruned
    calls = []
    real = report.fast_ap
    monkeypatch.setattr(report, "fast_ap", lambda *a: calls.append(1) or real(*a))
    second = write_study_report(spec, tmp_path / "b" / "RESULTS.md").read_text()
    assert second == first
    assert len(calls) == spec.bootstrap   # only the damaged entry's resamples were recomputed
    assert np.load(cached[0]).shape == (spec.bootstrap, 3)
    assert not stale.exists() and sorted((tmp_path / "runs" / "report_cache").glob("*.npy")) == cached


def test_a_run_that_did_not_train_is_marked_in_its_tables_and_claims(finished, tmp_path):
    """A run whose best validation AP@0.5 stays below half of its seed's pretraining's is listed
    as one that did not train, marked in the tables and in every claim it enters; the others not."""
    import shutil

    from v2vlc_core.study.report import weights_after_channel, write_study_report
    tmp, _, _, _ = finished
    records = tmp_path / "records"
    shutil.copytree(tmp / "records", records)
    for run_id, best in (("cpu_none__ideal__s0", 0.6), ("cpu_v2vam__ideal__s0", 0.1),
                         ("cpu_v2vam_elcrn__lossy__s0", 0.31)):
        path = record_path(records, run_id)
        rec = json.loads(path.read_text())
        rec["train"]["best_val_ap_50"] = best
        path.write_text(json.dumps(rec))
    claims = [{"text": "ours beats Scheme I V2VAM", "a": "cpu_v2vam_elcrn__lossy", "b": "cpu_v2vam__ideal",
               "cell": "ideal"},
              {"text": "ours gains from the CAVs", "a": "cpu_v2vam_elcrn__lossy", "cell": "lossy__U", "b_cell": "ego_only"}]
    spec = spec_from_dict({**_raw(tmp), "records": str(records), "out": str(tmp_path / "runs"), "claims": claims})
    text = write_study_report(spec, tmp_path / "docs" / "RESULTS.md").read_text()
    section = text.split("## Runs that did not train")[1].split("\n## ")[0]
    assert "| `cpu_v2vam__ideal__s0` | 0.100 | 0.600 |" in section
    (row,) = [line for line in section.splitlines() if "`cpu_v2vam__ideal__s0`" in line]
    rec = json.loads(record_path(records, "cpu_v2vam__ideal__s0").read_text())
    weights = weights_after_channel(rec["config"], rec["spec"]["overrides"])
    encoder = "frozen" if rec["spec"]["freeze_encoder"] else "trained"
    assert weights > 0 and row.endswith(f"| {encoder} | {weights:,} | – |")
    assert "cpu_v2vam_elcrn__lossy__s0" not in section and "cpu_none" not in section.split("|---|")[1]
    assert "| V2VAM (did not train) | ideal |" in text and "| V2VAM+ELCRN (ours, trained statistics) | ideal |" in text
    (beats,) = [line for line in text.splitlines() if "ours beats Scheme I V2VAM" in line]
    assert "compares with a run that did not train (`cpu_v2vam__ideal`)" in beats
    (gains,) = [line for line in text.splitlines() if "ours gains from the CAVs" in line]
    assert "did not train" not in gains


def test_a_finished_run_is_shipped_with_its_study_command_and_recorded_ap(finished, tmp_path):
    """bench/ship_checkpoints.py --from-study adopts a study's run instead of training one: the same
    weights, the study's training command and record, AP on the shipping splits; a run the study has
    not finished is a clear error."""
    import importlib.util

    import yaml

    from v2vlc_core.study.runner import run_dir

    tmp, spec, _, _ = finished
    module = importlib.util.spec_from_file_location("ship_checkpoints", REPO / "bench" / "ship_checkpoints.py")
    ship = importlib.util.module_from_spec(module)
    module.loader.exec_module(ship)
    spec_file = tmp_path / "tiny.yaml"
    spec_file.write_text(yaml.safe_dump(_raw(tmp)))
    out = tmp_path / "shipped"
    assert ship.main(["--data", str(tmp / "data"), "--from-study", str(spec_file), "--ship-dir", str(out),
                      "--only", "cpu_v2vam_elcrn__lossy"]) == 0
    entry = json.loads((out / "recorded_ap.json").read_text())["cpu_v2vam_elcrn__lossy"]
    record = read_records(spec.records)["cpu_v2vam_elcrn__lossy__s0"]
    assert entry["train_command"] == record["train"]["command"]
    assert entry["study_record"] == str(record_path(spec.records, "cpu_v2vam_elcrn__lossy__s0"))
    assert {"test_ideal", "test_lossy", "heldout_ideal", "fixture_lossy"} <= set(entry)
    shipped, source = read_checkpoint(out / "cpu_v2vam_elcrn__lossy.pt"), read_checkpoint(
        run_dir(spec, spec.run_by_key("cpu_v2vam_elcrn__lossy", 0)) / "best.pt")
    assert all(torch.equal(shipped["model"][k], v) for k, v in source["model"].items())
    assert shipped["config"]["train"]["feature_cache"] == ""
    with pytest.raises(SystemExit, match="has no finished run cpu_v2vam_lcrn__lossy__s0"):
        ship.main(["--data", str(tmp / "data"), "--from-study", str(spec_file), "--ship-dir", str(out),
                   "--only", "cpu_v2vam_lcrn__lossy"])


def test_weights_after_the_channel_count_the_repair_and_fusion_modules():
    """What a frozen-encoder run can train between the channel and the head: nothing for F-Cooper's
    max and AttFuse's parameter-free attention, one 1x1 conv for AveFuse, more with an LCRN."""
    from v2vlc_core.config import load_config
    from v2vlc_core.study.report import weights_after_channel

    c = load_config("cpu_avefuse").backbone.shrink_channels
    assert weights_after_channel("cpu_fcooper", {}) == 0 == weights_after_channel("cpu_attfuse", {})
    assert weights_after_channel("cpu_avefuse", {"train.schedule": "cosine"}) == c * c + c
    assert weights_after_channel("cpu_v2vam_lcrn", {}) > weights_after_channel("cpu_v2vam", {}) > 0


def test_the_encoder_trained_sibling_of_a_frozen_run():
    """The run the untrained table points to: same config, scheme and seed, its encoder trained."""
    from types import SimpleNamespace

    from v2vlc_core.study.report import _encoder_trained_sibling

    def rec(run_id, seed, frozen, scheme="lossy", overrides=None):
        return {"run_id": run_id, "config": "cpu_fcooper", "scheme": scheme, "seed": seed,
                "spec": {"freeze_encoder": frozen, "overrides": overrides or {"train.schedule": "cosine"}}}

    frozen, trained = rec("f__s0", 0, True), rec("f__unfrozen__s0", 0, False)
    others = [rec("f__unfrozen__s1", 1, False), rec("f__ideal__s0", 0, False, scheme="ideal"),
              rec("f__repeat__s0", 0, False, overrides={"channel.train_mode": "lossy_repeat"})]
    res = SimpleNamespace(records={r["run_id"]: r for r in [frozen, *others, trained]})   # another channel: not it
    assert _encoder_trained_sibling(res, frozen) is trained
    assert _encoder_trained_sibling(res, trained) is None   # a run that trained its encoder has none
    assert _encoder_trained_sibling(SimpleNamespace(records={"f__s0": frozen, **{r["run_id"]: r for r in others}}),
                                    frozen) is None
