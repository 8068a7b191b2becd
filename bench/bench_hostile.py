"""Hostile traffic against the running graph (`v2vlc bench hostile`): >= 10,000 hostile messages of
every class at >= 10x the genuine feature rate, and what the graph does with them.

    v2vlc bench hostile [--messages 10000] [--ratio 15] [--vehicles 3] [--frames 20] [--rate 0.3]
        [--deadline-s 0.5] [--json out.json] [--out WORKDIR]

Steps: (1) a seeded twin scene (``--vehicles``, ``--frames``, seed 7) as a scene bag, a keyring for
its vehicles (``v2vlc keys make``: every CAV signs, the ego verifies) and an attacker's own keys;
(2) ``v2vlc up``'s supervisor on it, looped so the run lasts the attack, non-strict with
``--deadline-s``, ideal channel; (3) once the ego has published its first frame, an attacker
(this script with ``--peer``, a separate ROS process) joins the ego's ROS domain and the ego
link's Zenoh listener. It captures the genuine features the ego receives and, for every genuine
feature, sends ``--ratio`` hostile messages round robin over :data:`CLASSES`, spread in time,
until ``--messages`` are out: spoofs of the CAVs' ids (unsigned; signed with another key), seq
poisoning (spoofs with the seqs the CAV will use next), replays of captured features, values
NaN / 3e38, zlib bombs and bad int8 parameters signed with the CAV's own (stolen) key, oversized
payloads, wrong shapes / dtypes / codecs / egos, stale and future stamps, unknown and 64 KB sender
ids, and over Zenoh malformed CDR, bad attachments, sender mismatches and spoofs (the CAVs take
turns as the claimed sender); (4) meanwhile
the ego node's RSS every second.

Reported (and the issue's targets): crashes (process exits during the run, non-zero exit codes);
scans answered (one ego output per scan) and within ``--deadline-s`` + ``--slack-s`` (the fusion
after the deadline); the share of frames in which every in-range CAV was fused (``missing_ids``
empty; target >= 95 %); hostile messages counted by reason (the ego's ``rejected_<reason>``, the
ego link's ``rejected`` and inbox overflow) against those sent (target: all counted), and per
counter (a message with two faults, e.g. a forged spoof that is also stale, lands in the first
check's);
the flood ratio (hostile / genuine messages while the attack ran; >= 10); ego RSS growth from the
attack's start to the replay's end (< 10 %); the ego's status file size (bounded whatever the
sender ids). Needs the ROS environment (this script sets it up).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
DEFAULT_CKPT = ROOT / "v2vlc_core" / "checkpoints" / "cpu_rt_v2vam_lcrn__lossy.pt"

#: hostile class -> (where it is sent, the counter it must land in: "ego/<reason>" or "link/<reason>")
CLASSES = {
    "spoof_unsigned": ("dds", "ego/unsigned"),
    "spoof_forged": ("dds", "ego/bad_signature"),
    "seq_poison_forged": ("dds", "ego/bad_signature"),
    "seq_poison_unsigned": ("dds", "ego/unsigned"),
    "replay": ("dds", "ego/duplicate_seq"),
    "insider_nan": ("dds", "ego/nan_or_inf"),
    "insider_huge_values": ("dds", "ego/out_of_range"),
    "insider_zlib_bomb": ("dds", "ego/wrong_size"),
    "insider_bad_int8": ("dds", "ego/bad_codec"),
    "oversize": ("dds", "ego/wrong_size"),
    "wrong_shape": ("dds", "ego/wrong_shape"),
    "wrong_dtype": ("dds", "ego/wrong_dtype"),
    "bad_codec": ("dds", "ego/bad_codec"),
    "wrong_ego": ("dds", "ego/wrong_ego"),
    "stale_stamp": ("dds", "ego/stale_stamp"),
    "future_stamp": ("dds", "ego/future_stamp"),
    "unknown_sender": ("dds", "ego/unknown_sender"),
    "long_sender_id": ("dds", "ego/unknown_sender"),
    "bad_cdr": ("zenoh", "link/malformed"),
    "bad_attachment": ("zenoh", "link/bad_attachment"),
    "sender_mismatch": ("zenoh", "link/sender_mismatch"),
    "zenoh_spoof": ("zenoh", "ego/unsigned"),
}
HOSTILE_FRAME = "hostile"   # header.frame_id of every crafted message (replays are exact copies)


# ---------------------------------------------------------------------------- the attacker (ROS process)

def _craft(cls: str, t, ctx: dict):
    """The FeatureMap of hostile class ``cls`` built on captured genuine message ``t``."""
    import numpy as np
    from v2vlc_msgs.msg import FeatureMap
    from v2vlc_ros.convert import feature_fields

    from v2vlc_core.scenes.bag import PERIOD_NS

    m = FeatureMap()
    stamp = t.header.stamp.sec * 10**9 + t.header.stamp.nanosec + PERIOD_NS   # the frame to come
    n = int(np.prod(t.shape))
    m.header.frame_id, m.sender_id, m.ego_id, m.seq, m.epoch = HOSTILE_FRAME, t.sender_id, t.ego_id, ctx["i"], t.epoch
    m.dtype, m.shape, m.codec, m.codec_params, m.sender_pose = "float32", list(t.shape), "fp16", '{"codec": "fp16"}', \
        t.sender_pose
    m.data = ctx["plausible"][:2 * n]
    signer = None
    if cls.startswith("seq_poison"):
        m.seq = t.seq + 1 + ctx["i"] % 64
        signer = ctx["attacker"] if cls.endswith("forged") else None
    elif cls == "spoof_forged":
        signer = ctx["attacker"]
    elif cls.startswith("insider"):   # signed with the claimed sender's own (stolen) key
        m.epoch, signer = ctx["insider_epoch"], ctx["insider"][t.sender_id]
        if cls == "insider_nan":
            m.data = ctx["nan"][:2 * n]
        elif cls == "insider_huge_values":
            m.codec, m.codec_params, m.data = "raw", "{}", ctx["huge"][:4 * n]
        elif cls == "insider_zlib_bomb":
            m.codec, m.codec_params, m.data = "zlib+raw", "{}", ctx["bomb"]
        else:
            m.codec, m.codec_params, m.data = "int8", '{"scale": -1.0, "offset": 0.0}', ctx["plausible"][:n]
    elif cls == "oversize":
        m.data = ctx["oversize"]
    elif cls == "wrong_shape":
        m.shape = [int(t.shape[0]), int(t.shape[1]), int(t.shape[2]) + 1]
    elif cls == "wrong_dtype":
        m.dtype = "float64"
    elif cls == "bad_codec":
        m.codec = "jpeg"
    elif cls == "wrong_ego":
        m.ego_id = "4242"
    elif cls in ("stale_stamp", "future_stamp"):
        stamp += (-10 if cls == "stale_stamp" else 10) * 10**9
    elif cls == "unknown_sender":
        m.sender_id = f"spoof{ctx['i']}"
    elif cls == "long_sender_id":
        m.sender_id = "9" * 65536
    m.header.stamp.sec, m.header.stamp.nanosec = stamp // 10**9, stamp % 10**9
    if signer is not None:
        m.chunk_digests, m.signature = signer.sign(feature_fields(m))
    return m


def _zenoh_sample(cls: str, t, ctx: dict) -> tuple[str, bytes, bytes]:
    """(key, payload, attachment) of a Zenoh hostile class aimed at the ego link's receive side."""
    import numpy as np
    from rclpy.serialization import serialize_message

    from v2vlc_core.link.pipeline import make_attachment, topic_to_key
    from v2vlc_core.msg_types import FEATURE_MAP
    from v2vlc_core.topics import FEATURE, vehicle_topic

    key = topic_to_key(ctx["prefix"], t.sender_id, vehicle_topic(t.sender_id, FEATURE))
    att = make_attachment(FEATURE_MAP, 10**6 + ctx["i"], time.time_ns(), t.sender_id)
    if cls == "bad_cdr":
        return key, np.random.default_rng(ctx["i"]).bytes(64 + ctx["i"] % 512), att
    spoof = _craft("spoof_unsigned", t, ctx)
    if cls == "bad_attachment":
        return key, serialize_message(spoof), b"[" * 64
    if cls == "sender_mismatch":
        spoof.sender_id = "4242"
    return key, serialize_message(spoof), att


