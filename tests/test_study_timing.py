"""A study's time: each finished run at its median epoch (robust to pauses), and the runs to do
estimated from a finished run of the same cost per epoch and the same evaluations."""

import pytest

from v2vlc_core.study.spec import spec_from_dict
from v2vlc_core.study.timing import epoch_seconds, paced_train_seconds, study_time


def _spec(tmp_path):
    return spec_from_dict({
        "name": "timing", "data": {"root": str(tmp_path / "data"), "seed": 0,
                                   "splits": {"train": [1, 2], "validate": [1, 2], "test": [1, 2],
                                              "test_heldout": [1, 2]}},
        "out": str(tmp_path / "runs"), "records": str(tmp_path / "records"), "seeds": [0, 1],
        "pretrain": {"config": "cpu_none", "epochs": 4},
        "fusion": {"epochs": 2},
        "runs": [{"config": "cpu_v2vam", "scheme": "ideal", "seeds": "all", "sweep": True},
                 {"config": "cpu_v2vam", "scheme": "lossy", "sweep": True},
                 {"config": "cpu_fcooper", "scheme": "ideal", "tag": "unfrozen", "freeze_encoder": False}],
    })


def _record(wall, eval_s, key="wall_seconds"):
    return {"train": {"seconds": sum(wall), "epochs": [{"seconds": w / 2, key: w} for w in wall]},
            "eval_seconds": eval_s}


def test_a_paused_epoch_does_not_count_at_the_median_pace():
    rec = _record([10.0, 12.0, 3600.0, 11.0], 5.0)
    assert epoch_seconds(rec) == [10.0, 12.0, 3600.0, 11.0]
    assert paced_train_seconds(rec) == pytest.approx(11.5 * 4)
    old = {"train": {"seconds": 30.0, "epochs": [{"seconds": 4.0}, {"seconds": 6.0}]}}   # no wall_seconds
    assert epoch_seconds(old) == [4.0, 6.0]


def test_the_runs_to_do_are_estimated_from_runs_of_the_same_cost(tmp_path):
    spec = _spec(tmp_path)
    records = {"cpu_none__ideal__s0": _record([100.0, 100.0, 100.0, 9000.0], 30.0),
               "cpu_v2vam__ideal__s0": _record([20.0, 40.0], 60.0)}
    t = study_time(spec, records)
    assert t.done == 2
    assert t.train_wall_s == pytest.approx(9300.0 + 60.0)
    assert t.train_paced_s == pytest.approx(400.0 + 60.0)
    assert t.eval_s == pytest.approx(90.0)
    # the seed-1 pretraining at 100 s/epoch + its row's evaluation; seed-1 Scheme I V2VAM at 30 s
    # per epoch + its row's; Scheme II V2VAM costs what Scheme I's does per epoch and evaluates like
    # it (sweep); F-Cooper with its encoder trained has no run of the same cost yet
    assert t.todo_s == pytest.approx((4 * 100.0 + 30.0) + (2 * 30.0 + 60.0) + (2 * 30.0 + 60.0))
    assert t.todo_estimated == 3
    assert t.todo_unknown == ["cpu_fcooper__ideal__unfrozen__s0"]
    text = "\n".join(t.lines())
    assert "finished 2 runs" in text and "no estimate yet for 1" in text


def test_a_new_study_is_estimated_from_the_runs_of_a_study_it_reuses(tmp_path):
    """Another study's finished runs give the paces this one has not measured, never its own count,
    and never override a pace of its own."""
    spec, other = _spec(tmp_path / "mine"), _spec(tmp_path / "other")
    theirs = {"cpu_none__ideal__s0": _record([100.0] * 4, 30.0), "cpu_v2vam__ideal__s0": _record([20.0, 40.0], 60.0),
              "cpu_fcooper__ideal__unfrozen__s0": _record([50.0, 50.0], 10.0)}
    alone = study_time(spec, {})
    assert alone.todo_estimated == 0 and alone.paces_from == ()
    t = study_time(spec, {}, [(other, theirs)])
    assert t.done == 0 and t.train_wall_s == 0.0 and t.paces_from == (other.name,)
    assert t.todo_estimated == 6 and t.todo_unknown == []
    assert t.todo_s == pytest.approx(2 * (4 * 100.0 + 30.0) + 2 * (2 * 30.0 + 60.0) + (2 * 30.0 + 60.0)
                                     + (2 * 50.0 + 10.0))
    assert "paces also from study timing" in "\n".join(t.lines())
    # a pace of its own wins over the other study's
    mine = study_time(spec, {"cpu_v2vam__ideal__s0": _record([5.0, 5.0], 60.0)}, [(other, theirs)])
    assert mine.todo_s == pytest.approx(2 * (4 * 100.0 + 30.0) + (2 * 5.0 + 60.0) + (2 * 5.0 + 60.0)
                                        + (2 * 50.0 + 10.0))
