"""Cooperation controls (issue 11): the ego-only run, the paired scene/frame bootstrap of AP and of
the cooperation gain, the repair-quality statistics, and their `v2vlc eval` flags."""

import copy
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from v2vlc_core.checkpoint import load_model
from v2vlc_core.data.batch import make_batch
from v2vlc_core.eval.ap import EvalError, evaluate
from v2vlc_core.eval.bootstrap import (
    bootstrap_ap,
    bootstrap_ap_difference,
    fast_ap,
    precompute,
    resample_indices,
    scene_groups,
)
from v2vlc_core.eval.evaluate import ego_only_features, make_loader, run_inference, run_inference_jobs
from v2vlc_core.eval.repair_stats import repair_stats

REPO = Path(__file__).resolve().parents[1]
FIXTURE = REPO / "tests" / "fixtures" / "twin_small" / "test"
CKPT = REPO / "v2vlc_core" / "checkpoints" / "cpu_v2vam_lcrn__lossy.pt"
KEYS = ("ap_30", "ap_50", "ap_70")


def _synthetic_frames(n_frames=40, scene_sizes=(5, 15, 8, 12), seed=0):
    """Dump-format frames: GT cars, jittered detections of most of them plus false positives,
    scores rounded to 2 decimals so that ties occur; some frames have no GT or no detections."""
    rng = np.random.default_rng(seed)
    scenes = np.repeat(np.arange(len(scene_sizes)), scene_sizes)[:n_frames]
    frames = []
    for i, s in enumerate(scenes):
        m = int(rng.integers(0, 25)) if i % 9 else 0
        gt = np.zeros((m, 7))
        gt[:, 0], gt[:, 1] = rng.uniform(-50, 50, m), rng.uniform(-25, 25, m)
        gt[:, 3:6], gt[:, 6] = [4.5, 1.9, 1.6], rng.uniform(-3, 3, m)
        pb = gt[rng.random(m) < 0.8].copy()
        pb[:, :2] += rng.normal(0, 0.5, (len(pb), 2))
        fp = np.zeros((int(rng.integers(0, 6)), 7))
        fp[:, 0], fp[:, 1], fp[:, 3:6] = rng.uniform(-50, 50, len(fp)), rng.uniform(-25, 25, len(fp)), [4.5, 1.9, 1.6]
        pb = np.concatenate([pb, fp]) if i % 7 else np.zeros((0, 7))
        frames.append({"scenario": f"scene{s}", "timestamp": i, "pred_boxes": pb,
                       "pred_scores": np.round(rng.uniform(0.2, 1.0, len(pb)), 2), "gt_boxes": gt})
    return frames


def _paired(frames, seed):
    """Another run on the same frames (same scenario / timestamp, other detections)."""
    other = _synthetic_frames(len(frames), scene_sizes=(len(frames),), seed=seed)
    for a, b in zip(frames, other):
        b["scenario"], b["timestamp"], b["gt_boxes"] = a["scenario"], a["timestamp"], a["gt_boxes"]
    return other


# ---------------------------------------------------------------- bootstrap


@pytest.mark.parametrize("opencood_order", [False, True])
def test_fast_ap_is_exactly_evaluate(opencood_order):
    frames = _synthetic_frames()
    m = precompute(frames, opencood_order=opencood_order)
    ref = evaluate(frames, opencood_order=opencood_order)
    assert fast_ap(m).tolist() == [ref[k] for k in KEYS]  # exact, not approximately
    # and on resampled frame lists (duplicated frames, other order) too
    for idx in resample_indices(scene_groups(frames), bootstrap=5, bootstrap_seed=3):
        ref = evaluate([frames[i] for i in idx], opencood_order=opencood_order)
        assert fast_ap(m, idx).tolist() == [ref[k] for k in KEYS]
    assert 0.0 < ref["ap_30"] < 1.0  # not a degenerate case


def test_bootstrap_of_a_run_against_itself_is_exactly_zero():
    frames = _synthetic_frames()
    for other in (frames, copy.deepcopy(frames)):
        d = bootstrap_ap_difference(frames, other, bootstrap=200)
        for k in KEYS:
            assert (d[k]["value"], d[k]["lo"], d[k]["hi"]) == (0.0, 0.0, 0.0)
            assert d[k]["a"] == d[k]["b"] == evaluate(frames)[k]


