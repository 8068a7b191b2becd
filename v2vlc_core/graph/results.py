"""What a scenario run produced: the ego's per-frame results joined with the replay's send times
and the ground truth (from the scene folder or from the bag alone), AP, the cooperation control,
latency percentiles, and the summary JSON with its printed lines.

The per-frame records are ``eval.evaluate.frames_to_json``'s plus the graph's fields (fused /
missing ids, timings, bytes received, the full-precision boxes).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..runtime.hops import hops_line
from ..runtime.status import percentiles
from ..topics import FEATURE, GROUND_TRUTH, vehicle_topic


class ResultsTail:
    """The ego's results file (JSON lines) read as it grows: each call parses only what was
    appended since the last one (the supervisor polls every 50 ms; re-parsing the whole file each
    time cost ~5 % of a CPU), and a line still being written waits for the next call. With
    ``keep=False`` only the new records of each call are returned and none is kept (a long run's
    supervisor does not grow with it; the summary reads the file again at the end)."""

    def __init__(self, path: Path, keep: bool = True):
        self.path = Path(path)
        self.keep = keep
        self.count = 0   # records read so far
        self._pos = 0
        self._records: list[dict] = []

    def read_new(self) -> list[dict]:
        """The complete records appended since the last call, in file order."""
        try:
            with open(self.path, "rb") as fh:
                fh.seek(self._pos)
                chunk = fh.read()
        except OSError:
            return []
        end = chunk.rfind(b"\n") + 1
        new = [json.loads(line) for line in chunk[:end].splitlines() if line.strip()]
        self._pos += end
        self.count += len(new)
        if self.keep:
            self._records.extend(new)
        return new

    def read(self) -> list[dict]:
        """Every complete record so far, in file order (``keep=True``)."""
        self.read_new()
        return self._records


def progress_line(record: dict, shown: int, n_frames: int) -> str:
    """The progress line of the ``shown``-th frame out of the ego."""
    return (f"frame {shown}/{n_frames}: {len(record['pred_boxes'])} boxes, fused {record['fused_ids']}"
            f", missing {record['missing_ids']}, {record['timings_ms']['scan_to_publish_ms']:.0f} ms")


# ---------------------------------------------------------------------------- ground truth

def gt_from_scene(scene_dir, timestamps: list[str], ego: int, cfg) -> dict:
    """frame index -> (gt_boxes (M,7), in-range cav ids) exactly as `v2vlc eval` builds them."""
    from ..eval.ap import filter_to_range
    from ..scenes.cooperative import build_cooperative_frame
    from ..scenes.opv2v import Scenario

    scen = Scenario(scene_dir)
    out = {}
    for i, ts in enumerate(timestamps):
        fr = build_cooperative_frame(scen, ts, max_cav=cfg.data.max_cav, comm_range=cfg.data.comm_range, ego_id=ego)
        gt = np.asarray(fr.gt_boxes, dtype=np.float32).reshape(-1, 7)
        out[i] = (filter_to_range(gt, cfg.data.eval_range), [int(c) for c in fr.cav_ids])
    return out


def gt_from_bag(bag, ego: int, cfg, n_frames: int) -> dict:
    """Cooperative ground truth from a scene bag alone: the in-range CAVs' boxes (each in its own
    LiDAR frame in the bag) moved into the ego frame, de-duplicated by actor id in CAV order, and
    cropped to the evaluation range - the rules of ``build_cooperative_frame`` + the dataset
    (``cavs_in_range``, ``range_mask``). Boxes are moved with ``transform_boxes``, so this equals
    the scene-folder path up to float round-off on flat scenes. ``bag`` is a ``SceneBag`` read
    whole or only described (``scenes.bag.open_scene_bag``): then its poses and boxes are streamed
    from the file (no point cloud is decoded or kept)."""
    from ..scenes.bag import GROUND_TRUTH_KINDS, iter_scene_frames

    if bag.frames:
        frames = ({c: bag.frames[(c, ts)] for c in bag.cav_ids if (c, ts) in bag.frames}
                  for ts in bag.timestamps)
    else:
        frames = iter_scene_frames(bag.path, kinds=GROUND_TRUTH_KINDS)
    index = {ts: i for i, ts in enumerate(bag.timestamps[:n_frames])}
    out = {}
    for frame in frames:
        ts = next(iter(frame.values())).timestamp
        if ts not in index:
            break
        out[index[ts]] = frame_ground_truth(frame, bag.cav_ids, ego, cfg)
    return out


def frame_ground_truth(frame: dict, cav_ids, ego: int, cfg) -> tuple:
    """(gt_boxes (M,7) in the ego frame cropped to the evaluation range, in-range ids ego first)
    of one bag frame ``{cav_id: BagFrame}`` (see :func:`gt_from_bag`)."""
    from ..eval.ap import filter_to_range
    from ..geometry.boxes import transform_boxes
    from ..geometry.poses import x1_to_x2
    from ..scenes.cooperative import cavs_in_range

    ego_pose = frame[ego].lidar_pose
    others = [(c, frame[c].lidar_pose) for c in cav_ids if c != ego]
    ids = [ego] + cavs_in_range(ego_pose, others, cfg.data.max_cav, cfg.data.comm_range)[0]
    merged: dict[int, np.ndarray] = {}
    for c in ids:
        fr = frame[c]
        boxes = transform_boxes(fr.gt_boxes, x1_to_x2(fr.lidar_pose, ego_pose))
        for b, oid in zip(boxes, fr.gt_ids):
            merged.setdefault(int(oid), b)   # same actor: the first CAV's label, as offline
    arr = np.asarray([merged[k] for k in sorted(merged)], dtype=np.float64).reshape(-1, 7)  # by actor id
    return filter_to_range(arr.astype(np.float32), cfg.data.eval_range), ids


def has_ground_truth(bag) -> bool:
    """Whether the bag carries ground-truth boxes (then the run reports AP)."""
    if bag.message_counts:
        return any(n > 0 for t, n in bag.message_counts.items() if t.endswith("/" + GROUND_TRUTH))
    return any(f.gt_boxes is not None for f in bag.frames.values())


def ground_truth(sc: Mapping, bag, ego: int, cfg, n_frames: int) -> dict:
    """frame index -> (gt_boxes, ids): from the scene folder when the run has one (the boxes of
    `v2vlc eval` exactly), else from the bag's own ground-truth messages."""
    if sc.get("scene"):
        return gt_from_scene(sc["scene"], bag.timestamps[:n_frames], ego, cfg)
    return gt_from_bag(bag, ego, cfg, n_frames)


