"""FrameGatherer: deadline / strict semantics on an explicit fake clock (no sleeps), out-of-order
arrival, exact stamp matching, late and duplicate features, bounded memory."""

import pytest

from v2vlc_core.runtime import FrameGatherer, RuntimeInputError

S = 1_000_000_000  # one second in ns; stamps are integer nanoseconds


def test_ready_when_all_present_in_expected_order():
    g = FrameGatherer(["7", "3"], deadline_s=0.1)
    assert g.expected == ["3", "7"]  # offline order by default
    assert g.add_cav(5 * S, "7", "f7", None, now_s=0.00) == "ok"  # before the ego's own scan
    assert g.pop_ready(0.01) == []  # no ego scan yet: never ready
    g.add_ego(5 * S, now_s=0.02, item="ego")
    assert g.pop_ready(0.03) == []
    assert g.add_cav(5 * S, "3", "f3", "m3", now_s=0.04) == "ok"
    (fr,) = g.pop_ready(0.04)
    assert fr.reason == "complete" and fr.stamp_ns == 5 * S and fr.ego == "ego"
    assert fr.fused_ids == ["3", "7"] and fr.missing_ids == []
    assert fr.cavs == [("3", "f3", "m3"), ("7", "f7", None)]
    assert fr.wait_s == pytest.approx(0.02)
    assert g.pending == []


def test_deadline_counts_from_ego_arrival():
    g = FrameGatherer(["3", "7"], deadline_s=0.1)
    g.add_cav(1 * S, "3", "f3", None, now_s=0.0)
    g.add_ego(1 * S, now_s=0.5)
    assert g.is_ready(1 * S, 0.59) is None and g.pop_ready(0.59) == []
    (fr,) = g.pop_ready(0.6)
    assert fr.reason == "deadline" and fr.fused_ids == ["3"] and fr.missing_ids == ["7"]
    assert g.add_cav(1 * S, "7", "f7", None, now_s=0.61) == "late"  # after emission
    assert g.stats["late"] == 1 and g.stats["deadline"] == 1


def test_zero_cavs_and_no_cav_expected():
    g = FrameGatherer(["3"], deadline_s=0.05)
    g.add_ego(2 * S, now_s=1.0)
    (fr,) = g.pop_ready(1.05)
    assert fr.cavs == [] and fr.missing_ids == ["3"]
    g0 = FrameGatherer([], deadline_s=0.05)
    g0.add_ego(2 * S, now_s=1.0)
    (fr,) = g0.pop_ready(1.0)
    assert fr.reason == "complete" and fr.cavs == []


def test_strict_waits_for_all_or_give_up():
    g = FrameGatherer(["3", "7"], deadline_s=0.1, strict=True)
    g.add_ego(1 * S, now_s=0.0)
    g.add_cav(1 * S, "3", "f3", None, now_s=0.0)
    assert g.pop_ready(1000.0) == []  # no give-up timeout: waits
    g.add_cav(1 * S, "7", "f7", None, now_s=1000.0)
    (fr,) = g.pop_ready(1000.0)
    assert fr.reason == "complete" and fr.fused_ids == ["3", "7"]
    s = FrameGatherer(["3", "7"], deadline_s=0.1, strict=True, give_up_s=2.0)
    s.add_ego(1 * S, now_s=0.0)
    assert s.pop_ready(1.99) == []
    (fr,) = s.pop_ready(2.0)
    assert fr.reason == "give_up" and fr.missing_ids == ["3", "7"]


def test_exact_stamp_match_and_out_of_order_frames():
    g = FrameGatherer(["3"], deadline_s=0.1)
    g.add_ego(2 * S, now_s=0.0, item="e2")
    g.add_ego(1 * S, now_s=0.01, item="e1")
    g.add_cav(2 * S + 1, "3", "wrong stamp", None, now_s=0.02)  # 1 ns off: another frame
    g.add_cav(1 * S, "3", "f1", None, now_s=0.03)
    g.add_cav(2 * S, "3", "f2", None, now_s=0.04)
    out = g.pop_ready(0.04)
    assert [(f.stamp_ns, f.ego, f.cavs[0][1]) for f in out] == [(1 * S, "e1", "f1"), (2 * S, "e2", "f2")]
    assert g.pending == [2 * S + 1]
    assert g.pop_ready(0.04 + 2.0) == []  # ego-less frame dropped after orphan_s
    assert g.pending == [] and g.stats["dropped_no_ego"] == 1


def test_duplicates_unexpected_and_per_frame_expected():
    g = FrameGatherer(["3", "7", "9"], deadline_s=0.1)
    assert g.add_cav(1 * S, "4", "x", None, now_s=0.0) == "unexpected"
    assert g.add_cav(1 * S, "3", "first", None, now_s=0.0) == "ok"
    assert g.add_cav(1 * S, "3", "second", None, now_s=0.0) == "duplicate"
    assert g.add_ego(1 * S, now_s=0.0, expected=["3", "7"])  # 9 out of range this frame
    assert not g.add_ego(1 * S, now_s=0.0)
    assert g.add_cav(1 * S, "9", "x", None, now_s=0.0) == "unexpected"
    g.add_cav(1 * S, "7", "f7", None, now_s=0.01)
    (fr,) = g.pop_ready(0.01)
    assert fr.reason == "complete" and fr.cavs[0] == ("3", "first", None) and fr.fused_ids == ["3", "7"]
    with pytest.raises(RuntimeInputError):
        g.add_ego(2 * S, now_s=0.0, expected=["42"])


