"""Where a frame's time goes (runtime.hops): the nodes' hop logs, their join with the ego's records
and the replays' publish times into per-segment times, and the ego's clock-armed gathering
(FrameGatherer.next_due) that replaced its polling timer."""

import json
import threading

import pytest

from v2vlc_core.runtime.ego import FrameGatherer
from v2vlc_core.runtime.hops import CAV_SEGMENTS, EGO_SEGMENTS, HopLog, hop_segments, hops_line, read_marks

MS = 1_000_000
S0 = 1_600_000_000_000_000_000   # a scene stamp (ns)
T0 = 1_800_000_000_000_000_000   # a wall clock (ns)


def _topic(cid):
    return f"/cav_{cid}/feature"


def test_hop_log_lines_round_trip_and_an_empty_path_writes_nothing(tmp_path):
    path = tmp_path / "hops.jsonl"
    log = HopLog(str(path))
    threads = [threading.Thread(target=lambda i=i: [log.mark("link_rx", "/t", S0 + i, T0 + k) for k in range(50)])
               for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    log.mark("link_rx", "/t", None)   # a message whose stamp could not be read: nothing
    log.close()
    log.mark("late", "/t", S0)         # after close: nothing, no error
    lines = [json.loads(x) for x in path.read_text().splitlines()]
    assert len(lines) == 200 and {m["e"] for m in lines} == {"link_rx"}
    marks = read_marks([path])
    assert set(marks) == {("/t", S0 + i) for i in range(4)}
    assert all(m["link_rx"] == T0 for m in marks.values())   # the earliest of each event
    HopLog("").mark("x", "/t", S0)     # no file at all


def test_read_marks_skips_missing_files_and_a_torn_last_line(tmp_path):
    a = tmp_path / "a.jsonl"
    a.write_text(json.dumps({"e": "scan_rx", "topic": "/t", "stamp": S0, "t": T0}) + "\n{\"e\": \"comp")
    assert read_marks([a, tmp_path / "absent.jsonl"]) == {("/t", S0): {"scan_rx": T0}}


def _world(cav_offsets_ms):
    """One frame: the ego's record, both replays' times and the CAV's marks at the given offsets."""
    marks = {(_topic("2"), S0): {e: T0 + int(ms * MS) for e, ms in cav_offsets_ms.items() if e not in ("replay", "ego_rx")}}
    rec = {"stamp_ns": S0, "ego_id": 1, "t_scan_rx_ns": T0 + 5 * MS, "t_ready_ns": T0 + 150 * MS,
           "t_pub_ns": T0 + 170 * MS, "cavs": {"2": {"t_rx_ns": T0 + int(cav_offsets_ms["ego_rx"] * MS)}}}
    sent = {"1": {S0: T0}, "2": {S0: T0 + int(cav_offsets_ms["replay"] * MS)}}
    return rec, sent, marks


def test_segments_follow_the_feature_path_and_add_up_to_its_arrival():
    offs = {"replay": 2, "scan_rx": 10, "compute_start": 13, "feature_pub": 63, "link_rx": 64,
            "link_sent": 66, "link_in": 120, "link_pub": 122, "ego_rx": 125}
    rec, sent, marks = _world(offs)
    hops = hop_segments([rec], sent, marks, _topic)
    cav = {k: v["p50"] for k, v in hops["cav"].items()}
    assert list(cav) == [name for name, _, _ in CAV_SEGMENTS]   # path order
    assert cav == pytest.approx({"scan_delivery": 8, "wait_poses": 3, "encode": 50, "to_link": 1, "send": 2,
                                 "air": 54, "deliver": 2, "to_ego_node": 3})
    assert sum(cav.values()) == pytest.approx(offs["ego_rx"] - offs["replay"])
    ego = {k: v["p50"] for k, v in hops["ego"].items()}
    assert list(ego) == [name for name, _, _ in EGO_SEGMENTS]
    assert ego == pytest.approx({"scan_delivery": 5, "own_and_gather": 145, "fuse_and_publish": 20})
    line = hops_line(hops)
    assert line.startswith("where the time goes (p50 ms) - CAV feature: scan_delivery 8,") and "| ego:" in line


def test_a_segment_missing_a_mark_is_left_out_not_guessed():
    offs = {"replay": 0, "scan_rx": 10, "compute_start": 11, "feature_pub": 60, "ego_rx": 130}
    rec, sent, marks = _world(offs)   # no link marks (e.g. a link that does not log)
    cav = hop_segments([rec], sent, marks, _topic)["cav"]
    assert set(cav) == {"scan_delivery", "wait_poses", "encode"}
    rec["cavs"] = {}   # the CAV's feature never arrived: its path is not counted for this frame
    assert hop_segments([rec], sent, marks, _topic)["cav"] == {}
    assert hops_line({"ego": {}, "cav": {}}) is None


def test_next_due_is_the_earliest_clock_event_of_the_held_frames():
    g = FrameGatherer(["2", "3"], deadline_s=0.2)
    assert g.next_due() is None                       # nothing held
    g.add_cav(S0, "2", object(), now_s=1.0)           # no ego scan yet: due at the orphan timeout
    assert g.next_due() == pytest.approx(1.0 + g.orphan_s)
    g.add_ego(S0, now_s=1.05)                          # the ego's scan: due at its deadline
    assert g.next_due() == pytest.approx(1.25)
    assert g.pop_ready(now_s=1.2499) == [] and [r.reason for r in g.pop_ready(now_s=1.25)] == ["deadline"]
    assert g.next_due() is None
    strict = FrameGatherer(["2"], deadline_s=0.2, strict=True, give_up_s=None)
    strict.add_ego(S0, now_s=1.0)
    assert strict.next_due() is None                  # strict without give-up: only a feature ends it
    strict = FrameGatherer(["2"], deadline_s=0.2, strict=True, give_up_s=3.0)
    strict.add_ego(S0, now_s=1.0)
    assert strict.next_due() == pytest.approx(4.0)


def test_the_hops_picture_is_written_and_a_run_without_marks_is_one_line(tmp_path, capsys):
    from v2vlc_core.viz.hops import main

    offs = {"replay": 2, "scan_rx": 10, "compute_start": 13, "feature_pub": 63, "link_rx": 64,
            "link_sent": 66, "link_in": 120, "link_pub": 122, "ego_rx": 125}
    rec, sent, marks = _world(offs)
    run = tmp_path / "run.json"
    run.write_text(json.dumps({"hops_ms": hop_segments([rec], sent, marks, _topic)}))
    png = tmp_path / "hops.png"
    assert main([f"{run}=radio", "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    old = tmp_path / "old.json"
    old.write_text(json.dumps({"frames": []}))
    assert main([str(old), "--out", str(tmp_path / "x.png")]) == 2
    assert "no hops_ms" in capsys.readouterr().err and not (tmp_path / "x.png").exists()
