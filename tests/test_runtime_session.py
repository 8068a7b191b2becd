"""The ego node's session without ROS (runtime.session.EgoSession): own scan + pose pairing, the
range rule on the senders' mirrored positions, the staging cache, result records, diagnostics,
and the markers' line geometry."""

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from v2vlc_core.channel.codec import encode_tensor
from v2vlc_core.geometry.boxes import box_corners_3d
from v2vlc_core.runtime import Detections, FeatureFields, FeatureValidator, FrameFusion, FrameGatherer
from v2vlc_core.runtime.session import EgoSession, box_line_list

SHAPE = (2, 3, 4)
S = 1_000_000_000
EGO_POSE = [0.0, 8.0, 1.9, 0.0, 0.0, 0.0]   # CARLA frame: y = +8


def _cloud(points, extra_field=False):
    """A PointCloud2-like object (what decode_cloud reads) of core (CARLA) points: in its ROS
    frame, y mirrored."""
    pts = np.asarray(points, np.float32) * np.array([1, -1, 1, 1], np.float32)
    names = ["x", "y", "z", "intensity"]
    if extra_field:   # a ring field in front: offsets shift, point_step 20
        pts = np.concatenate([np.zeros((len(pts), 1), np.float32), pts], 1)
        names = ["ring"] + names
    fields = [SimpleNamespace(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate(names)]
    return SimpleNamespace(fields=fields, point_step=4 * len(names), width=len(pts), height=1,
                           is_bigendian=False, data=pts.tobytes())


class _StubEgo:
    """Stands in for EgoProcessor: records the calls, returns one box per finish."""

    def __init__(self):
        self.calls = []
        self.fail_once = set()

    def own_feature(self, points, pose, timings=None):
        self.calls.append(("own", points.copy(), list(pose)))
        timings.update(project_ms=1.0, encode_ms=2.0, num_points=len(points))
        return "own-feature"

    def new_frame(self):
        return FrameFusion()

    def set_ego(self, frame, feature):
        self.calls.append(("set_ego", feature))
        frame.ego = feature

    def add_cav(self, frame, cav_id, feature, mask):
        if cav_id in self.fail_once:
            self.fail_once.discard(cav_id)
            raise RuntimeError("early step failed")
        self.calls.append(("add_cav", cav_id))
        frame.cavs[cav_id] = feature

    def finish(self, frame, cav_ids):
        self.calls.append(("finish", list(cav_ids), sorted(frame.cavs)))
        return Detections(boxes=np.array([[1.0, 2.0, 0.0, 4.0, 2.0, 1.5, 0.1]], np.float32),
                          scores=np.array([0.9], np.float32), fused_ids=list(cav_ids), timings={"fuse_ms": 0.5})

    def ego_only(self, frame):
        return np.array([[5.0, 6.0, 0.0, 4.0, 2.0, 1.5, 0.0]]), np.array([0.4])

    def close(self):
        self.calls.append(("close",))


def _feature(sender, seq, position, stamp=S):
    data, params = encode_tensor(np.ones(SHAPE, np.float32) * seq, "raw")
    return FeatureFields(sender_id=sender, ego_id="0", stamp_ns=stamp, seq=seq, dtype="float32",
                         shape=list(SHAPE), codec="raw", codec_params=json.dumps(params), data=data,
                         missing_ranges=[0, 4], sender_position=position)


def _session(tmp_path, cavs=("3", "7", "9"), **kw):
    stub = _StubEgo()
    gather = FrameGatherer(list(cavs), deadline_s=0.1, strict=True)
    val = FeatureValidator(SHAPE, list(cavs), "0", max_age_s=1.0)
    errors, rejects = [], []
    ses = EgoSession(stub, gather, val, "0", comm_range=10.0, max_cav=5, results_out=str(tmp_path / "r.jsonl"),
                     on_error=errors.append, on_reject=rejects.append, **kw)
    return ses, stub, errors, rejects


def test_frame_through_the_session(tmp_path):
    ses, stub, errors, rejects = _session(tmp_path)
    pts = np.arange(16, dtype=np.float32).reshape(4, 4)
    ses.add_scan(S, _cloud(pts, extra_field=True), t_rx_ns=100, now_s=0.0)
    assert not [c for c in stub.calls if c[0] == "own"]   # waits for its pose
    ses.add_pose(S, EGO_POSE, now_s=0.01)
    (own,) = [c for c in stub.calls if c[0] == "own"]
    assert np.array_equal(own[1], pts) and own[2] == EGO_POSE
    assert ("set_ego", "own-feature") in stub.calls
    # ROS (0, -8) is CARLA (0, 8): at the ego - in range only if the mirror is applied
    ses.add_feature(_feature("3", 0, (0.0, -8.0, 0.0)), now_s=0.02, t_rx_ns=200)
    ses.add_feature(_feature("7", 1, (0.0, 8.0, 0.0)), now_s=0.03, t_rx_ns=300)   # CARLA y=-8: 16 m off
    ses.add_feature(_feature("9", 2, None), now_s=0.04, t_rx_ns=400)              # position unknown
    assert [c[1] for c in stub.calls if c[0] == "add_cav"] == ["3", "7", "9"]     # staged on arrival
    published = []
    ses.poll(0.05, published.append)
    (frame,) = published
    assert frame.out_of_range == ["7", "9"] and frame.fused_ids == ["0", "3"]
    assert stub.calls[-1] == ("finish", ["3"], ["3", "7", "9"])   # the staged frame is reused
    timings, cav_meta = ses.complete(frame, t_pub_ns=1100, publish_ms=0.25)
    assert timings["scan_to_publish_ms"] == pytest.approx(1000 / 1e6)
    assert timings["publish_ms"] == 0.25 and timings["fuse_ms"] == 0.5 and timings["project_ms"] == 1.0
    assert "num_points" not in timings
    assert cav_meta["3"]["bytes"] == 4 * math.prod(SHAPE) and cav_meta["3"]["missing_bytes"] == 4
    assert cav_meta["3"]["t_rx_ns"] == 200
    rec = json.loads((tmp_path / "r.jsonl").read_text())
    assert set(rec) == {"stamp_ns", "ego_id", "fused_ids", "missing_ids", "out_of_range_ids", "reason",
                        "pred_boxes", "pred_scores", "t_pub_ns", "t_scan_rx_ns", "t_ready_ns", "timings_ms", "cavs",
                        "ego_only_boxes", "ego_only_scores"}
    assert rec["stamp_ns"] == S and rec["fused_ids"] == ["0", "3"] and rec["out_of_range_ids"] == ["7", "9"]
    assert rec["reason"] == "complete" and rec["missing_ids"] == [] and rec["t_scan_rx_ns"] == 100
    assert rec["pred_boxes"] == [[1.0, 2.0, 0.0, 4.0, 2.0, 1.5, pytest.approx(0.1)]]
    assert rec["ego_only_boxes"] == [[5.0, 6.0, 0.0, 4.0, 2.0, 1.5, 0.0]] and rec["ego_only_scores"] == [0.4]
    warn, message, values = ses.diagnostics(frame, timings, cav_meta)
    assert not warn and message == "frame 1: fused ['0', '3'], missing [], rejected 0"
    assert ("cavs_fused", "1") in values and ("bytes_received/3", str(4 * math.prod(SHAPE))) in values
    st = ses.stats()
    assert st["frames"] == 1 and st["frames_complete"] == 1 and st["cavs_fused"] == 1
    assert st["features_received"] == 3 and st["messages"]["accepted"] == 3 and not errors and not rejects
    assert ses.sender_xy == {} and ses.meta == {}   # the frame's bookkeeping is gone
    ses.close()
    assert stub.calls[-1] == ("close",) and ses.results is None


def test_rejections_failed_steps_and_missing_cavs(tmp_path):
    ses, stub, errors, rejects = _session(tmp_path, cavs=("3", "7"), ego_only_control=False)
    ses.gather = FrameGatherer(["3", "7"], deadline_s=0.1)   # non-strict: the deadline emits
    stub.fail_once.add("3")
    ses.add_pose(S, EGO_POSE, now_s=0.0)
    ses.add_scan(S, _cloud(np.zeros((2, 4))), t_rx_ns=0, now_s=0.0)
    ses.add_feature(_feature("3", 0, (1.0, -8.0, 0.0)), now_s=0.01, t_rx_ns=1)
    assert S not in ses.fusing and errors and "early fusion step" in errors[0]   # dropped from the cache
    bad = _feature("3", 1, (1.0, -8.0, 0.0))
    bad.shape = [9, 9, 9]
    ses.add_feature(bad, now_s=0.02, t_rx_ns=2)
    assert len(rejects) == 1 and "wrong_shape" in rejects[0]
    published = []
    ses.poll(0.05, published.append)
    assert published == []   # CAV 7 is still awaited
    ses.poll(0.11, published.append)
    (frame,) = published
    assert frame.ready.reason == "deadline" and frame.ready.missing_ids == ["7"]
    # the failed early step is redone from the gathered inputs at finish
    assert stub.calls[-2:] == [("add_cav", "3"), ("finish", ["3"], ["3"])]
    timings, meta = ses.complete(frame, t_pub_ns=10, publish_ms=0.1)
    assert "ego_only_boxes" not in json.loads((tmp_path / "r.jsonl").read_text())
    warn, message, _ = ses.diagnostics(frame, timings, meta)
    assert warn and "missing ['7'], rejected 1" in message
    # a frame whose publishing fails is counted, and later frames go on
    ses.add_pose(2 * S, EGO_POSE, now_s=1.0)
    ses.add_scan(2 * S, _cloud(np.zeros((2, 4))), t_rx_ns=0, now_s=1.0)
    ses.poll(1.2, lambda fr: 1 / 0)
    assert ses.counts["errors"] == 1 and "ZeroDivisionError" in errors[-1]


def test_features_no_frame_books_leave_no_bookkeeping(tmp_path):
    """A feature the gatherer refuses (its frame already out: late) and one of a frame that
    closed without being booked here (ego-less) leave nothing behind: over a long run the
    per-feature state stays bounded."""
    from v2vlc_core.runtime.session import KEEP_META_NS

    ses, stub, errors, rejects = _session(tmp_path, cavs=("3", "7"), ego_only_control=False)
    ses.gather = FrameGatherer(["3", "7"], deadline_s=0.1, orphan_s=0.5)
    ses.add_pose(S, EGO_POSE, now_s=0.0)
    ses.add_scan(S, _cloud(np.zeros((2, 4))), t_rx_ns=0, now_s=0.0)
    published = []
    ses.poll(0.2, published.append)                      # out at the deadline, both CAVs missing
    ses.complete(published[0], t_pub_ns=1, publish_ms=0.1)
    ses.add_feature(_feature("3", 0, (1.0, -8.0, 0.0)), now_s=0.3, t_rx_ns=1)   # late
    assert ses.counts["gather_late"] == 1 and ses.meta == {} and ses.sender_xy == {}
    nxt = S + S // 10   # a CAV feature whose own scan never comes (closed ego-less)
    ses.add_feature(_feature("7", 0, (1.0, -8.0, 0.0), stamp=nxt), now_s=0.4, t_rx_ns=2)
    ses.poll(1.0, published.append)
    assert (("7", nxt) in ses.meta) and ses.gather.stats["dropped_no_ego"] == 1
    later = nxt + KEEP_META_NS + S   # frames go on: the old bookkeeping is dropped with them
    ses.add_pose(later, EGO_POSE, now_s=2.0)
    ses.add_scan(later, _cloud(np.zeros((2, 4))), t_rx_ns=0, now_s=2.0)
    ses.poll(2.2, published.append)
    ses.complete(published[-1], t_pub_ns=3, publish_ms=0.1)
    assert ses.meta == {} and ses.sender_xy == {} and not errors


def test_bad_own_scan_is_counted_not_raised(tmp_path):
    ses, stub, errors, _ = _session(tmp_path)
    cloud = _cloud(np.zeros((2, 4)))
    cloud.fields = cloud.fields[:3]   # no intensity
    ses.add_pose(S, EGO_POSE, now_s=0.0)
    ses.add_scan(S, cloud, t_rx_ns=0, now_s=0.0)
    assert ses.counts["errors"] == 1 and "intensity" in errors[0] and ses.gather.pending == []


def test_box_line_list_is_the_mirrored_box_edges():
    boxes = np.array([[1.0, 2.0, 0.5, 4.0, 2.0, 1.5, 0.3], [-3.0, 5.0, 0.0, 1.0, 1.0, 1.0, -2.0]])
    lines = box_line_list(boxes)
    assert lines.shape == (2, 24, 3)
    corners = box_corners_3d(boxes)
    for b in range(2):
        # every vertex is a corner with y mirrored, and the 12 segments are the box's edges:
        # 4 of length l, 4 of w, 4 of h
        seg = lines[b].reshape(12, 2, 3)
        mirrored = corners[b] * [1, -1, 1]
        assert all(np.abs(mirrored - v).sum(1).min() < 1e-9 for v in lines[b])
        lengths = np.sort(np.linalg.norm(seg[:, 0] - seg[:, 1], axis=1))
        l_, w_, h_ = boxes[b, 3:6]
        np.testing.assert_allclose(lengths, np.sort([l_] * 4 + [w_] * 4 + [h_] * 4))
        assert len({tuple(sorted(map(tuple, np.round(s, 9)))) for s in seg}) == 12