def test_bootstrap_difference_is_paired_seeded_and_brackets_the_point():
    a = _synthetic_frames()
    b = _paired(a, seed=1)
    d1 = bootstrap_ap_difference(a, b, bootstrap=300, bootstrap_seed=7)
    assert d1 == bootstrap_ap_difference(a, b, bootstrap=300, bootstrap_seed=7)
    assert d1 != bootstrap_ap_difference(a, b, bootstrap=300, bootstrap_seed=8)
    ea, eb = evaluate(a), evaluate(b)
    for k in KEYS:
        assert d1[k]["value"] == ea[k] - eb[k]
        assert d1[k]["lo"] < d1[k]["value"] < d1[k]["hi"]
    one = bootstrap_ap(a, bootstrap=300, bootstrap_seed=7)
    assert (one["scenes"], one["frames"]) == (4, 40)
    for k in KEYS:
        assert one[k]["lo"] < one[k]["value"] == ea[k] < one[k]["hi"]
    b[3]["timestamp"] = "other"
    with pytest.raises(EvalError, match="frame 3 differs"):
        bootstrap_ap_difference(a, b)
    with pytest.raises(EvalError, match="same frames"):
        bootstrap_ap_difference(a, b[:-1])


def test_resampling_draws_scenes_then_frames_within_them():
    sizes = (5, 15, 8, 12)
    frames = _synthetic_frames(scene_sizes=sizes)
    groups = scene_groups(frames)
    assert [len(g) for g in groups] == list(sizes)
    scene_of = np.repeat(np.arange(len(sizes)), sizes)
    lengths = set()
    for idx in resample_indices(groups, bootstrap=50, bootstrap_seed=0):
        # a resample is len(scenes) blocks, each a drawn scene's size of frames of that scene
        pos, blocks = 0, 0
        while pos < len(idx):
            s = scene_of[idx[pos]]
            assert (scene_of[idx[pos:pos + sizes[s]]] == s).all()
            pos += sizes[s]
            blocks += 1
        assert pos == len(idx) and blocks == len(sizes)
        lengths.add(len(idx))
    assert len(lengths) > 1  # scenes are drawn with replacement: the resample's size varies


def test_fast_path_takes_seconds_for_80_frames_and_1000_resamples():
    frames = _synthetic_frames(80, scene_sizes=(20, 20, 20, 20))
    b = _paired(frames, seed=2)
    t0 = time.perf_counter()
    bootstrap_ap_difference(frames, b, bootstrap=1000)
    assert time.perf_counter() - t0 < 15.0  # ~0.5 s on the 2-core VM; the per-resample matching took minutes


# ---------------------------------------------------------------- ego only


@pytest.fixture(scope="module")
def shipped():
    model, cfg, _ = load_model(CKPT)
    return model, cfg