# ---------------------------------------------------------------------------- frames

@dataclass
class RunFrames:
    """The ego's results as evaluation frames (``frames``, for AP) and the graph's extra fields
    of each (``extra``: ids, reason, timings with the end-to-end latency, bytes, full boxes)."""

    frames: list[dict] = field(default_factory=list)
    extra: list[dict] = field(default_factory=list)


def _cav_id(c: str):
    return int(c) if c.lstrip("-").isdigit() else c


def join_frames(results: list[dict], bag, ego: int, gts: dict, sent: dict, pass_frames: int = 0) -> RunFrames:
    """Each ego result with its frame's timestamp (from its scan stamp), ground truth and the
    replay's publish time of that scan (``sent``: stamp -> replay timing record). A looped replay
    (``pass_frames`` frames a pass, re-stamped one period after the last) gives stamps past the
    bag: frame ``k * pass_frames + i`` is the bag's frame ``i``."""
    t0 = int(bag.metadata["v2vlc_scene"]["t0_ns"])
    period = int(bag.metadata["v2vlc_scene"]["period_ns"])
    out = RunFrames()
    for r in results:
        idx = (r["stamp_ns"] - t0) // period
        idx = idx % pass_frames if pass_frames else idx
        gt = gts.get(idx, (np.zeros((0, 7)), []))[0]
        e2e = (r["t_pub_ns"] - sent[r["stamp_ns"]]["t_pub_ns"]) / 1e6 if r["stamp_ns"] in sent else None
        out.frames.append({"scenario": bag.name, "timestamp": bag.timestamps[idx], "ego_id": ego,
                           "cav_ids": [_cav_id(c) for c in r["fused_ids"]],
                           "pred_boxes": np.asarray(r["pred_boxes"], dtype=np.float64).reshape(-1, 7),
                           "pred_scores": np.asarray(r["pred_scores"], dtype=np.float64),
                           "gt_boxes": np.asarray(gt, dtype=np.float64).reshape(-1, 7)})
        out.extra.append({"stamp_ns": r["stamp_ns"], "fused_ids": r["fused_ids"], "missing_ids": r["missing_ids"],
                          "out_of_range_ids": r.get("out_of_range_ids", []), "reason": r["reason"],
                          "timings_ms": {**r["timings_ms"], "end_to_end_ms": e2e},
                          "bytes_received": {c: m.get("bytes", 0) for c, m in r.get("cavs", {}).items()},
                          "pred_boxes_full": r["pred_boxes"], "pred_scores_full": r["pred_scores"]})
    return out