def test_bounded_memory_evicts_oldest():
    g = FrameGatherer(["3"], deadline_s=10.0, strict=True, max_pending=4, closed_memory=8)
    emitted = []
    for k in range(100):
        assert g.add_ego(k * S, now_s=k * 0.1, item=k)
        # never an ego scan for these; once 4 ego frames wait, a new orphan is dropped at once
        assert g.add_cav((k + 1000) * S, "3", "orphan", None, now_s=k * 0.1) == ("ok" if k < 3 else "dropped")
        assert len(g.pending) <= 4
        emitted += g.pop_ready(k * 0.1)
    # ego-less frames are evicted first; ego frames pushed out are still emitted (a result for
    # every scan) in stamp order, never lost
    assert all(f.reason == "evicted" for f in emitted)
    held = [s for s in g.pending if s < 1000 * S]
    assert [f.ego for f in emitted] + [s // S for s in held] == list(range(100))
    assert g.stats["dropped_no_ego"] + len(g.pending) - len(held) == 100
    assert len(g._closed) <= 8  # the closed-stamp memory is bounded too
    assert g.add_cav(0, "3", "very late", None, now_s=11.0) == "late"  # below the forgotten floor


def test_bogus_orphan_stamp_does_not_block_later_frames():
    g = FrameGatherer(["3"], deadline_s=0.1, max_pending=2, closed_memory=2)
    for k in range(5):
        g.add_cav((10**6 + k) * S, "3", "bogus", None, now_s=0.0)
    g.pop_ready(100.0)  # orphans dropped and forgotten
    assert g.add_ego(1 * S, now_s=100.0)
    assert g.add_cav(1 * S, "3", "f", None, now_s=100.0) == "ok"
    assert [f.reason for f in g.pop_ready(100.0)] == ["complete"]


def test_bad_arguments():
    with pytest.raises(RuntimeInputError):
        FrameGatherer(["3", "3"], deadline_s=0.1)
    with pytest.raises(RuntimeInputError):
        FrameGatherer(["3"], deadline_s=-1)


def test_late_ego_scan_after_orphan_eviction_still_gets_a_frame():
    # CAV features arrive > orphan_s before the ego's own scan (e.g. the ego's pose was delayed):
    # the ego-less frame is closed, yet the ego scan must still yield a frame with what is held
    g = FrameGatherer(["3", "7"], deadline_s=0.1, orphan_s=2.0)
    assert g.add_cav(1 * S, "3", "f3", "m3", now_s=0.0) == "ok"
    assert g.add_cav(1 * S, "7", "f7", None, now_s=0.01) == "ok"
    assert g.pop_ready(2.5) == [] and g.stats["dropped_no_ego"] == 1 and g.pending == []
    assert g.add_ego(1 * S, now_s=3.0, item="ego")  # not refused as late
    (fr,) = g.pop_ready(3.0)  # both parked features are back: complete at once
    assert fr.reason == "complete" and fr.ego == "ego" and fr.fused_ids == ["3", "7"]
    assert fr.cavs == [("3", "f3", "m3"), ("7", "f7", None)]
    assert g.stats["reopened"] == 1 and g.stats["late"] == 0
    assert not g.add_ego(1 * S, now_s=3.1)  # a second ego scan of that stamp is a duplicate
    assert g.stats["duplicate"] == 1 and g.pop_ready(10.0) == []


def test_late_ego_scan_strict_mode_and_bounded_parking():
    # strict: a reopened frame waits for the missing CAV, which is accepted again; the parked
    # store is bounded (max_pending), so a very old evicted stamp comes back with no CAVs
    g = FrameGatherer(["3", "7"], deadline_s=0.1, strict=True, give_up_s=5.0, max_pending=2, orphan_s=2.0)
    for k in range(4):
        assert g.add_cav(k * S, "3", f"f{k}", None, now_s=0.0) in ("ok", "dropped")
    g.pop_ready(2.5)
    assert g.pending == [] and g.stats["dropped_no_ego"] == 4
    assert g.add_ego(3 * S, now_s=3.0, item="e3")
    assert g.pop_ready(3.0) == []  # strict: waits for CAV 7
    assert g.add_cav(3 * S, "7", "g3", None, now_s=3.1) == "ok"
    (fr,) = g.pop_ready(3.1)
    assert fr.reason == "complete" and fr.fused_ids == ["3", "7"] and fr.cavs[0] == ("3", "f3", None)
    assert g.add_ego(0, now_s=3.2, item="e0")  # its parked features were pushed out: none left
    (fr0,) = g.pop_ready(3.2 + 5.0)
    assert fr0.reason == "give_up" and fr0.ego == "e0" and fr0.fused_ids == [] and fr0.missing_ids == ["3", "7"]
    assert g.stats["reopened"] == 2 and g.stats["late"] == 0