def test_ego_only_job_equals_a_batch_of_the_ego_agent_alone(shipped):
    model, cfg = shipped
    loader = make_loader(FIXTURE, cfg, train=False, batch_size=3)  # one batch: the ego rows are 0, 3, 6
    lossy, ego = run_inference_jobs(model, loader, [("lossy", None), ("lossy", 0.5, True)], seed=1, progress=False)
    items = [loader.dataset[i] for i in range(len(loader.dataset))]
    assert [len(it["points"]) for it in items] == [3, 3, 3]
    ego_batch = make_batch([it["points"][:1] for it in items], [it["gt_boxes"] for it in items], cfg, train=False)
    batch = next(iter(loader))
    with torch.no_grad():
        clean = model.encode_batch(batch)
        feats, rl = ego_only_features(clean, batch["record_len"])
        assert rl.tolist() == [1, 1, 1]
        alone = model(ego_batch)
        torch.testing.assert_close(feats, alone["clean"], rtol=1e-5, atol=1e-5)
        dets = model.decode(alone)
    assert sum(len(s) for _, s in dets) > 0
    for f, (boxes, scores), it in zip(ego, dets, items):
        np.testing.assert_allclose(f["pred_scores"], scores, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(f["pred_boxes"], boxes, rtol=1e-4, atol=1e-4)
        np.testing.assert_array_equal(f["gt_boxes"], it["gt_boxes"])  # the cooperative GT stays
        assert f["cav_ids"] == [f["ego_id"]]
    # the job with CAVs next to it is what its own run gives (one encode serves both)
    alone_lossy = run_inference(model, loader, channel="lossy", seed=1, progress=False)
    for a, b in zip(alone_lossy, lossy):
        np.testing.assert_array_equal(a["pred_scores"], b["pred_scores"])


# ---------------------------------------------------------------- repair stats


def _outputs(repair, n=3, seed=0):
    """forward_features-like dicts: 1 ego + 2 CAVs each, clean features half zeros (post-ReLU)."""
    g = torch.Generator().manual_seed(seed)
    outs = []
    for _ in range(n):
        clean = torch.relu(torch.randn(3, 4, 6, 8, generator=g))
        received = clean.clone()
        mask = torch.rand(received[1:].shape, generator=g) < 0.3
        received[1:][mask] = 5.0 * torch.rand(int(mask.sum()), generator=g)
        cav = torch.tensor([1, 2])
        out = {"clean": clean, "received": received, "cav_index": cav, "record_len": torch.tensor([3]),
               "p_used": torch.tensor([0.0, 0.3, 0.3])}
        if repair is not None:
            out["repaired"] = repair(clean[cav], received[cav])
        outs.append(out)
    return outs


def test_repair_stats_reference_cases():
    zeros = repair_stats(_outputs(lambda c, x: torch.zeros_like(c)))
    assert zeros["rel_l1_zero"] == 1.0 and zeros["rel_l1_repaired"] == 1.0 and zeros["repaired_over_zero"] == 1.0
    assert zeros["corr_repaired"] is None  # a constant has no correlation; said, not NaN
    assert zeros["cav_features"] == 6 and zeros["repaired_is"] == "lcrn"
    perfect = repair_stats(_outputs(lambda c, x: c.clone()))
    assert perfect["rel_l1_repaired"] == 0.0 and perfect["repaired_over_zero"] == 0.0
    assert perfect["corr_repaired"] == pytest.approx(1.0, abs=1e-12)
    assert perfect["corr_repaired_pooled"] == pytest.approx(1.0, abs=1e-12)
    # no LCRN: the repaired feature is the received one, and says so
    none = repair_stats(_outputs(None))
    assert none["repaired_is"] == "received"
    assert none["rel_l1_repaired"] == none["rel_l1_received"] == perfect["rel_l1_received"] > 0
    assert none["corr_repaired"] == none["corr_received"]


def test_repair_stats_match_their_definitions():
    outs = _outputs(lambda c, x: 0.5 * x + 0.1)
    s = repair_stats(iter(outs))  # a stream is enough
    c = [o["clean"][o["cav_index"]].double() for o in outs]
    r = [o["repaired"].double() for o in outs]
    cf = torch.cat([t.flatten(1) for t in c]).numpy()
    rf = torch.cat([t.flatten(1) for t in r]).numpy()
    assert s["rel_l1_repaired"] == pytest.approx(np.abs(rf - cf).sum() / np.abs(cf).sum(), rel=1e-12)
    per = [np.corrcoef(a, b)[0, 1] for a, b in zip(rf, cf)]
    assert s["corr_repaired"] == pytest.approx(np.mean(per), rel=1e-10)
    assert s["corr_repaired_pooled"] == pytest.approx(np.corrcoef(rf.ravel(), cf.ravel())[0, 1], rel=1e-10)
    assert s["p_used_mean"] == pytest.approx(0.3) and s["elements"] == cf.size


# ---------------------------------------------------------------- CLI


def _main(capsys, *args):
    from v2vlc_core.cli.main import main

    rc = main(["eval", str(CKPT), "--data", str(FIXTURE), *map(str, args)])
    out, err = capsys.readouterr()
    return rc, out, err


def test_cli_cooperation_and_ego_only(capsys, tmp_path):
    rc, out, err = _main(capsys, "--cooperation", "--channel", "lossy", "--p-sweep", "0,1", "--bootstrap", "200",
                         "--json", tmp_path / "coop.json")
    assert rc == 0, err
    res = json.loads((tmp_path / "coop.json").read_text())
    assert res == json.loads(out)
    assert {"method", "checkpoint", "frames", "scenes", "bootstrap", "bootstrap_seed", "confidence",
            "ego_only", "runs"} <= set(res)
    assert (res["frames"], res["scenes"], res["bootstrap"]) == (3, 1, 200)
    assert [r["p"] for r in res["runs"]] == [0.0, 1.0] and "cooperation_gain" not in res  # a sweep: per run
    ego = res["ego_only"]
    assert ego["ego_only"] is True and set(KEYS) <= set(ego["ap_interval"])
    for run in res["runs"]:
        for k in KEYS:
            g = run["cooperation_gain"][k]
            assert g["value"] == pytest.approx(run[k] - ego[k], abs=1e-12)
            assert (g["a"], g["b"]) == (run[k], ego[k]) and g["lo"] <= g["hi"]
            assert run["ap_interval"][k]["value"] == run[k]
    assert err.count("cooperation gain (lossy, p=") == 2 and "AP@0.5" in err
    # --ego-only alone gives the same ego-only AP
    rc, out, err = _main(capsys, "--ego-only")
    alone = json.loads(out)
    assert rc == 0 and alone["ego_only"] is True and alone["channel"] == "none"
    assert [alone[k] for k in KEYS] == [ego[k] for k in KEYS]
    # one run: the gain at the top level too
    rc, out, err = _main(capsys, "--cooperation", "--bootstrap", "50")
    res = json.loads(out)
    assert rc == 0 and res["cooperation_gain"] == res["runs"][0]["cooperation_gain"]
    assert res["runs"][0]["channel"] == "ideal"


def test_cli_cooperation_under_the_packet_channel(capsys):
    """--cooperation with the link's packet channel: the run with CAVs is exactly the plain packet
    eval of the same text and seed, the ego-only control is the channel-free one, and the record
    says the channel's keys and codec."""
    text = "packet:per=0.3,mtu=1200"
    rc, out, err = _main(capsys, "--cooperation", "--channel", text, "--codec", "fp16", "--bootstrap", "50")
    assert rc == 0, err
    res = json.loads(out)
    assert res["packet"]["per"] == 0.3 and res["packet"]["mtu"] == 1200 and res["codec"] == "fp16"
    (run,) = res["runs"]
    assert run["channel"] == "packet" and run["p"] is None
    rc, out, err = _main(capsys, "--channel", text, "--codec", "fp16")
    plain = json.loads(out)
    assert [run[k] for k in KEYS] == [plain[k] for k in KEYS]
    rc, out, _ = _main(capsys, "--ego-only")
    assert [res["ego_only"][k] for k in KEYS] == [json.loads(out)[k] for k in KEYS]


def test_cli_layout_changes_what_a_lost_fragment_takes(capsys):
    """--layout spread: the same channel and seed lose other elements than chw (the AP moves); at
    per 0 nothing is lost in any layout (the AP is chw's); the record says the layout."""
    rc, out, err = _main(capsys, "--channel", "packet:per=0.3,mtu=300")
    chw = json.loads(out)
    rc, out, err = _main(capsys, "--channel", "packet:per=0.3,mtu=300", "--layout", "spread")
    assert rc == 0, err
    spread = json.loads(out)
    assert spread["layout"] == "spread" and "layout" not in chw
    assert [spread[k] for k in KEYS] != [chw[k] for k in KEYS]
    outs = [json.loads(_main(capsys, "--channel", "packet:per=0.0", *extra)[1]) for extra in ((), ("--layout", "hwc"))]
    assert [outs[0][k] for k in KEYS] == [outs[1][k] for k in KEYS]


def test_cli_repair_stats(capsys, tmp_path):
    rc, out, err = _main(capsys, "--repair-stats", "--p-sweep", "0,0.3", "--json", tmp_path / "rep.json")
    assert rc == 0, err
    res = json.loads((tmp_path / "rep.json").read_text())
    assert (res["channel"], res["repaired_is"], res["frames"]) == ("lossy", "lcrn", 3)
    assert "zero_note" in res and "repaired_note" in res
    p0, p3 = res["per_p"]
    for s in (p0, p3):
        assert {"p", "cav_features", "rel_l1_repaired", "rel_l1_received", "rel_l1_zero", "repaired_over_zero",
                "corr_repaired", "corr_repaired_pooled", "corr_received", "corr_received_pooled"} <= set(s)
        assert s["rel_l1_zero"] == 1.0 and s["cav_features"] == 6
    # p = 0: nothing lost, the received feature is the clean one
    assert p0["rel_l1_received"] == 0.0 and p0["corr_received"] == pytest.approx(1.0, abs=1e-9)
    assert p3["rel_l1_received"] > 0.5 and p3["corr_received"] < 0.9
    assert "repair stats (lossy" in err and err.count("p=") == 2


@pytest.mark.parametrize("args, message", [
    (["--cooperation", "--p-sweep", "1.5"], "--p-sweep: 1.5 is outside [0, 1]"),
    (["--cooperation", "--p-sweep", "abc"], "--p-sweep: 'abc' is not a number"),
    (["--repair-stats", "--channel", "ideal"], "--repair-stats needs a lossy channel"),
    (["--p-sweep", "0.5"], "--p-sweep goes with --cooperation or --repair-stats"),
    (["--ego-only", "--channel", "lossy"], "--ego-only runs the model without CAVs"),
    (["--cooperation", "--channel", "packet:per=0.1", "--p-sweep", "0,1"], "the packet channel has no p"),
    (["--repair-stats", "--channel", "packet:per=0.1"], "--repair-stats sweeps the feature-noise p"),
    (["--layout", "zigzag", "--channel", "packet:per=0.1"], "--layout must be one of"),
    (["--layout", "spread"], "--layout goes with a plain --channel packet eval"),
])
def test_cli_bad_input_is_a_clear_error(args, message):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    res = subprocess.run([sys.executable, "-m", "v2vlc_core.cli.main", "eval", str(CKPT), "--data", str(FIXTURE),
                          *args], capture_output=True, text=True, env=env, cwd=REPO, timeout=120)
    assert res.returncode == 2 and message in res.stderr and "Traceback" not in res.stderr, res.stderr
