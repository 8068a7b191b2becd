"""BEV pictures: detections split by the AP matching rule, and `scenes show --detections`."""

import json
from pathlib import Path

import numpy as np
import pytest

from v2vlc_core.cli.main import main as cli_main
from v2vlc_core.errors import ResultsFormatError
from v2vlc_core.eval.ap import assign_detections, match_frame
from v2vlc_core.eval.dump import read_detections
from v2vlc_core.viz.bev import detection_outcomes

FIXTURE = Path(__file__).resolve().parent / "fixtures" / "twin_small" / "test"


def test_assign_detections_agrees_with_the_ap_matching():
    rng = np.random.default_rng(0)
    for _ in range(20):
        gt = np.c_[rng.uniform(-20, 20, (6, 2)), np.zeros(6), np.full(6, 4.0), np.full(6, 2.0),
                   np.full(6, 1.5), rng.uniform(-3, 3, 6)]
        pred = gt[rng.integers(0, 6, 8)] + np.c_[rng.normal(0, 0.8, (8, 2)), np.zeros((8, 4)),
                                                  rng.normal(0, 0.2, 8)]
        scores = rng.uniform(0, 1, 8)
        pred_gt, found = assign_detections(pred, scores, gt, 0.5)
        sorted_scores, tp = match_frame(pred, scores, gt, [0.5])
        order = np.argsort(-scores, kind="stable")
        assert np.array_equal(pred_gt[order] >= 0, tp[0])
        assert found.sum() == tp[0].sum() and len(set(pred_gt[pred_gt >= 0])) == tp[0].sum()


def test_detection_outcomes_split():
    box = np.array([0.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0])
    gt = np.stack([box, box + [10, 0, 0, 0, 0, 0, 0], box + [100, 0, 0, 0, 0, 0, 0]])
    pred = np.stack([box + [0.1, 0, 0, 0, 0, 0, 0], box + [0, 8, 0, 0, 0, 0, 0], box + [100, 0, 0, 0, 0, 0, 0]])
    out = detection_outcomes(gt, pred, [0.9, 0.8, 0.7], eval_range=[-50, -20, 50, 20])
    assert len(out["tp"]) == 1 and np.allclose(out["tp"][0], pred[0])
    assert len(out["fp"]) == 1 and np.allclose(out["fp"][0], pred[1])   # the far one is not evaluated
    assert len(out["found"]) == 1 and len(out["missed"]) == 1 and len(out["outside"]) == 1
    assert np.allclose(out["fp_scores"], [0.8])


def _scenario():
    return sorted(p for p in FIXTURE.iterdir() if p.is_dir())[0]


def test_show_with_detections(tmp_path, capsys):
    from v2vlc_core.scenes.cooperative import build_cooperative_frame
    from v2vlc_core.scenes.opv2v import Scenario

    sc = Scenario(_scenario())
    ts = sc.timestamps[1]
    gt = build_cooperative_frame(sc, ts).gt_boxes
    pred = gt[:3] + [0.2, 0, 0, 0, 0, 0, 0]
    dump = tmp_path / "det.json"
    dump.write_text(json.dumps([{"scenario": sc.name, "timestamp": ts, "ego_id": sc.cav_ids[0],
                                 "pred_boxes": pred.tolist(), "pred_scores": [0.9, 0.8, 0.7]}]))
    out = tmp_path / "f.png"
    assert cli_main(["scenes", "show", str(FIXTURE), "--frame", "1", "--detections", str(dump), "--scores",
                     "--out", str(out)]) == 0
    assert out.read_bytes()[:4] == b"\x89PNG"
    assert "3 detections" in capsys.readouterr().out
    # a frame the dump does not have: one clear line, exit 2
    assert cli_main(["scenes", "show", str(FIXTURE), "--frame", "0", "--detections", str(dump),
                     "--out", str(out)]) == 2
    assert "no frame" in capsys.readouterr().err


@pytest.mark.parametrize("text,match", [("{", "not a readable JSON"), ('{"x": 1}', "expected a list"),
                                        ('[{"scenario": "a"}]', "lacks timestamp"),
                                        ('[{"scenario": "a", "timestamp": 1, "pred_boxes": [[1, 2]], '
                                         '"pred_scores": [1]}]', "malformed")])
def test_bad_dumps_are_named(tmp_path, text, match):
    p = tmp_path / "d.json"
    p.write_text(text)
    with pytest.raises(ResultsFormatError, match=match):
        read_detections(p)


def test_every_method_of_the_study_has_a_colour_of_its_own():
    from matplotlib.colors import to_rgb

    from v2vlc_core.study.report import TABLES
    from v2vlc_core.study.spec import load_spec
    from v2vlc_core.viz import METHOD_COLOURS, method_colour

    packet_rows = {r.config for r in load_spec("v2").runs if r.packet}
    methods = {m for _, _, rows, _ in TABLES.values() for m in rows} | {"cpu_v2vam_elcrn_ego"} | packet_rows
    assert methods <= set(METHOD_COLOURS)   # none falls back to the hashed spare palette
    rgb = {m: to_rgb(method_colour(m)) for m in methods}
    assert len(set(rgb.values())) == len(methods), "two methods share a colour"
    assert method_colour("cpu_v2vam_elcrn__lossy") == METHOD_COLOURS["cpu_v2vam_elcrn"]
