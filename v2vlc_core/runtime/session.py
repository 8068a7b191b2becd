"""The ego node's session without ROS: inputs by stamp -> fused frames -> result records.

:class:`EgoSession` is everything the ego node does between its subscriptions and its
publishers: it pairs the own scan with its pose, computes the own feature, validates and
gathers the CAV features (``FrameGatherer``), keeps each sender's position per stamp for the
range rule (``scenes.cooperative.cavs_in_range``, the offline CAV selection), runs the fusion
steps as inputs arrive (a bounded staging cache of ``FrameFusion`` by stamp, redone from the
gathered inputs when a step failed or was evicted), and when a frame is ready finishes it
(:class:`EgoFrame`). After the node has published it, :meth:`EgoSession.complete` books the
timings, runs the ego-only control and writes the frame's results record (JSON line, schema
in :meth:`EgoSession.record`). :func:`box_line_list` is the markers' geometry.

Time is passed in (``now_s``: monotonic seconds, ``*_ns``: wall-clock ns), so it runs in tests
without a clock; the node passes its clocks.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections import OrderedDict, defaultdict
from dataclasses import dataclass

import numpy as np

from ..geometry.boxes import box_corners_3d
from ..scenes.bag import decode_cloud, mirror_y
from ..scenes.cooperative import cavs_in_range
from .ego import Detections, EgoProcessor, FrameFusion, FrameGatherer, ReadyFrame
from .validate import FeatureFields, FeatureValidator

# LINE_LIST vertex pairs of a box's 12 edges (box_corners_3d order: bottom ring, top ring)
#: per-feature bookkeeping of a stamp this much older than the frame being completed is dropped
#: (its frame closed without booking it: evicted or ego-less), so it cannot grow over a long run
KEEP_META_NS = 30 * 1_000_000_000
BOX_EDGES = ((0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7))
_log = logging.getLogger("v2vlc.ego")


def box_line_list(boxes) -> np.ndarray:
    """(N, 7) boxes (CARLA frame) -> (N, 24, 3) LINE_LIST vertices of their 12 edges in ROS
    right-handed coordinates (y mirrored), for a visualization_msgs/Marker."""
    corners = mirror_y(box_corners_3d(boxes))   # (N, 8, 3)
    return corners[:, [i for e in BOX_EDGES for i in e]]


@dataclass
class EgoFrame:
    """A fused frame, ready to publish: the gathered inputs (``ready``), the detections, the
    frame's fusion (for the ego-only control), the CAVs left out by the range rule,
    ``t_ready_ns`` (wall clock when it became ready) and ``detect_ms`` (range rule to decode)."""

    ego_id: str
    ready: ReadyFrame
    det: Detections
    fusion: FrameFusion
    out_of_range: list
    t_ready_ns: int
    detect_ms: float

    @property
    def stamp_ns(self) -> int:
        """The scan stamp."""
        return self.ready.stamp_ns

    @property
    def fused_ids(self) -> list:
        """The ego, then the CAVs fused (stacking order)."""
        return [self.ego_id, *self.det.fused_ids]


class EgoSession:
    """See the module docstring.

    Args:
        processor / gatherer / validator: the runtime parts (``EgoProcessor``, ``FrameGatherer``,
            ``FeatureValidator``) of this ego.
        ego_id: the ego's id; comm_range / max_cav: the range rule (the config's ``data``).
        results_out: JSON-lines file, one record per frame ("" = none).
        ego_only_control: with ``results_out``, also the model on the ego alone per frame.
        fusing_max: frames whose fusion has begun held at most (oldest out; redone at finish).
        on_error / on_reject: callables taking one line of text (the node's logger).
    """

    def __init__(self, processor: EgoProcessor, gatherer: FrameGatherer, validator: FeatureValidator,
                 ego_id: str, comm_range: float, max_cav: int, results_out: str = "",
                 ego_only_control: bool = True, fusing_max: int = 16, on_error=_log.error, on_reject=_log.warning):
        self.ego, self.gather, self.validator = processor, gatherer, validator
        self.ego_id, self.comm_range, self.max_cav = str(ego_id), float(comm_range), int(max_cav)
        self.ego_only_control = bool(ego_only_control)
        self.results = open(results_out, "w") if results_out else None
        self.on_error, self.on_reject = on_error, on_reject
        self.scans: OrderedDict[int, tuple] = OrderedDict()   # stamp -> (cloud, t_rx_ns, t_rx)
        self.poses: OrderedDict[int, list] = OrderedDict()
        self.latest_stamp: int | None = None
        self.sender_xy: dict[tuple[str, int], tuple[float, float]] = {}   # CARLA frame
        self.meta: dict[tuple[str, int], dict] = {}
        self.counts: dict[str, int] = defaultdict(int)
        self.timings: dict[str, list] = defaultdict(list)
        self.bytes_in: dict[str, int] = defaultdict(int)
        self.frames = 0
        self.fusing: OrderedDict[int, FrameFusion] = OrderedDict()
        self.fusing_max = int(fusing_max)

    # ------------------------------------------------------------------ own scan
    def add_pose(self, stamp_ns: int, lidar_pose, now_s: float) -> None:
        """The ego's LiDAR pose (6,) for a stamp."""
        self.poses[stamp_ns] = list(lidar_pose)
        while len(self.poses) > 64:
            self.poses.popitem(last=False)
        self._own(stamp_ns, now_s)

    def add_scan(self, stamp_ns: int, cloud, t_rx_ns: int, now_s: float) -> None:
        """The ego's own scan (a PointCloud2, decoded by ``scenes.bag.decode_cloud`` once its pose
        is here), received at ``t_rx_ns`` / ``now_s``."""
        self.counts["scans"] += 1
        self.scans[stamp_ns] = (cloud, t_rx_ns, now_s)
        while len(self.scans) > 16:
            self.scans.popitem(last=False)
            self.counts["scans_without_pose"] += 1
        self._own(stamp_ns, now_s)

    def _own(self, s: int, now_s: float) -> None:
        """Own feature as soon as the scan and its pose are both here."""
        if s not in self.scans or s not in self.poses:
            return
        cloud, t_rx_ns, t_rx = self.scans.pop(s)
        info: dict = {}
        try:
            feat = self.ego.own_feature(decode_cloud(cloud, "own scan"), self.poses[s], timings=info)
        except Exception as exc:  # noqa: BLE001 - a bad own scan: count, log, go on
            self.counts["errors"] += 1
            self.on_error(f"own scan {s}: {exc!r}")
            return
        self.latest_stamp = s if self.latest_stamp is None else max(self.latest_stamp, s)
        if self.gather.add_ego(s, now_s=now_s,
                               item={"feature": feat, "pose": self.poses[s], "t_rx_ns": t_rx_ns, "t_rx": t_rx,
                                     "own": {k: v for k, v in info.items() if k.endswith("_ms")}}):
            self._prepare(s, lambda fz: self.ego.set_ego(fz, feat))

    def _prepare(self, s: int, step) -> None:
        """Run one step of frame ``s``'s fusion now (A_intra of the ego feature, LCRN + A_inter
        of a CAV feature), so that only the sum, F, head and decode wait for the last CAV. A
        cache: :meth:`_fuse` redoes whatever is missing from the gathered inputs."""
        fz = self.fusing.get(s)
        if fz is None:
            fz = self.fusing[s] = self.ego.new_frame()
            while len(self.fusing) > self.fusing_max:
                self.fusing.popitem(last=False)
        try:
            step(fz)
        except Exception as exc:  # noqa: BLE001 - _fuse starts over from the gathered inputs
            self.fusing.pop(s, None)
            self.on_error(f"frame {s}: early fusion step: {exc!r}")

    # ------------------------------------------------------------------ CAV features
    def add_feature(self, msg: FeatureFields, now_s: float, t_rx_ns: int, t_start: float | None = None) -> None:
        """A received CAV feature message; ``t_start`` (perf_counter) is when its callback began
        (``validate_ms`` counts the conversion too)."""
        t0 = time.perf_counter() if t_start is None else t_start
        self.counts["features_received"] += 1
        # judged against the newest own scan stamp (replay time), or the stamp itself before any
        ref = self.latest_stamp if self.latest_stamp is not None else msg.stamp_ns
        try:
            out = self.validator.validate(msg, ref)
        except Exception as exc:  # noqa: BLE001 - belt and braces: never crash on input
            self.counts["validate_errors"] += 1
            self.on_error(f"validate: {exc!r}")
            return
        dt = (time.perf_counter() - t0) * 1e3
        if out is None:   # the claimed id is not an identity: never a key of any state
            self.counts["bytes_rejected"] += len(msg.data)
            self.on_reject(f"rejected feature: {self.validator.last_error}")
            return
        feat, mask = out
        sender, s = str(msg.sender_id), int(msg.stamp_ns)
        self.bytes_in[sender] += len(msg.data)
        if msg.sender_position is not None:   # back to the CARLA frame
            x, y = mirror_y(msg.sender_position)[:2]
            self.sender_xy[(sender, s)] = (float(x), float(y))
        mr = [int(v) for v in msg.missing_ranges]
        self.meta[(sender, s)] = {"validate_ms": dt, "bytes": len(msg.data), "t_rx_ns": t_rx_ns,
                                  "missing_bytes": sum(b - a for a, b in zip(mr[0::2], mr[1::2]))}
        res = self.gather.add_cav(s, sender, feat, mask, now_s=now_s)
        if res != "ok":
            self.counts[f"gather_{res}"] += 1
            if res != "duplicate":   # refused (late, dropped): no frame will book it
                self._forget(sender, s)
        else:
            self._prepare(s, lambda fz: self.ego.add_cav(fz, sender, feat, mask))

    def _forget(self, sender: str, stamp: int) -> None:
        self.meta.pop((sender, stamp), None)
        self.sender_xy.pop((sender, stamp), None)

    # ------------------------------------------------------------------ fusion + output
    def poll(self, now_s: float, publish) -> None:
        """Finish every frame ready at ``now_s`` and hand it to ``publish(EgoFrame)`` (the node:
        messages out, then :meth:`complete`); a failing frame is counted and logged."""
        for fr in self.gather.pop_ready(now_s=now_s):
            try:
                publish(self._fuse(fr))
            except Exception as exc:  # noqa: BLE001 - keep producing results for later scans
                self.counts["errors"] += 1
                self.on_error(f"frame {fr.stamp_ns}: {exc!r}")

    def in_range(self, fr: ReadyFrame) -> tuple[list, list]:
        """The range rule on a ready frame: (``[(id, feature, mask)]`` fused, ids left out)."""
        far = (math.inf, math.inf)   # a CAV whose pose never arrived is never in range
        poses = [(i, self.sender_xy.get((cid, fr.stamp_ns), far)) for i, (cid, _, _) in enumerate(fr.cavs)]
        kept = set(cavs_in_range(fr.ego["pose"], poses, self.max_cav, self.comm_range)[0])
        return ([c for i, c in enumerate(fr.cavs) if i in kept],
                [c[0] for i, c in enumerate(fr.cavs) if i not in kept])

    def _fuse(self, fr: ReadyFrame) -> EgoFrame:
        t0 = time.perf_counter()
        t_ready_ns = time.time_ns()
        cavs, out_of_range = self.in_range(fr)
        fz = self.fusing.pop(fr.stamp_ns, None) or self.ego.new_frame()
        if fz.ego is None:
            self.ego.set_ego(fz, fr.ego["feature"])
        for cid, feat, mask in cavs:
            if cid not in fz.cavs:
                self.ego.add_cav(fz, cid, feat, mask)
        det = self.ego.finish(fz, [c for c, _, _ in cavs])
        return EgoFrame(self.ego_id, fr, det, fz, out_of_range, t_ready_ns, (time.perf_counter() - t0) * 1e3)

    def complete(self, frame: EgoFrame, t_pub_ns: int, publish_ms: float) -> tuple[dict, dict]:
        """After the node published ``frame`` (detections at ``t_pub_ns``): book its timings and
        counters, run the ego-only control (off the critical path) and write its results record.
        Returns (timings in ms, per-CAV metadata) for the diagnostics."""
        fr = frame.ready
        self.frames += 1
        cav_meta = {c: self.meta.pop((c, fr.stamp_ns), {}) for c, _, _ in fr.cavs}
        for c, _, _ in fr.cavs:
            self.sender_xy.pop((c, fr.stamp_ns), None)
        # what frames closed without this node's booking left (evicted, ego-less): a bounded memory
        old = [k for k in self.meta if k[1] < fr.stamp_ns - KEEP_META_NS]
        for sender, stamp in old:
            self._forget(sender, stamp)
        timings = {**fr.ego["own"], "wait_ms": fr.wait_s * 1e3, **frame.det.timings, "detect_ms": frame.detect_ms,
                   "publish_ms": publish_ms, "scan_to_publish_ms": (t_pub_ns - fr.ego["t_rx_ns"]) / 1e6,
                   "validate_ms": sum(m.get("validate_ms", 0.0) for m in cav_meta.values())}
        for k, v in timings.items():
            self.timings[k].append(v)
        self.counts[f"frames_{fr.reason}"] += 1
        self.counts["cavs_fused"] += len(frame.det.fused_ids)
        if self.results is not None:
            self.results.write(json.dumps(self.record(frame, t_pub_ns, timings, cav_meta)) + "\n")
            self.results.flush()
        return timings, cav_meta

    def record(self, frame: EgoFrame, t_pub_ns: int, timings: dict, cav_meta: dict) -> dict:
        """The frame's results record (the supervisor's source): stamp, ids (fused, missing,
        out of range), the gatherer's reason, boxes at full precision and scores, wall-clock
        stamps, timings, per-CAV metadata and, with the control, the ego-only boxes and scores."""
        fr, det = frame.ready, frame.det
        rec = {"stamp_ns": fr.stamp_ns, "ego_id": self.ego_id, "fused_ids": frame.fused_ids,
               "missing_ids": list(fr.missing_ids), "out_of_range_ids": frame.out_of_range, "reason": fr.reason,
               "pred_boxes": [[float(v) for v in b] for b in det.boxes],
               "pred_scores": [float(v) for v in det.scores], "t_pub_ns": t_pub_ns,
               "t_scan_rx_ns": fr.ego["t_rx_ns"], "t_ready_ns": frame.t_ready_ns, "timings_ms": timings,
               "cavs": cav_meta}
        if self.ego_only_control:
            eb, es = self.ego.ego_only(frame.fusion)
            rec.update(ego_only_boxes=[[float(v) for v in b] for b in eb], ego_only_scores=[float(v) for v in es])
        return rec

    def diagnostics(self, frame: EgoFrame, timings: dict, cav_meta: dict) -> tuple[bool, str, list]:
        """The frame's diagnostic status: (warn, message, ``[(key, value)]``)."""
        rej = self.validator.counter.as_dict()
        missing = list(frame.ready.missing_ids)
        message = (f"frame {self.frames}: fused {frame.fused_ids}, missing {missing}, "
                   f"rejected {rej['rejected_total']}")
        values = [(f"latency_ms/{k}", f"{v:.3f}") for k, v in timings.items()]
        values.append(("cavs_fused", str(len(frame.det.fused_ids))))
        values += [(f"bytes_received/{c}", str(m.get("bytes", 0))) for c, m in cav_meta.items()]
        values.append(("security/mode", self.validator.mode))
        values += [(f"messages/{k}", str(v)) for k, v in rej.items()]
        values += [(f"gather/{k}", str(v)) for k, v in self.gather.stats.items()]
        return bool(missing or rej["rejected_total"]), message, values

    def stats(self) -> dict:
        """Counters for the status file (raw timings are in :attr:`timings`)."""
        return {"vehicle_id": self.ego_id, "frames": self.frames, **self.counts,
                "security": self.validator.mode, "signed": self.validator.signed,
                "messages": self.validator.counter.as_dict(), "gather": dict(self.gather.stats),
                "bytes_in": dict(self.bytes_in)}

    def close(self) -> None:
        """Stop the processor's workers and close the results file."""
        self.ego.close()
        if self.results is not None:
            self.results.close()
            self.results = None