def _zenoh_publisher(session, key: str, ctx: dict):
    """Reliable, blocking (as the links' own): a sample Zenoh dropped on the way would be lost
    for the count, not rejected."""
    import zenoh

    pubs = ctx.setdefault("zenoh_pubs", {})
    if key not in pubs:
        pubs[key] = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                              reliability=zenoh.Reliability.RELIABLE)
    return pubs[key]


def _peer_context(cfg: dict) -> dict:
    """The attacker's material: keys, payload templates."""
    import zlib

    import numpy as np

    from v2vlc_core.channel.codec import zlib_bound
    from v2vlc_core.security import Signer, new_epoch

    n = int(np.prod(cfg["shape"]))
    rng = np.random.default_rng(7)
    nan = rng.uniform(0, 4, n).astype("<f2")
    nan[:: 97] = np.nan
    bomb = zlib.compressobj(9)
    bomb = b"".join(bomb.compress(bytes(1 << 20)) for _ in range(64)) + bomb.flush()
    return {"i": 0, "prefix": cfg["key_prefix"], "attacker": Signer.from_file(cfg["attacker_key"]),
            "insider": {c: Signer.from_file(k) for c, k in cfg["insider_keys"].items()}, "insider_epoch": new_epoch(),
            "plausible": rng.uniform(0, 4, n).astype("<f2").tobytes(), "nan": nan.tobytes(),
            "huge": np.full(n, 3e38, "<f4").tobytes(), "bomb": bomb[:zlib_bound(4 * n)],
            "oversize": bytes(cfg["oversize_bytes"])}


