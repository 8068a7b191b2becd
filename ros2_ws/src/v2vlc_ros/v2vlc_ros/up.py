"""Scenario supervisor behind `v2vlc up`: every node its own process, one ROS domain per vehicle.

Graph (vehicle ids from the bag; ego E, CAVs k):

  domain(E):  bag_replay ctx -> /cav_E/lidar/points, /cav_E/pose -> ego_node -> /cav_E/detections,
              /cav_E/markers, /diagnostics;  v2v_link E: forwards /cav_E/pose (V2V metadata) to
              Zenoh, receives /cav_k/feature (channel model applied) ; recorder (ego outputs -> MCAP)
  domain(k):  bag_replay ctx -> /cav_k/lidar/points, /cav_k/pose -> cav_node k -> /cav_k/feature;
              v2v_link k: forwards /cav_k/feature, receives /cav_E/pose
  Zenoh:      the ego link listens on tcp/127.0.0.1:<port>; every CAV link connects to it (star);
              keys ``v2v/<sender>/<topic>``.

Start-up: links, nodes and recorder start together; the supervisor waits until every link has
its Zenoh peer(s) and every node reports ``ready`` (all its inputs have publishers), then starts
bag_replay (its own barrier checks the subscribers in each domain; with rate 0 it paces on the
ego's last output of each frame, its /diagnostics). At the end (or on Ctrl-C / SIGTERM) every process group gets SIGINT, then
SIGTERM, then SIGKILL (timeouts 8 s / 3 s), so nothing outlives the supervisor and every Zenoh
session is closed by its own process. Results: per-frame detections in the
``eval.evaluate.frames_to_json`` format plus timings, AP when ground truth is available.

Run through ``v2vlc up`` (which validates the scenario file), or directly:
``python -m v2vlc_ros.up --resolved <scenario.resolved.json>`` under ``v2vlc_core.rosenv``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

FEAT = "v2vlc_msgs/msg/FeatureMap"
META = "v2vlc_msgs/msg/VehicleMeta"
DETS = "v2vlc_msgs/msg/Detection3DArray"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _arr(xs) -> str:
    return "[" + ",".join(f"'{x}'" for x in xs) + "]" if xs else "['']"


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


class Proc:
    def __init__(self, name: str, popen: subprocess.Popen, log: Path):
        self.name, self.p, self.log = name, popen, log


class Supervisor:
    """Starts, watches and stops the processes of one scenario run (see the module docstring)."""

    def __init__(self, sc: dict):
        self.sc = sc
        self.out = Path(sc["out_dir"])
        self.logs = self.out / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.procs: list[Proc] = []
        self.progress = bool(sc.get("progress", True))

    # -------------------------------------------------------------- processes
    def start(self, name: str, module: str, domain: int, params: dict) -> Proc:
        args = [sys.executable, "-m", module, "--ros-args", "-r", f"__node:={name}"]
        for k, v in params.items():
            args += ["-p", f"{k}:={v}"]
        env = dict(os.environ)
        env["ROS_DOMAIN_ID"] = str(domain)
        env["PYTHONUNBUFFERED"] = "1"
        log = self.logs / f"{name}.log"
        fh = open(log, "w")
        # own session = own process group: a terminal's Ctrl-C goes to the supervisor only, which
        # then stops every group in order
        p = subprocess.Popen(args, env=env, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
        fh.close()
        proc = Proc(name, p, log)
        self.procs.append(proc)
        (self.out / "pids.json").write_text(json.dumps({pr.name: pr.p.pid for pr in self.procs}))
        return proc

    def stop_all(self) -> dict:
        """SIGINT, then SIGTERM, then SIGKILL every process group; returns exit codes."""
        def signal_all(sig):
            for pr in self.procs:
                if pr.p.poll() is None:
                    try:
                        os.killpg(pr.p.pid, sig)
                    except ProcessLookupError:
                        pass

        for sig, wait_s in ((signal.SIGINT, 8.0), (signal.SIGTERM, 3.0), (signal.SIGKILL, 2.0)):
            signal_all(sig)
            end = time.monotonic() + wait_s
            while time.monotonic() < end and any(pr.p.poll() is None for pr in self.procs):
                time.sleep(0.05)
        # also reap anything left in the groups (children of children)
        for pr in self.procs:
            try:
                os.killpg(pr.p.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        return {pr.name: pr.p.returncode for pr in self.procs}

    def say(self, text: str) -> None:
        if self.progress:
            print(f"[v2vlc up] {text}", flush=True)

    # -------------------------------------------------------------- run
    def prepare(self) -> None:
        from v2vlc_core.scenes.bag import read_scene_bag, scene_to_bag

        sc = self.sc
        if sc.get("scene"):
            bag = self.out / "scene.mcap"
            scene_to_bag(sc["scene"], bag, ego_id=sc.get("ego"))
            sc["bag"] = str(bag)
        self.bag = read_scene_bag(sc["bag"])
        in_bag = [str(c) for c in self.bag.cav_ids]
        self.ego = str(sc.get("ego") or self.bag.ego_id)
        vehicles = in_bag if sc.get("vehicles", "auto") == "auto" else list(sc["vehicles"])
        missing = [v for v in vehicles + [self.ego] if v not in in_bag]
        if missing:
            raise SystemExit(f"v2vlc up: vehicles {missing} are not in the bag (has {in_bag})")
        if self.ego not in vehicles:
            vehicles = [self.ego] + vehicles
        self.vehicles = [self.ego] + [v for v in vehicles if v != self.ego]
        self.cavs = self.vehicles[1:]
        if sc.get("domains", "auto") == "auto":
            # FastDDS derives ports from the domain id: ids above 101 collide with ephemeral ports
            base = 5 + (os.getpid() * 7) % (35 - len(self.vehicles))
            self.domains = {v: base + i for i, v in enumerate(self.vehicles)}
        else:
            if len(sc["domains"]) != len(self.vehicles):
                raise SystemExit(f"v2vlc up: {len(sc['domains'])} domains for {len(self.vehicles)} vehicles")
            self.domains = dict(zip(self.vehicles, sc["domains"]))
        port = sc.get("zenoh_port", "auto")
        self.port = _free_port() if port == "auto" else int(port)
        n = len(self.bag.timestamps)
        self.n_frames = min(n, sc["frames"]) if sc.get("frames") else n

    def launch(self) -> None:
        sc, ego = self.sc, self.ego
        ch = {k: v for k, v in sc["channel"].items() if k != "mode"}
        ch_params = {"channel": sc["channel"]["mode"], **ch}
        self.link_stats = {}
        for v in self.vehicles:
            stats = self.out / f"link_{v}.json"
            self.link_stats[v] = stats
            params = {"vehicle_id": f"'{v}'", "diag_period": 0.25, "stats_out": str(stats)}
            if v == ego:
                params.update(forward=_arr([f"/cav_{ego}/pose={META}"]),
                              receive=_arr([f"/cav_{c}/feature={FEAT}" for c in self.cavs]),
                              listen=_arr([f"tcp/127.0.0.1:{self.port}"]), **ch_params)
            else:
                params.update(forward=_arr([f"/cav_{v}/feature={FEAT}"]),
                              receive=_arr([f"/cav_{ego}/pose={META}"]),
                              connect=_arr([f"tcp/127.0.0.1:{self.port}"]))
            self.start(f"v2v_link_{v}", "v2vlc_ros.zenoh_link", self.domains[v], params)
        self.status = {}
        self.results = self.out / "ego_results.jsonl"
        self._results_pos, self._results_cache = 0, []
        for v in self.cavs:
            st = self.out / f"cav_{v}.status.json"
            self.status[f"cav_node_{v}"] = st
            self.start(f"cav_node_{v}", "v2vlc_ros.cav_node", self.domains[v], {
                "vehicle_id": f"'{v}'", "ego_id": f"'{ego}'", "checkpoint": sc["checkpoint"],
                "codec": sc["codec"], "status_out": str(st), "threads": sc.get("threads", 1)})
        st = self.out / "ego.status.json"
        self.status["ego_node"] = st
        self.start(f"ego_node_{ego}", "v2vlc_ros.ego_node", self.domains[ego], {
            "vehicle_id": f"'{ego}'", "cav_ids": _arr(self.cavs), "checkpoint": sc["checkpoint"],
            "deadline_s": float(sc["deadline_s"]), "strict": str(bool(sc["strict"])).lower(),
            "give_up_s": float(sc["give_up_s"]), "results_out": str(self.results), "status_out": str(st),
            "threads": sc.get("threads", 1)})
        st = self.out / "recorder.status.json"
        self.status["recorder"] = st
        self.start("recorder", "v2vlc_ros.recorder", self.domains[ego], {
            "out": sc["record"], "status_out": str(st),
            "topics": _arr([f"/cav_{ego}/detections={DETS}",
                            f"/cav_{ego}/markers=visualization_msgs/msg/MarkerArray",
                            "/diagnostics=diagnostic_msgs/msg/DiagnosticArray"])})

    def wait_ready(self) -> None:
        end = time.monotonic() + float(self.sc.get("startup_timeout_s", 90.0))
        want_peers = {v: (len(self.cavs) if v == self.ego else 1) for v in self.vehicles}
        last = ""
        while True:
            dead = [pr.name for pr in self.procs if pr.p.poll() is not None]
            if dead:
                tail = "".join((self.logs / f"{dead[0]}.log").read_text().splitlines(True)[-15:])
                raise RuntimeError(f"process {dead[0]} exited during start-up:\n{tail}")
            waiting = []
            for v, path in self.link_stats.items():
                s = _read_json(path)
                if not s or s.get("peers", 0) < want_peers[v]:
                    waiting.append(f"v2v_link_{v}")
            for name, path in self.status.items():
                s = _read_json(path)
                if not s or not s.get("ready"):
                    waiting.append(name)
            if not waiting:
                return
            if ", ".join(waiting) != last:
                last = ", ".join(waiting)
                self.say(f"waiting for: {last}")
            if time.monotonic() > end:
                raise RuntimeError(f"graph did not connect within {self.sc.get('startup_timeout_s')} s: {last}")
            time.sleep(0.1)

    def replay(self) -> Proc:
        sc, ego = self.sc, self.ego
        pace = float(sc["rate"]) == 0.0
        # the slowest legitimate wait for one frame: strict give-up (or deadline) plus compute
        pace_timeout = (float(sc["give_up_s"]) if sc["strict"] else float(sc["deadline_s"])) + 30.0
        params = {"bag": sc["bag"], "vehicles": _arr(self.vehicles),
                  "domains": "[" + ",".join(str(self.domains[v]) for v in self.vehicles) + "]",
                  "rate": float(sc["rate"]), "frames": self.n_frames,
                  "barrier_topics": _arr(["lidar/points", "pose"]),
                  "barrier_counts": _arr([f"/cav_{ego}/pose=2"]), "barrier_strict": "true",
                  "barrier_timeout": 30.0, "timings_out": str(self.out / "replay_timings.json"),
                  "linger": 0.5}
        if pace:
            # paced on the ego's LAST output of a frame (its DiagnosticArray, stamped with the scan
            # stamp), not on the detections: pacing on those sent the next scan while the ego was
            # still publishing markers and diagnostics, and the scan waited for it (measured ~25 ms of
            # the e2e latency). The links' own diagnostics carry wall-clock stamps and never match.
            params.update(pace_topic="/diagnostics", pace_type="diagnostic_msgs/msg/DiagnosticArray",
                          pace_domain=self.domains[ego], pace_timeout=pace_timeout)
        return self.start("bag_replay", "v2vlc_ros.bag_replay", self.domains[ego], params)

    def results_so_far(self) -> list[dict]:
        """The ego's per-frame results written so far. Reads only what was appended since the last
        call (the loop polls every 50 ms; re-parsing the whole file each time cost ~5 % of a CPU)."""
        try:
            with open(self.results, "rb") as fh:
                fh.seek(self._results_pos)
                chunk = fh.read()
        except OSError:
            return self._results_cache
        end = chunk.rfind(b"\n") + 1   # a line still being written waits for the next call
        for line in chunk[:end].splitlines():
            if line.strip():
                self._results_cache.append(json.loads(line))
        self._results_pos += end
        return self._results_cache

    def run(self) -> int:
        t0 = time.monotonic()
        self.prepare()
        self.say(f"scenario {self.sc['name']}: ego {self.ego}, CAVs {self.cavs}, domains {self.domains}, "
                 f"channel {self.sc['channel']}, {self.n_frames} frame(s), zenoh port {self.port}")
        codes = {}
        rc = 0
        try:
            self.launch()
            self.wait_ready()
            t_ready = time.monotonic()
            self.say(f"graph connected in {t_ready - t0:.1f} s; replay starts")
            time.sleep(0.3)   # Zenoh declarations propagate after the peers connect
            rep = self.replay()
            shown = 0
            limit = (float(self.sc["give_up_s"]) + 30.0) * max(1, self.n_frames) + 60.0
            end = time.monotonic() + limit
            while time.monotonic() < end:
                done = self.results_so_far()
                if len(done) != shown:
                    shown = len(done)
                    r = done[-1]
                    self.say(f"frame {shown}/{self.n_frames}: {len(r['pred_boxes'])} boxes, fused {r['fused_ids']}"
                             f", missing {r['missing_ids']}, {r['timings_ms']['scan_to_publish_ms']:.0f} ms")
                if shown >= self.n_frames:
                    break
                if rep.p.poll() is not None and shown < self.n_frames:
                    # replay finished: give the ego until its give-up time for the last frames
                    end = min(end, time.monotonic() + float(self.sc["give_up_s"]) + 5.0)
                    if rep.p.returncode not in (0, None):
                        raise RuntimeError(f"bag_replay failed (exit {rep.p.returncode}); see "
                                           f"{self.logs / 'bag_replay.log'}")
                time.sleep(0.05)
            t_run = time.monotonic() - t_ready
            try:
                rep.p.wait(timeout=3.0)   # let the replay finish its linger and print its summary
            except subprocess.TimeoutExpired:
                pass
        except KeyboardInterrupt:
            self.say("interrupted: shutting down")
            rc = 130
            t_run = 0.0
        except (RuntimeError, SystemExit) as exc:
            print(f"v2vlc up: error: {exc}", file=sys.stderr)
            rc = 1
            t_run = 0.0
        finally:
            codes = self.stop_all()
            self.say(f"stopped: {codes}")
        if rc == 0 or rc == 130:
            summary = self.write_results(codes, t_run)
            if rc == 0 and summary["frames_out"] < self.n_frames:
                print(f"v2vlc up: error: {summary['frames_out']} of {self.n_frames} frames produced",
                      file=sys.stderr)
                rc = 1
        return rc

    # -------------------------------------------------------------- results
    def ground_truth(self, cfg) -> dict:
        """stamp index -> (gt_boxes (M,7), in-range cav ids) exactly as `v2vlc eval` builds them."""
        import numpy as np

        from v2vlc_core.eval.ap import filter_to_range
        from v2vlc_core.scenes.cooperative import build_cooperative_frame
        from v2vlc_core.scenes.opv2v import Scenario

        out = {}
        if self.sc.get("scene"):
            scen = Scenario(self.sc["scene"])
            for i, ts in enumerate(self.bag.timestamps[: self.n_frames]):
                fr = build_cooperative_frame(scen, ts, max_cav=cfg.data.max_cav, comm_range=cfg.data.comm_range,
                                             ego_id=int(self.ego))
                gt = np.asarray(fr.gt_boxes, dtype=np.float32).reshape(-1, 7)
                out[i] = (filter_to_range(gt, cfg.data.eval_range), [int(c) for c in fr.cav_ids])
            return out
        out_bag = gt_from_bag(self.bag, int(self.ego), cfg, self.n_frames)
        return out_bag

    def write_results(self, codes: dict, t_run: float) -> dict:
        import numpy as np

        from v2vlc_core.checkpoint import read_checkpoint
        from v2vlc_core.eval.evaluate import frames_to_json, summarise

        cfg = read_checkpoint(self.sc["checkpoint"])["config_obj"]
        res = self.results_so_far()
        t0 = int(self.bag.metadata["v2vlc_scene"]["t0_ns"])
        period = int(self.bag.metadata["v2vlc_scene"]["period_ns"])
        sent = {d["stamp_ns"]: d for d in (_read_json(self.out / "replay_timings.json") or [])}
        have_gt = any(f.gt_boxes is not None for f in self.bag.frames.values())
        gts = self.ground_truth(cfg) if have_gt else {}
        frames, extra = [], []
        for r in res:
            idx = (r["stamp_ns"] - t0) // period
            ts = self.bag.timestamps[idx]
            gt = gts.get(idx, (np.zeros((0, 7)), []))[0]
            e2e = (r["t_pub_ns"] - sent[r["stamp_ns"]]["t_pub_ns"]) / 1e6 if r["stamp_ns"] in sent else None
            frames.append({"scenario": self.bag.name, "timestamp": ts, "ego_id": int(self.ego),
                           "cav_ids": [int(c) if c.lstrip("-").isdigit() else c for c in r["fused_ids"]],
                           "pred_boxes": np.asarray(r["pred_boxes"], dtype=np.float64).reshape(-1, 7),
                           "pred_scores": np.asarray(r["pred_scores"], dtype=np.float64),
                           "gt_boxes": np.asarray(gt, dtype=np.float64).reshape(-1, 7)})
            extra.append({"stamp_ns": r["stamp_ns"], "fused_ids": r["fused_ids"], "missing_ids": r["missing_ids"],
                          "out_of_range_ids": r.get("out_of_range_ids", []), "reason": r["reason"],
                          "timings_ms": {**r["timings_ms"], "end_to_end_ms": e2e},
                          "bytes_received": {c: m.get("bytes", 0) for c, m in r.get("cavs", {}).items()},
                          "pred_boxes_full": r["pred_boxes"], "pred_scores_full": r["pred_scores"]})
        dump = frames_to_json(frames)
        for d, e in zip(dump, extra):
            d.update(e)
        ap = summarise(frames) if (frames and have_gt) else None
        coop = None
        if ap and all("ego_only_boxes" in r for r in res):
            # the cooperation control through the graph: the ego node's own ego-only output per frame
            from v2vlc_core.eval.bootstrap import bootstrap_ap_difference

            alone = [{**f, "pred_boxes": np.asarray(r["ego_only_boxes"], dtype=np.float64).reshape(-1, 7),
                      "pred_scores": np.asarray(r["ego_only_scores"], dtype=np.float64)} for f, r in zip(frames, res)]
            diff = bootstrap_ap_difference(frames, alone)
            coop = {"ap_ego_only": summarise(alone),
                    "cooperation_gain": {k: diff[k] for k in ("ap_30", "ap_50", "ap_70")},
                    "definition": "AP(fused) - AP(the same model on the ego alone, same frames); 95 % "
                                  "paired bootstrap over the frames"}
        e2e = [e["timings_ms"]["end_to_end_ms"] for e in extra if e["timings_ms"]["end_to_end_ms"] is not None]

        def pct(v):
            return {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99)),
                    "mean": float(np.mean(v)), "n": len(v)} if v else {"n": 0}

        stages = sorted({k for e in extra for k in e["timings_ms"]})
        latency = {k: pct([e["timings_ms"][k] for e in extra if e["timings_ms"].get(k) is not None]) for k in stages}
        nodes = {}
        for name, path in self.status.items():
            nodes[name] = _read_json(path)
        links = {v: _read_json(p) for v, p in self.link_stats.items()}
        summary = {"scenario": self.sc["name"], "bag": self.sc["bag"], "checkpoint": self.sc["checkpoint"],
                   "method": cfg.name, "channel": self.sc["channel"], "strict": self.sc["strict"],
                   "deadline_s": self.sc["deadline_s"], "ego_id": self.ego, "cav_ids": self.cavs,
                   "domains": self.domains, "frames_expected": self.n_frames, "frames_out": len(frames),
                   "ap": ap, **(coop or {}), "latency_ms": latency, "end_to_end_ms": pct(e2e), "run_s": round(t_run, 3),
                   "record": self.sc["record"], "nodes": nodes, "links": links, "exit_codes": codes,
                   "frames": dump}
        Path(self.sc["json"]).parent.mkdir(parents=True, exist_ok=True)
        Path(self.sc["json"]).write_text(json.dumps(summary, indent=1) + "\n")
        if ap:
            self.say(f"AP@0.3 {ap['ap_30']:.4f}  AP@0.5 {ap['ap_50']:.4f}  AP@0.7 {ap['ap_70']:.4f} "
                     f"({len(frames)} frames)")
        if coop:
            g5, g7, e = coop["cooperation_gain"]["ap_50"], coop["cooperation_gain"]["ap_70"], coop["ap_ego_only"]
            self.say(f"same model, ego only: AP@0.5 {e['ap_50']:.4f}  AP@0.7 {e['ap_70']:.4f}; cooperation gain "
                     f"AP@0.5 {g5['value']:+.4f} [{g5['lo']:+.4f}, {g5['hi']:+.4f}], AP@0.7 {g7['value']:+.4f} "
                     f"[{g7['lo']:+.4f}, {g7['hi']:+.4f}]")
        if e2e:
            self.say(f"end-to-end latency p50 {np.percentile(e2e, 50):.1f} ms, p99 {np.percentile(e2e, 99):.1f} ms")
        self.say(f"wrote {self.sc['json']} and {self.sc['record']}")
        return summary


def gt_from_bag(bag, ego: int, cfg, n_frames: int) -> dict:
    """Cooperative ground truth from a scene bag alone: the in-range CAVs' boxes (each in its own
    LiDAR frame in the bag) moved into the ego frame, de-duplicated by actor id in CAV order, and
    cropped to the evaluation range - the rules of ``build_cooperative_frame`` + the dataset
    (``cavs_in_range``, ``range_mask``). Boxes are re-fitted from the transformed length axis, so
    this equals the scene-folder path up to float round-off on flat scenes."""
    import numpy as np

    from v2vlc_core.eval.ap import filter_to_range
    from v2vlc_core.geometry.boxes import transform_boxes
    from v2vlc_core.geometry.poses import x1_to_x2
    from v2vlc_core.scenes.cooperative import cavs_in_range

    out = {}
    for i, ts in enumerate(bag.timestamps[:n_frames]):
        ego_pose = bag.frames[(ego, ts)].lidar_pose
        others = [(c, bag.frames[(c, ts)].lidar_pose) for c in bag.cav_ids if c != ego]
        ids = [ego] + cavs_in_range(ego_pose, others, cfg.data.max_cav, cfg.data.comm_range)[0]
        merged: dict[int, np.ndarray] = {}
        for c in ids:
            fr = bag.frames[(c, ts)]
            boxes = transform_boxes(fr.gt_boxes, x1_to_x2(fr.lidar_pose, ego_pose))
            for b, oid in zip(boxes, fr.gt_ids):
                merged.setdefault(int(oid), b)   # same actor: the first CAV's label, as offline
        arr = np.asarray([merged[k] for k in sorted(merged)], dtype=np.float64).reshape(-1, 7)  # by actor id
        out[i] = (filter_to_range(arr.astype(np.float32), cfg.data.eval_range), ids)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m v2vlc_ros.up", description=__doc__.splitlines()[0])
    ap.add_argument("--resolved", required=True, help="scenario JSON written by `v2vlc up`")
    args = ap.parse_args(argv)
    sc = json.loads(Path(args.resolved).read_text())
    sup = Supervisor(sc)

    def on_term(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    # explicitly: a process started in the background by a non-interactive shell (`v2vlc up ... &`
    # in a script, CI) inherits SIGINT as ignored, and Ctrl-C / kill -INT would not stop the graph
    signal.signal(signal.SIGINT, signal.default_int_handler)
    return sup.run()


if __name__ == "__main__":
    sys.exit(main())
