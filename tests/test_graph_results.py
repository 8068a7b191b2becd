"""Result collection of a scenario run (v2vlc_core.graph.results), without ROS: percentiles, the
growing results file, the join with the replay's send times, ground truth from the bag alone
equal to the scene folder's, the summary lines."""

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from v2vlc_core.graph.results import (
    ResultsTail,
    gt_from_bag,
    gt_from_scene,
    join_frames,
    latency,
    percentiles,
    progress_line,
    summary_lines,
)

SCENE = Path(__file__).resolve().parent / "fixtures" / "twin_small" / "test" / "2021_08_16_10_21_13"


def test_percentiles():
    assert percentiles([]) == {"n": 0}
    p = percentiles([1, 2, 3, 4, 100])
    assert list(p) == ["p50", "p99", "mean", "n"]
    assert p["p50"] == 3.0 and p["mean"] == 22.0 and p["n"] == 5
    assert p["p99"] == pytest.approx(np.percentile([1, 2, 3, 4, 100], 99))
    assert percentiles(np.float32([2.0]), qs=(90,)) == {"p90": 2.0, "mean": 2.0, "n": 1}
    assert all(type(v) in (float, int) for v in p.values())   # plain JSON numbers


def test_results_tail_reads_only_complete_new_lines(tmp_path):
    path = tmp_path / "r.jsonl"
    tail = ResultsTail(path)
    assert tail.read() == []   # not written yet
    path.write_text('{"a": 1}\n{"a": 2')
    assert tail.read() == [{"a": 1}]
    with open(path, "a") as f:
        f.write('}\n\n{"a": 3}\n')
    assert tail.read() == [{"a": 1}, {"a": 2}, {"a": 3}]
    assert tail.read() == [{"a": 1}, {"a": 2}, {"a": 3}]
    # a long run's supervisor: only the new records of each call, none kept
    light = ResultsTail(path, keep=False)
    assert light.read_new() == [{"a": 1}, {"a": 2}, {"a": 3}] and light.count == 3
    with open(path, "a") as f:
        f.write('{"a": 4}\n')
    assert light.read_new() == [{"a": 4}] and light.read_new() == [] and light.count == 4
    assert light.read() == [] and tail.read()[-1] == {"a": 4}


def _record(i, t0=1000, period=100, boxes=1, e2e_ms=None, **kw):
    r = {"stamp_ns": t0 + i * period, "t_pub_ns": t0 + i * period + 5_000_000,
         "pred_boxes": [[float(i), 0, 0, 4, 2, 1.5, 0.0]] * boxes, "pred_scores": [0.9] * boxes,
         "fused_ids": ["1", "2"], "missing_ids": ["3"], "reason": "deadline",
         "timings_ms": {"scan_to_publish_ms": 40.0 + i, "fuse_ms": 1.0}, "cavs": {"2": {"bytes": 77}}}
    r.update(kw)
    return r


def test_join_frames():
    bag = SimpleNamespace(name="scn", timestamps=["000010", "000012", "000014"],
                          metadata={"v2vlc_scene": {"t0_ns": 1000, "period_ns": 100}})
    gts = {2: (np.ones((2, 7), np.float32), [1, 2])}
    sent = {1200: {"stamp_ns": 1200, "t_pub_ns": 1200 + 1_000_000}}
    run = join_frames([_record(2), _record(1, boxes=0, out_of_range_ids=["9"])], bag, 1, gts, sent)
    f, e = run.frames, run.extra
    assert [x["timestamp"] for x in f] == ["000014", "000012"]
    assert f[0]["scenario"] == "scn" and f[0]["ego_id"] == 1 and f[0]["cav_ids"] == [1, 2]
    assert f[0]["pred_boxes"].shape == (1, 7) and f[1]["pred_boxes"].shape == (0, 7)
    assert f[0]["gt_boxes"].shape == (2, 7) and f[1]["gt_boxes"].shape == (0, 7)
    assert e[0]["timings_ms"]["end_to_end_ms"] == 4.0 and e[1]["timings_ms"]["end_to_end_ms"] is None
    assert e[0]["out_of_range_ids"] == [] and e[1]["out_of_range_ids"] == ["9"]
    assert e[0]["bytes_received"] == {"2": 77} and e[0]["reason"] == "deadline"
    assert e[0]["pred_boxes_full"] == _record(2)["pred_boxes"]
    per_stage, e2e = latency(e)
    assert list(per_stage) == ["end_to_end_ms", "fuse_ms", "scan_to_publish_ms"]
    assert per_stage["end_to_end_ms"]["n"] == 1 and per_stage["scan_to_publish_ms"]["n"] == 2
    assert e2e == percentiles([4.0])
    assert progress_line(_record(2), 1, 3) == "frame 1/3: 1 boxes, fused ['1', '2'], missing ['3'], 42 ms"


def test_summary_lines():
    gain = {"value": 0.1, "lo": -0.02, "hi": 0.25}
    s = {"ap": {"ap_30": 0.5, "ap_50": 0.4, "ap_70": 0.25}, "frames_out": 3, "record": "/o/e.mcap",
         "ap_ego_only": {"ap_30": 0.3, "ap_50": 0.2, "ap_70": 0.1}, "cooperation_gain": {"ap_50": gain, "ap_70": gain},
         "end_to_end_ms": {"p50": 12.34, "p99": 50.0, "mean": 20.0, "n": 3}}
    assert summary_lines(s, "/o/r.json") == [
        "AP@0.3 0.5000  AP@0.5 0.4000  AP@0.7 0.2500 (3 frames)",
        "same model, ego only: AP@0.5 0.2000  AP@0.7 0.1000; cooperation gain AP@0.5 +0.1000 [-0.0200, "
        "+0.2500], AP@0.7 +0.1000 [-0.0200, +0.2500]",
        "end-to-end latency p50 12.3 ms, p99 50.0 ms",
        "wrote /o/r.json and /o/e.mcap"]
    bare = {"ap": None, "frames_out": 0, "record": "/o/e.mcap", "end_to_end_ms": {"n": 0}}
    assert summary_lines(bare, "/o/r.json") == ["wrote /o/r.json and /o/e.mcap"]


def test_ground_truth_from_the_bag_equals_the_scene_folders(tmp_path):
    from v2vlc_core.config import load_config
    from v2vlc_core.scenes.bag import read_scene_bag, scene_to_bag

    cfg = load_config("cpu_v2vam_lcrn")
    scene_to_bag(SCENE, tmp_path / "s.mcap")
    bag = read_scene_bag(tmp_path / "s.mcap")
    from_bag = gt_from_bag(bag, bag.ego_id, cfg, 2)
    from_scene = gt_from_scene(SCENE, bag.timestamps[:2], bag.ego_id, cfg)
    assert sorted(from_bag) == sorted(from_scene) == [0, 1]
    for i in from_bag:
        (b, ids_b), (s, ids_s) = from_bag[i], from_scene[i]
        assert ids_b == ids_s and len(ids_b) >= 2
        assert b.shape == s.shape and len(b) > 0
        np.testing.assert_allclose(b, s, atol=1e-4)