def _write_atomic(path: str, doc: dict) -> None:
    tmp = f"{path}.tmp"
    with open(tmp, "w") as f:
        json.dump(doc, f)
    os.replace(tmp, path)


def peer_main(cfg_path: str) -> int:
    """The attacker: see the module docstring. Writes its counts to ``cfg["out"]`` every second
    and at the end (SIGINT / SIGTERM, or ``cfg["messages"]`` sent and ``cfg["linger_s"]`` over)."""
    import rclpy
    import zenoh
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from v2vlc_msgs.msg import FeatureMap

    from v2vlc_core.topics import FEATURE, vehicle_topic

    cfg = json.loads(Path(cfg_path).read_text())
    ctx = _peer_context(cfg)
    rclpy.init()
    node = Node("hostile_peer")
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    pubs = {c: node.create_publisher(FeatureMap, vehicle_topic(c, FEATURE), qos) for c in cfg["cavs"]}
    genuine: dict = {}   # (sender, epoch, seq) -> message, the CAVs' own features the ego received
    latest: dict = {}

    def capture(m):
        if m.header.frame_id != HOSTILE_FRAME and (m.sender_id, m.epoch, m.seq) not in genuine:
            genuine[(m.sender_id, m.epoch, m.seq)] = None
            latest[m.sender_id] = m

    for c in cfg["cavs"]:
        node.create_subscription(FeatureMap, vehicle_topic(c, FEATURE), capture, qos)
    zconf = zenoh.Config()
    zconf.insert_json5("mode", '"peer"')
    zconf.insert_json5("connect/endpoints", json.dumps([cfg["zenoh_connect"]]))
    zconf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(zconf)
    stop = []
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.append(1))
    sent = {c: 0 for c in CLASSES}
    report = {"sent": sent, "genuine_during_attack": 0, "t_first_s": None, "t_last_s": None,
              "matched": _wait_matched(node, session, pubs, cfg["match_timeout_s"])}
    _attack(node, session, pubs, genuine, latest, ctx, cfg, sent, report, stop)
    _write_atomic(cfg["out"], report)
    session.close()
    node.destroy_node()
    rclpy.shutdown()
    return 0


