"""The shipped checkpoints load and reproduce the AP recorded next to them (bench/ship_checkpoints.py)
on the shipped small digital-twin test scene, within 0.01."""

import json
from pathlib import Path

import pytest

from v2vlc_core.checkpoint import load_model
from v2vlc_core.eval.evaluate import evaluate_checkpoint

REPO = Path(__file__).resolve().parents[1]
RECORDED = json.loads((REPO / "v2vlc_core" / "checkpoints" / "recorded_ap.json").read_text())
FIXTURE = REPO / "tests" / "fixtures" / "twin_small" / "test"


def test_the_default_and_the_demo_baselines_are_shipped():
    assert {"cpu_v2vam_elcrn__lossy", "cpu_v2vam_elcrn_cleannorm__lossy", "cpu_v2vam_elcrn_frame_cleannorm__lossy",
            "cpu_v2vam_elcrn_frame_known_mixed__lossy", "cpu_v2vam_elcrn_ego__lossy",
            "cpu_v2vam_lcrn__lossy", "cpu_none__ideal", "cpu_v2vam__ideal", "cpu_rt_v2vam_lcrn__lossy"} <= set(RECORDED)


@pytest.mark.parametrize("name", sorted(RECORDED))
@pytest.mark.parametrize("channel", ["ideal", "lossy"])
def test_shipped_checkpoint_reproduces_recorded_ap(name, channel):
    entry = RECORDED[name]
    model, cfg, state = load_model(REPO / entry["checkpoint"])
    assert (cfg.name, state["scheme"]) == (entry["config"], entry["scheme"])
    result, frames = evaluate_checkpoint(REPO / entry["checkpoint"], FIXTURE, channel=channel, p=None, seed=0,
                                         progress=False)
    want = entry[f"fixture_{channel}"]
    assert result["frames"] == want["frames"] == len(frames)
    for key in ("ap_30", "ap_50", "ap_70"):
        assert abs(result[key] - want[key]) <= 0.01, (name, channel, key, result[key], want[key])


def test_one_pass_over_several_channels_equals_separate_evaluations():
    # the study encodes each frame once for all its channel jobs; each job must give exactly what
    # its own `v2vlc eval` run gives (same seeded corruption, same detections)
    import numpy as np

    from v2vlc_core.eval.evaluate import make_loader, run_inference, run_inference_jobs

    model, cfg, _ = load_model(REPO / RECORDED["cpu_v2vam_lcrn__lossy"]["checkpoint"])
    loader = make_loader(FIXTURE, cfg, train=False, batch_size=1)
    jobs = [("ideal", None), ("lossy", 0.5), ("ch_lossy", None), ("lossy", None)]
    together = run_inference_jobs(model, loader, jobs, seed=4, progress=False)
    for (channel, p), frames in zip(jobs, together):
        alone = run_inference(model, loader, channel=channel, p=p, seed=4, progress=False)
        assert len(alone) == len(frames) == 3
        for a, b in zip(alone, frames):
            np.testing.assert_array_equal(a["pred_boxes"], b["pred_boxes"])
            np.testing.assert_array_equal(a["pred_scores"], b["pred_scores"])
    # and the channels really differ (the test would be empty otherwise)
    assert not all(np.array_equal(a["pred_scores"], b["pred_scores"]) for a, b in zip(together[0], together[1]))


def test_shipping_an_unknown_name_is_refused_before_any_work(tmp_path):
    import importlib.util

    module = importlib.util.spec_from_file_location("ship_checkpoints", REPO / "bench" / "ship_checkpoints.py")
    ship = importlib.util.module_from_spec(module)
    module.loader.exec_module(ship)
    with pytest.raises(SystemExit, match="not a shipped checkpoint: cpu_v2vam_elcrn__lossy__frame_ideal"):
        ship.main(["--only", "cpu_v2vam_elcrn__lossy__frame_ideal", "--ship-dir", str(tmp_path)])
    assert not any(tmp_path.iterdir())
