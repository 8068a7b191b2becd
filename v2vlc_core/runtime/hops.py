"""Where a frame's time goes: per-hop wall-clock marks of the graph's processes, and their join.

Each process on a CAV feature's path appends one JSON line per event to its own hop log
(``{"e": event, "topic": feature topic, "stamp": scan stamp ns, "t": wall clock ns}``): the CAV
node when its scan came (``scan_rx``), when its poses were in and it began (``compute_start``)
and when it published (``feature_pub``); the sending link when the feature reached it
(``link_rx``) and when its datagrams or sample were handed to the kernel (``link_sent``); the
receiving link when the message came out of reassembly or Zenoh (``link_in``) and when it was
republished (``link_pub``). The ego node's results already hold its own marks (its scan,
every CAV feature, ready, published), and the replays' timings the publish time of each scan.

All processes of a run share one wall clock (one machine, also with vehicles as hosts), so
:func:`hop_segments` can subtract marks of different processes: the run summary's
``hops_ms`` says, per segment, how long a frame's data spent there.
"""

from __future__ import annotations

import json
import threading
import time
from collections import defaultdict
from pathlib import Path

from .status import percentiles

#: the CAV feature's path, in order: (segment name, from mark, to mark). ``replay`` is the
#: replay's publish of the CAV's scan, ``ego_rx`` the ego node's receipt of the feature.
CAV_SEGMENTS = (
    ("scan_delivery", "replay", "scan_rx"),
    ("wait_poses", "scan_rx", "compute_start"),
    ("encode", "compute_start", "feature_pub"),
    ("to_link", "feature_pub", "link_rx"),
    ("send", "link_rx", "link_sent"),
    ("air", "link_sent", "link_in"),
    ("deliver", "link_in", "link_pub"),
    ("to_ego_node", "link_pub", "ego_rx"),
)
#: the ego's own path: its scan's replay publish -> the ego node's receipt -> frame ready
#: (its own feature computed and the CAVs gathered) -> detections published
EGO_SEGMENTS = (
    ("scan_delivery", "replay", "scan_rx"),
    ("own_and_gather", "scan_rx", "ready"),
    ("fuse_and_publish", "ready", "published"),
)


class HopLog:
    """One process's hop marks, appended as JSON lines (line-buffered; thread-safe: a link marks
    from its transport and worker threads). An empty path marks nothing."""

    def __init__(self, path: str):
        self.file = open(path, "a", buffering=1) if path else None   # noqa: SIM115 - closed in close()
        self.lock = threading.Lock()

    def mark(self, event: str, topic: str, stamp_ns: int | None, t_ns: int | None = None) -> None:
        """``event`` of the message on ``topic`` of scan ``stamp_ns`` at ``t_ns`` (default: now)."""
        if self.file is None or stamp_ns is None:
            return
        line = json.dumps({"e": event, "topic": topic, "stamp": int(stamp_ns),
                           "t": int(time.time_ns() if t_ns is None else t_ns)})
        with self.lock:
            if self.file is not None:
                self.file.write(line + "\n")

    def close(self) -> None:
        with self.lock:
            if self.file is not None:
                self.file.close()
                self.file = None


def read_marks(paths) -> dict[tuple[str, int], dict[str, int]]:
    """(topic, stamp) -> {event: earliest t} over the hop logs at ``paths`` (missing files and
    torn last lines are skipped: a killed process's log is still read)."""
    marks: dict[tuple[str, int], dict[str, int]] = defaultdict(dict)
    for p in paths:
        p = Path(p)
        if not p.exists():
            continue
        for line in p.read_text().splitlines():
            try:
                m = json.loads(line)
                key, event, t = (str(m["topic"]), int(m["stamp"])), str(m["e"]), int(m["t"])
            except (ValueError, KeyError, TypeError):
                continue
            prev = marks[key].get(event)
            marks[key][event] = t if prev is None else min(prev, t)
    return dict(marks)


def _spans(marks: dict[str, int], segments) -> dict[str, float]:
    return {name: (marks[b] - marks[a]) / 1e6 for name, a, b in segments if a in marks and b in marks}


def hop_segments(results: list[dict], replay_sent: dict[str, dict[int, int]], marks: dict,
                 feature_topic) -> dict:
    """Per-segment percentiles (ms) over the run's frames: ``{"ego": {segment: ...}, "cav":
    {segment: ...}}`` (``CAV_SEGMENTS``, ``EGO_SEGMENTS``; a segment appears when both of its
    marks exist for some frame). ``results``: the ego node's records; ``replay_sent``: vehicle ->
    stamp -> the replay's publish time of that vehicle's scan; ``marks``: :func:`read_marks`;
    ``feature_topic(cav_id)``: a CAV's feature topic."""
    ego_spans, cav_spans = defaultdict(list), defaultdict(list)
    for r in results:
        s = r["stamp_ns"]
        own = {"scan_rx": r.get("t_scan_rx_ns"), "ready": r.get("t_ready_ns"), "published": r.get("t_pub_ns")}
        own = {k: v for k, v in own.items() if v}
        if (t := replay_sent.get(str(r.get("ego_id")), {}).get(s)) is not None:
            own["replay"] = t
        for k, v in _spans(own, EGO_SEGMENTS).items():
            ego_spans[k].append(v)
        for cid, meta in (r.get("cavs") or {}).items():
            topic = feature_topic(cid)
            m = dict(marks.get((topic, s), {}))
            if meta.get("t_rx_ns"):
                m["ego_rx"] = int(meta["t_rx_ns"])
            if (t := replay_sent.get(str(cid), {}).get(s)) is not None:
                m["replay"] = t
            for k, v in _spans(m, CAV_SEGMENTS).items():
                cav_spans[k].append(v)
    order = lambda spans, segs: {n: percentiles(spans[n]) for n, _, _ in segs if spans.get(n)}  # noqa: E731
    return {"ego": order(ego_spans, EGO_SEGMENTS), "cav": order(cav_spans, CAV_SEGMENTS)}


def hops_line(hops: dict) -> str | None:
    """One line of the p50 of every segment, in path order; None when nothing was measured."""
    parts = []
    for side, label in (("cav", "CAV feature"), ("ego", "ego")):
        segs = hops.get(side) or {}
        if segs:
            parts.append(f"{label}: " + ", ".join(f"{k} {v['p50']:.0f}" for k, v in segs.items()))
    return ("where the time goes (p50 ms) - " + " | ".join(parts)) if parts else None