def _wait_matched(node, session, pubs, timeout_s: float) -> bool:
    """Until the ego's subscriptions have matched our publishers (ours and the ego's: 2 each) and
    the Zenoh session reaches the link: what is sent before would be lost, not rejected."""
    import rclpy

    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if all(p.get_subscription_count() >= 2 for p in pubs.values()) and list(session.info.peers_zid()):
            break
        rclpy.spin_once(node, timeout_sec=0.05)
    else:
        return False
    t = time.monotonic() + 1.0   # discovery settles (both directions)
    while time.monotonic() < t:
        rclpy.spin_once(node, timeout_sec=0.05)
    return True


def _attack(node, session, pubs, genuine, latest, ctx, cfg, sent, report, stop) -> None:
    """Send ``ratio`` hostile messages per genuine feature captured, round robin over the classes
    and spread over the genuine period, until ``messages`` are out (or stopped)."""
    import rclpy

    names, start_genuine, t0 = list(CLASSES), None, time.monotonic()
    last_write, done_at = 0.0, None
    while not stop:
        now = time.monotonic()
        if done_at is not None and now - done_at > cfg["linger_s"]:
            break
        total = sum(sent.values())
        if latest and start_genuine is None:
            start_genuine, report["t_first_s"] = len(genuine) - 1, time.time()
        due = 0 if start_genuine is None else cfg["ratio"] * (len(genuine) - start_genuine)
        if start_genuine is not None and total < min(due, cfg["messages"]):
            cls = names[total % len(names)]
            t = latest[sorted(latest)[total // len(names) % len(latest)]]   # each class against every CAV
            if cls == "replay":
                pubs[t.sender_id].publish(t)
            elif CLASSES[cls][0] == "zenoh":
                key, payload, att = _zenoh_sample(cls, t, ctx)
                _zenoh_publisher(session, key, ctx).put(payload, attachment=att)
            else:
                m = _craft(cls, t, ctx)
                pubs[t.sender_id].publish(m)
            sent[cls] += 1
            ctx["i"] += 1
            report["t_last_s"] = time.time()
            if sum(sent.values()) >= cfg["messages"]:
                done_at = time.monotonic()
                report["genuine_during_attack"] = len(genuine) - start_genuine
        period = (now - t0) / max(1, len(genuine)) if genuine else 0.05
        rclpy.spin_once(node, timeout_sec=min(0.02, period / max(1, cfg["ratio"])))
        if now - last_write > 1.0:
            if done_at is None and start_genuine is not None:
                report["genuine_during_attack"] = len(genuine) - start_genuine
            _write_atomic(cfg["out"], report)
            last_write = now


# ---------------------------------------------------------------------------- the bench (venv process)

def make_world(work: Path, vehicles: int, frames: int, beams: int | None) -> dict:
    """A seeded twin scene bag, the scenario's keys and the attacker's own keys."""
    from v2vlc_core.cli.main import main as cli
    from v2vlc_core.scenes.bag import open_scene_bag, scene_to_bag
    from v2vlc_core.security import make_keys

    args = ["scenes", "generate", "--out", str(work / "scn"), "--split", "test", "--scenes", "1", "--frames",
            str(frames), "--cavs", str(vehicles), "--seed", "7"]
    if beams:
        args += ["--beams", str(beams), "--azimuth-resolution", "0.8"]
    if cli(args) != 0:
        raise SystemExit("bench hostile: scene generation failed")
    scene = next(p for p in sorted((work / "scn" / "test").iterdir()) if p.is_dir())
    bag = Path(scene_to_bag(scene, work / "scene.mcap")["path"])
    b = open_scene_bag(bag)
    cavs = [str(c) for c in b.cav_ids if str(c) != str(b.ego_id)]
    make_keys(work / "keys", [str(b.ego_id), *cavs])
    make_keys(work / "attacker", cavs)
    return {"bag": bag, "ego": str(b.ego_id), "cavs": cavs, "pass_frames": len(b.timestamps)}


def scenario(world: dict, args, work: Path) -> dict:
    """The resolved scenario: signed, non-strict with the deadline, looped to last the attack."""
    from v2vlc_core.cli.up import load_scenario
    from v2vlc_core.graph.plan import free_port

    per_frame = args.ratio * len(world["cavs"])
    warmup = args.warmup_s * args.rate * 10   # the attacker's start-up and discovery, in frames
    loop = max(1, math.ceil((args.messages / per_frame * 1.2 + warmup) / world["pass_frames"]))
    pid = os.getpid()
    base = 40 + (pid * 7) % (55 - len(world["cavs"]))
    yml = work / "hostile.yaml"
    yml.write_text(json.dumps({"name": "hostile", "bag": str(world["bag"]), "checkpoint": str(args.checkpoint),
                               "channel": {"mode": "ideal"}, "strict": False, "deadline_s": args.deadline_s,
                               "give_up_s": 10.0, "rate": args.rate, "threads": 1, "keys": str(work / "keys"),
                               "domains": [base + i for i in range(len(world["cavs"]) + 1)],
                               "zenoh_port": free_port()}))
    sc = load_scenario(yml)
    out = work / "graph"
    out.mkdir(parents=True, exist_ok=True)
    sc.update(json=str(out / "result.json"), record=str(out / "ego.mcap"), out_dir=str(out), progress=args.progress,
              loop=loop)
    (out / "scenario.resolved.json").write_text(json.dumps(sc))
    return sc


def start_peer(world: dict, sc: dict, args, work: Path) -> subprocess.Popen:
    """The attacker process in the ego's ROS domain, connected to the ego link's Zenoh listener."""
    from v2vlc_core import rosenv
    from v2vlc_core.graph.params import LinkParams
    from v2vlc_core.graph.plan import make_plan
    from v2vlc_core.security import private_key_path

    plan = make_plan(sc, [world["ego"], *world["cavs"]], world["ego"], world["pass_frames"])
    shape = _feature_shape(args.checkpoint)
    cav = world["cavs"][0]
    cfg = {"cavs": world["cavs"], "ratio": args.ratio, "messages": args.messages, "shape": shape,
           "key_prefix": LinkParams.key_prefix, "zenoh_connect": f"tcp/127.0.0.1:{plan.port}",
           "attacker_key": str(private_key_path(work / "attacker", cav)),
           "insider_keys": {c: str(private_key_path(work / "keys", c)) for c in world["cavs"]},
           "oversize_bytes": args.oversize_bytes,
           "linger_s": 2.0, "match_timeout_s": 30.0, "out": str(work / "peer.json")}
    (work / "peer.cfg.json").write_text(json.dumps(cfg))
    env = rosenv.ros_env(domain_id=plan.domains[world["ego"]])
    log = open(work / "peer.log", "w")
    return subprocess.Popen([str(rosenv.find_layout().python), str(Path(__file__).resolve()), "--peer",
                             str(work / "peer.cfg.json")], env=env, stdout=log, stderr=subprocess.STDOUT)


def _feature_shape(ckpt) -> list[int]:
    from v2vlc_core.checkpoint import read_checkpoint

    return [int(s) for s in read_checkpoint(ckpt)["config_obj"].feature_shape]


def _pids(out: Path) -> dict:
    try:
        return json.loads((out / "pids.json").read_text())
    except (OSError, ValueError):
        return {}


def _ego_pid(out: Path, ego: str) -> int | None:
    return _pids(out).get(f"ego_node_{ego}")


def run_graph(world: dict, sc: dict, args, work: Path) -> tuple[int, dict, list]:
    """The supervisor, the attacker once the first frame is out, the ego's RSS every second.
    Returns (supervisor exit code, attacker report, [(t, ego RSS MB, attacking)])."""
    from soak import rss_mb

    from v2vlc_core import rosenv

    out = Path(sc["out_dir"])
    sup = subprocess.Popen(rosenv.ros_python_cmd("v2vlc_core.graph.supervisor", ["--resolved",
                           str(out / "scenario.resolved.json")]), env=rosenv.ros_env(),
                           stdout=None if args.progress else subprocess.DEVNULL)
    peer, rss = None, []
    try:
        while sup.poll() is None:
            # once the replay runs (the graph connected without us: our publishers must not
            # satisfy the ego's readiness in the link's place)
            if peer is None and _pids(out).get("bag_replay"):
                peer = start_peer(world, sc, args, work)
            pid = _ego_pid(out, world["ego"])
            mb = rss_mb(pid) if pid else None
            if mb is not None:
                rss.append((time.monotonic(), mb, peer is not None and peer.poll() is None))
            time.sleep(1.0)
    finally:
        if peer is not None and peer.poll() is None:
            peer.send_signal(signal.SIGINT)
            try:
                peer.wait(timeout=20)
            except subprocess.TimeoutExpired:
                peer.kill()
    report = json.loads((work / "peer.json").read_text()) if (work / "peer.json").is_file() else {}
    if not report.get("matched", False):
        print(f"[hostile] WARNING: the attacker did not reach the ego / link in time; see {work / 'peer.log'}")
    return sup.returncode, report, rss


def counted_by_reason(res: dict) -> dict:
    """What the graph counted: ``ego/<reason>`` (the ego node's rejections), ``link/<reason>`` (the
    ego link's), ``link/queue_overflow`` (its inbox drops)."""
    m = res["nodes"]["ego_node"]["messages"]
    link = res["links"][str(res["ego_id"])]
    out = {f"ego/{k[len('rejected_'):]}": v for k, v in m.items() if k.startswith("rejected_") and k != "rejected_total"}
    out.update({f"link/{k}": v for k, v in link["rejected"].items()})
    out["link/queue_overflow"] = link["queue_overflow"]
    return {k: v for k, v in out.items() if v}


def rss_growth(rss: list) -> dict:
    """Ego RSS at the attack's start (median of its first 3 samples) and at the end of the run
    (median of the last 3), and the growth between."""
    import statistics

    attack = [i for i, (_, _, on) in enumerate(rss) if on]
    if not attack:
        return {"growth_pct": None}
    start = statistics.median(mb for _, mb, _ in rss[attack[0]:attack[0] + 3])
    end = statistics.median(mb for _, mb, _ in rss[-3:])
    t0 = rss[attack[0]][0]
    return {"rss_attack_start_mb": round(start, 1), "rss_end_mb": round(end, 1),
            "rss_peak_mb": round(max(mb for _, mb, _ in rss), 1), "growth_pct": round(100 * (end - start) / start, 2),
            # (seconds since the attack began, MB), every 5th sample: a step (warm-up) or a slope (growth)
            "series": [[round(t - t0, 1), round(mb, 1)] for t, mb, _ in rss[attack[0]::5]]}


def analyse(res: dict, peer: dict, rss: list, records: list, args, rc: int) -> dict:
    """The report: crashes, scans answered, genuine fusion, hostile messages counted, RSS, targets."""
    sent = peer.get("sent", {})
    expected: dict = {}
    for cls, n in sent.items():
        expected[CLASSES[cls][1]] = expected.get(CLASSES[cls][1], 0) + n
    counted = counted_by_reason(res)
    t0, t1 = peer.get("t_first_s") or 0, (peer.get("t_last_s") or 0) + 1.0
    during = [r for r in records if t0 * 1e9 <= r["t_pub_ns"] <= t1 * 1e9]
    limit_ms = 1000 * (args.deadline_s + args.slack_s)
    in_time = sum(1 for r in records if r["timings_ms"]["scan_to_publish_ms"] <= limit_ms)
    fused = sum(1 for r in records if not r["missing_ids"])
    fused_during = sum(1 for r in during if not r["missing_ids"])
    genuine = peer.get("genuine_during_attack", 0)
    total = sum(sent.values())
    # per counter: sent for it - counted there (a message with two faults may land in the other's)
    per_reason = {k: expected.get(k, 0) - counted.get(k, 0) for k in set(expected) | set(counted)
                  if counted.get(k, 0) != expected.get(k, 0)}
    counted_total = sum(counted.values())
    # what should have reached the ego node's callbacks (the ego link's republished features and
    # the attacker's own DDS messages) against what did: the rest was dropped by the node's DDS
    # queue (KEEP_LAST) or still in flight at the end - genuine or hostile, nobody can tell
    ego_link = res["links"][str(res["ego_id"])]
    link_delivered = sum(d.get("delivered", 0) for d in ego_link["rx"].values())
    dds_sent = sum(n for cls, n in sent.items() if CLASSES[cls][0] == "dds")
    received = res["nodes"]["ego_node"].get("features_received", 0)
    status = Path(args.out) / "graph" / "ego.status.json"
    growth = rss_growth(rss)
    r = {"exit_status": rc, "crashes": len(res["process_exits"]), "process_exits": res["process_exits"],
         "frames_expected": res["frames_expected"], "frames_out": res["frames_out"],
         "scans_answered_within_ms": {"limit_ms": limit_ms, "n": in_time},
         "scan_to_publish_ms": _pct([x["timings_ms"]["scan_to_publish_ms"] for x in records]),
         "genuine_fused_share": round(fused / max(1, len(records)), 4),
         "genuine_fused_share_during_attack": round(fused_during / max(1, len(during)), 4),
         "frames_during_attack": len(during), "hostile_sent": total, "hostile_sent_by_class": sent,
         "hostile_expected_by_counter": expected, "counted_by_counter": counted, "counted_total": counted_total,
         "not_counted": total - counted_total, "sent_minus_counted_by_counter": per_reason,
         "ego_node_received": received, "dropped_before_the_ego_node": max(0, link_delivered + dds_sent - received),
         "genuine_features_during_attack": genuine, "flood_ratio": round(total / genuine, 2) if genuine else None,
         "attack_s": round(t1 - 1.0 - t0, 1) if t0 else None, "ego_rss": growth,
         "ego_status_file_bytes": status.stat().st_size if status.is_file() else None,
         "ego_accepted": res["nodes"]["ego_node"]["messages"]["accepted"]}
    r["targets"] = {"hostile_messages>=10000": total >= 10_000, "flood_ratio>=10": (r["flood_ratio"] or 0) >= 10,
                    "no_crash": r["crashes"] == 0 and rc == 0,
                    "every_scan_answered_within_deadline": res["frames_out"] == res["frames_expected"] == in_time,
                    "genuine_fused>=95%": r["genuine_fused_share"] >= 0.95,
                    "every_hostile_message_counted_by_reason": total > 0 and counted_total == total,
                    "ego_rss_growth<10%": growth["growth_pct"] is not None and growth["growth_pct"] < 10.0}
    return r


def _pct(v: list) -> dict:
    import numpy as np

    return {"p50": round(float(np.percentile(v, 50)), 1), "p99": round(float(np.percentile(v, 99)), 1),
            "max": round(float(max(v)), 1)} if v else {}


def report_lines(r: dict) -> list[str]:
    """The printed summary."""
    lines = [f"{r['hostile_sent']} hostile messages ({len(r['hostile_sent_by_class'])} classes) in {r['attack_s']} s, "
             f"{r['flood_ratio']}x the {r['genuine_features_during_attack']} genuine features meanwhile",
             f"crashes {r['crashes']} (exit status {r['exit_status']}); scans answered {r['frames_out']}/"
             f"{r['frames_expected']}, within {r['scans_answered_within_ms']['limit_ms']:.0f} ms "
             f"{r['scans_answered_within_ms']['n']} (scan -> publish {r['scan_to_publish_ms']})",
             f"genuine CAVs fused in {100 * r['genuine_fused_share']:.1f} % of frames "
             f"({100 * r['genuine_fused_share_during_attack']:.1f} % of the {r['frames_during_attack']} during the attack)",
             f"ego RSS { {k: v for k, v in r['ego_rss'].items() if k != 'series'} }; "
             f"ego status file {r['ego_status_file_bytes']} bytes",
             f"counted {r['counted_total']} of {r['hostile_sent']} hostile messages ({r['not_counted']} never "
             f"reached a counter; {r['dropped_before_the_ego_node']} messages, genuine or hostile, never reached the "
             f"ego node's callback); ego accepted {r['ego_accepted']} genuine features"]
    for k in sorted(set(r["hostile_expected_by_counter"]) | set(r["counted_by_counter"])):
        lines.append(f"  {k:28s} sent {r['hostile_expected_by_counter'].get(k, 0):6d}  counted "
                     f"{r['counted_by_counter'].get(k, 0):6d}")
    lines += [f"  target {k}: {'met' if v else 'NOT met'}" for k, v in r["targets"].items()]
    return lines


def run(args) -> dict:
    """The whole bench (see the module docstring) -> the report."""
    work = Path(args.out)
    work.mkdir(parents=True, exist_ok=True)
    world = make_world(work, args.vehicles, args.frames, args.beams)
    sc = scenario(world, args, work)
    print(f"[hostile] ego {world['ego']}, CAVs {world['cavs']}, {world['pass_frames']} frames x {sc['loop']} passes "
          f"at {args.rate * 10:.1f} Hz, deadline {args.deadline_s} s, signed; attacker: {args.messages} messages at "
          f"{args.ratio}x the genuine rate", flush=True)
    rc, peer, rss = run_graph(world, sc, args, work)
    out = Path(sc["out_dir"])
    if not (out / "result.json").is_file():
        raise SystemExit(f"bench hostile: the run failed (exit {rc}); logs in {out / 'logs'}")
    res = json.loads((out / "result.json").read_text())
    records = [json.loads(line) for line in (out / "ego_results.jsonl").read_text().splitlines() if line.strip()]
    r = analyse(res, peer, rss, records, args, rc)
    r.update(vehicles=len(world["cavs"]) + 1, rate_hz=args.rate * 10, deadline_s=args.deadline_s,
             ratio_asked=args.ratio, messages_asked=args.messages, checkpoint=str(args.checkpoint),
             loop=sc["loop"], frames_per_pass=world["pass_frames"], work=str(work))
    return r


def parser() -> argparse.ArgumentParser:
    """The command line (also what the live-graph test parses its small run from)."""
    ap = argparse.ArgumentParser(prog="v2vlc bench hostile", description=__doc__.splitlines()[0])
    ap.add_argument("--messages", type=int, default=10_000, help="hostile messages to send")
    ap.add_argument("--ratio", type=int, default=15, help="hostile messages per genuine feature (the flood rate)")
    ap.add_argument("--vehicles", type=int, default=3, help="vehicles in the generated scene (ego included)")
    ap.add_argument("--frames", type=int, default=20, help="frames of the generated scene (one pass)")
    ap.add_argument("--beams", type=int, default=None, help="LiDAR beams of the generated scene (default: the twin's)")
    ap.add_argument("--rate", type=float, default=0.3, help="replay rate x the recorded 10 Hz")
    ap.add_argument("--deadline-s", type=float, default=0.5, help="the ego's gathering deadline (non-strict)")
    ap.add_argument("--slack-s", type=float, default=0.25, help="fusion time allowed after the deadline")
    ap.add_argument("--warmup-s", type=float, default=20.0, help="time the attacker may take to start (added to the run)")
    ap.add_argument("--oversize-bytes", type=int, default=1 << 20, help="payload of the oversize class")
    ap.add_argument("--checkpoint", default=str(DEFAULT_CKPT))
    ap.add_argument("--out", default=None, help="work folder (default: a temporary one)")
    ap.add_argument("--json", default=None, help="write the report here")
    ap.add_argument("--quiet", dest="progress", action="store_false", help="no per-frame progress lines")
    ap.add_argument("--peer", default=None, help=argparse.SUPPRESS)   # the attacker process
    return ap


def main(argv=None) -> int:
    """Run the bench (or, with ``--peer``, be the attacker); exit 1 when a target is not met."""
    args = parser().parse_args(argv)
    if args.peer:
        return peer_main(args.peer)
    if args.out is None:
        args.out = tempfile.mkdtemp(prefix="v2vlc_hostile_")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    r = run(args)
    for line in report_lines(r):
        print(f"[hostile] {line}", flush=True)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(r, indent=1) + "\n")
    return 0 if all(r["targets"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