def cooperation_control(frames: list[dict], results: list[dict]) -> dict | None:
    """The cooperation control through the graph: AP of the ego node's own ego-only output per
    frame and the paired-bootstrap gain of the fused output over it (None without ego-only
    outputs)."""
    if not all("ego_only_boxes" in r for r in results):
        return None
    from ..eval.bootstrap import bootstrap_ap_difference
    from ..eval.evaluate import summarise

    alone = [{**f, "pred_boxes": np.asarray(r["ego_only_boxes"], dtype=np.float64).reshape(-1, 7),
              "pred_scores": np.asarray(r["ego_only_scores"], dtype=np.float64)} for f, r in zip(frames, results)]
    diff = bootstrap_ap_difference(frames, alone)
    return {"ap_ego_only": summarise(alone),
            "cooperation_gain": {k: diff[k] for k in ("ap_30", "ap_50", "ap_70")},
            "definition": "AP(fused) - AP(the same model on the ego alone, same frames); 95 % "
                          "paired bootstrap over the frames"}


def latency(extra: list[dict]) -> tuple[dict, dict]:
    """(per-stage percentiles of every timing any frame has, end-to-end percentiles)."""
    stages = sorted({k for e in extra for k in e["timings_ms"]})
    per_stage = {k: percentiles([e["timings_ms"][k] for e in extra if e["timings_ms"].get(k) is not None])
                 for k in stages}
    e2e = [e["timings_ms"]["end_to_end_ms"] for e in extra if e["timings_ms"]["end_to_end_ms"] is not None]
    return per_stage, percentiles(e2e)


def run_hops(plan, results: list[dict], sent: dict) -> dict:
    """Where the frames' time went (``runtime.hops.hop_segments``): the nodes' hop marks joined
    with the ego's records and the replays' publish times (a CAV without its own replay - one
    host - was published by the ego's replay, at the ego's time)."""
    from ..runtime.hops import hop_segments, read_marks
    from .plan import read_json

    ego_sent = {s: d["t_pub_ns"] for s, d in sent.items()}
    replay_sent = {plan.ego: ego_sent}
    for c in plan.cavs:
        own = read_json(plan.vehicle_replay_timings(c))
        replay_sent[c] = {d["stamp_ns"]: d["t_pub_ns"] for d in own} if own else ego_sent
    return hop_segments(results, replay_sent, read_marks(plan.hop_logs().values()),
                        lambda c: vehicle_topic(str(c), FEATURE))


def offline_control(sc: Mapping, frames: list[dict], pass_frames: int) -> dict | None:
    """The run's frames offline: the same checkpoint on the scene folder with the scenario's
    channel (mode, p, packet keys; the loss the radio applied in the kernel is the packet
    channel's ``per``) and codec, in one process (``eval.evaluate.evaluate_checkpoint``); its AP
    and the paired-bootstrap difference graph - offline over the frames both have (a looped
    run: its first pass). None without a scene folder or when the frames do not pair."""
    from ..channel.spec import FEATURE_MODES, PACKET, ChannelSpec
    from ..eval.bootstrap import bootstrap_ap_difference
    from ..eval.evaluate import evaluate_checkpoint

    if not sc.get("scene") or sc.get("ego") is not None or not frames:   # offline: the scene's own ego
        return None
    ch = {k: v for k, v in sc["channel"].items() if k not in ("bandwidth_mbps", "delay_ms", "max_backlog_s")}
    mode = ch.get("mode", "ideal")
    packet = ChannelSpec.from_values(ch, "channel") if mode == PACKET else None
    p = ch.get("p") if mode in FEATURE_MODES else None
    rec, off = evaluate_checkpoint(sc["checkpoint"], sc["scene"], channel=mode, p=p, progress=False,
                                   codec=sc.get("codec", "raw"), packet=packet,
                                   max_frames=pass_frames or 0)
    first = {f["timestamp"]: f for f in frames[:len(off)]}
    if sorted(first) != sorted(f["timestamp"] for f in off):
        return None
    graph = [first[f["timestamp"]] for f in off]
    diff = bootstrap_ap_difference(graph, off)
    return {"ap": {k: rec[k] for k in ("ap_30", "ap_50", "ap_70")}, "channel": ch, "codec": sc.get("codec", "raw"),
            "frames": len(off), "graph_minus_offline": {k: diff[k] for k in ("ap_30", "ap_50", "ap_70")},
            "definition": "AP(the graph's frames) - AP(the same frames offline, same checkpoint, channel and "
                          "codec; the channel's own draws); 95 % paired bootstrap over the frames"}


# ---------------------------------------------------------------------------- summary

def summarise_run(sc: Mapping, plan, bag, results: list[dict], codes: dict, t_run: float,
                  exits: list = (), cfg=None) -> dict:
    """The summary JSON of a run (see the module doc): AP when the bag has ground truth, the
    cooperation control when the ego wrote its ego-only outputs, latency, every node's last
    status and link stats, exit codes, the processes that exited during the run (``exits``:
    ``processes.Exit``; ``ended_by`` the one that ended it) and the per-frame records. ``cfg``:
    the checkpoint's config when the caller has it already."""
    from ..checkpoint import read_checkpoint
    from ..eval.evaluate import frames_to_json, summarise
    from .plan import read_json

    cfg = cfg if cfg is not None else read_checkpoint(sc["checkpoint"])["config_obj"]
    sent = {d["stamp_ns"]: d for d in (read_json(plan.replay_timings) or [])}
    hops = run_hops(plan, results, sent)
    have_gt = has_ground_truth(bag)
    gts = ground_truth(sc, bag, int(plan.ego), cfg, plan.pass_frames) if have_gt else {}
    run = join_frames(results, bag, int(plan.ego), gts, sent, plan.pass_frames)
    dump = frames_to_json(run.frames)
    for d, e in zip(dump, run.extra):
        d.update(e)
    ap = summarise(run.frames) if (run.frames and have_gt) else None
    coop = cooperation_control(run.frames, results) if ap else None
    offline = offline_control(sc, run.frames, plan.pass_frames) if ap and sc.get("offline_control") else None
    per_stage, e2e = latency(run.extra)
    return {"scenario": sc["name"], "bag": sc["bag"], "checkpoint": sc["checkpoint"],
            "method": cfg.name, "channel": sc["channel"], "strict": sc["strict"],
            "deadline_s": sc["deadline_s"], "ego_id": plan.ego, "cav_ids": plan.cavs,
            "domains": plan.domains, "frames_expected": plan.n_frames, "loop": plan.loop,
            "frames_out": len(run.frames),
            "ap": ap, **(coop or {}), **({"offline_control": offline} if offline else {}), "latency_ms": per_stage, "end_to_end_ms": e2e, "hops_ms": hops,
            "run_s": round(t_run, 3),
            "record": sc["record"], "nodes": {name: read_json(p) for name, p in plan.node_status().items()},
            "links": {v: read_json(p) for v, p in plan.link_stats().items()}, "exit_codes": codes,
            "process_exits": [e.as_dict() for e in exits],
            "ended_by": next((e.process for e in exits if e.action == "end_run"), None), "frames": dump}


def write_summary(summary: dict, path) -> None:
    """The summary as indented JSON (the folder is made if needed)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(summary, indent=1) + "\n")


def summary_lines(summary: dict, json_path) -> list[str]:
    """The progress lines that end a run: AP, the cooperation gain, the latency, the outputs."""
    lines = []
    ap = summary["ap"]
    if ap:
        lines.append(f"AP@0.3 {ap['ap_30']:.4f}  AP@0.5 {ap['ap_50']:.4f}  AP@0.7 {ap['ap_70']:.4f} "
                     f"({summary['frames_out']} frames)")
    if "cooperation_gain" in summary:
        g5, g7, e = (summary["cooperation_gain"]["ap_50"], summary["cooperation_gain"]["ap_70"],
                     summary["ap_ego_only"])
        lines.append(f"same model, ego only: AP@0.5 {e['ap_50']:.4f}  AP@0.7 {e['ap_70']:.4f}; cooperation gain "
                     f"AP@0.5 {g5['value']:+.4f} [{g5['lo']:+.4f}, {g5['hi']:+.4f}], AP@0.7 {g7['value']:+.4f} "
                     f"[{g7['lo']:+.4f}, {g7['hi']:+.4f}]")
    if (off := summary.get("offline_control")) is not None:
        d5, d7 = off["graph_minus_offline"]["ap_50"], off["graph_minus_offline"]["ap_70"]
        lines.append(f"the same {off['frames']} frames offline (same channel and codec): AP@0.5 {off['ap']['ap_50']:.4f}  "
                     f"AP@0.7 {off['ap']['ap_70']:.4f}; graph - offline AP@0.5 {d5['value']:+.4f} "
                     f"[{d5['lo']:+.4f}, {d5['hi']:+.4f}], AP@0.7 {d7['value']:+.4f} [{d7['lo']:+.4f}, {d7['hi']:+.4f}]")
    e2e = summary["end_to_end_ms"]
    if e2e["n"]:
        lines.append(f"end-to-end latency p50 {e2e['p50']:.1f} ms, p99 {e2e['p99']:.1f} ms")
    if (line := hops_line(summary.get("hops_ms") or {})) is not None:
        lines.append(line)
    lines.append(f"wrote {json_path} and {summary['record']}")
    return lines
