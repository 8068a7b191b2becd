"""Soak the ROS 2 graph (`v2vlc bench soak`): N vehicles for M minutes on a looped bag, and report
each process's RSS growth, the missed scans and the sustained rate.

    v2vlc bench soak [--vehicles 5] [--minutes 10] [--rate 0.5] [--frames 20] [--checkpoint CKPT]
        [--json out.json] [--out WORKDIR]

Steps: (1) a digital-twin test scene of ``--vehicles`` CAVs and ``--frames`` frames (seed 7) as a
scene bag (unless ``--bag`` is given); (2) ``v2vlc up``'s supervisor on it with ``--loop`` so the
replay plays ``--minutes`` at ``--rate`` x the recorded 10 Hz (``rate * 10`` scans per second; the
frames are re-stamped every pass), strict gathering, ideal channel, one torch thread per node;
(3) meanwhile the RSS of every process in ``pids.json`` (and the supervisor's) every
``--sample-s`` seconds.

Definitions:
* RSS growth of a process = (RSS at the end of the replay - RSS after the warm-up) / RSS after
  the warm-up: the warm-up is the first ``--warmup`` share of the replay (model loading, first
  allocations), its end the last sample with the replay alive (what follows is the shutdown and
  the supervisor's summary, which holds every frame's record by design).
* missed scans = scans the replay sent that got no ego output (``frames_expected - frames_out``);
  incomplete frames = outputs that did not fuse every in-range CAV (reason other than complete).
* sustained rate = ego outputs per second of the replay phase (``frames_out / run_s``).
A run is within the issue's soak target when every process grows < 5 %, no scan is missed and
the sustained rate is the replay's rate. Needs the ROS environment (this script sets it up).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CKPT = ROOT / "v2vlc_core" / "checkpoints" / "cpu_rt_v2vam_lcrn__lossy.pt"


def rss_mb(pid: int) -> float | None:
    """Resident set size of ``pid`` in MB (None once it is gone)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def make_bag(work: Path, vehicles: int, frames: int) -> Path:
    """A seeded twin scene of ``vehicles`` CAVs and ``frames`` frames, as a scene bag."""
    from v2vlc_core.cli.main import main as cli
    from v2vlc_core.scenes.bag import scene_to_bag

    if cli(["scenes", "generate", "--out", str(work / "scn"), "--split", "test", "--scenes", "1",
            "--frames", str(frames), "--cavs", str(vehicles), "--seed", "7"]) != 0:
        raise SystemExit("soak: scene generation failed")
    scene = next(p for p in sorted((work / "scn" / "test").iterdir()) if p.is_dir())
    return Path(scene_to_bag(scene, work / "scene.mcap")["path"])


def sample(pids_file: Path, sup_pid: int, samples: dict) -> None:
    """One RSS sample of every process: ``samples[name] -> [(t, MB), ...]`` (pids by name, so a
    restarted process goes on under its name)."""
    try:
        pids = json.loads(pids_file.read_text())
    except (OSError, ValueError):
        pids = {}
    now = time.monotonic()
    for name, pid in {**pids, "supervisor": sup_pid}.items():
        mb = rss_mb(pid)
        if mb is not None:
            samples.setdefault(name, []).append((now, mb))


def growth(series: list, t_warm: float, t_end: float) -> dict:
    """RSS after the warm-up, at the end of the replay, and the growth between (see the module doc)."""
    inside = [mb for t, mb in series if t_warm <= t <= t_end] or [series[-1][1]]
    start, end = inside[0], inside[-1]
    return {"rss_after_warmup_mb": round(start, 1), "rss_end_mb": round(end, 1), "rss_peak_mb": round(max(
        mb for _, mb in series), 1), "growth_pct": round(100.0 * (end - start) / start, 2) if start else None}


def replay_window(samples: dict, t0: float, warmup: float) -> tuple[float, float]:
    """(end of the warm-up, end of the replay): from the replay's first to its last sample."""
    times = [t for name, s in samples.items() if name.startswith("bag_replay") for t, _ in s]
    first, last = (min(times), max(times)) if times else (t0, time.monotonic())
    return first + warmup * (last - first), last


def run(args) -> dict:
    from v2vlc_core import rosenv
    from v2vlc_core.cli.up import load_scenario

    work = Path(args.out)
    work.mkdir(parents=True, exist_ok=True)
    bag = Path(args.bag) if args.bag else make_bag(work, args.vehicles, args.frames)
    from v2vlc_core.scenes.bag import open_scene_bag

    per_pass = len(open_scene_bag(bag).timestamps)
    loop = max(1, math.ceil(args.minutes * 60 * 10 * args.rate / per_pass))
    yml = work / "soak.yaml"
    yml.write_text(json.dumps({"name": "soak", "bag": str(bag), "checkpoint": str(args.checkpoint),
                               "channel": {"mode": "ideal"}, "strict": True, "give_up_s": 10.0,
                               "rate": float(args.rate), "threads": 1}))
    sc = load_scenario(yml)
    out = work / "graph"
    out.mkdir(parents=True, exist_ok=True)
    sc.update(json=str(out / "result.json"), record=str(out / "ego.mcap"), out_dir=str(out), progress=True,
              loop=loop)
    resolved = out / "scenario.resolved.json"
    resolved.write_text(json.dumps(sc))
    print(f"[soak] {args.vehicles} vehicles, {per_pass} frames x {loop} passes at {args.rate * 10:.1f} Hz "
          f"(~{per_pass * loop / (args.rate * 10) / 60:.1f} min)", flush=True)
    p = subprocess.Popen(rosenv.ros_python_cmd("v2vlc_core.graph.supervisor", ["--resolved", str(resolved)]),
                         env=rosenv.ros_env())
    samples: dict = {}
    t0 = time.monotonic()
    while p.poll() is None:
        sample(out / "pids.json", p.pid, samples)
        time.sleep(args.sample_s)
    res = json.loads((out / "result.json").read_text()) if (out / "result.json").is_file() else None
    if res is None:
        raise SystemExit(f"soak: the run failed (exit {p.returncode}); logs in {out / 'logs'}")
    t_warm, t_end = replay_window(samples, t0, args.warmup)
    incomplete = sum(1 for f in res["frames"] if f["reason"] != "complete")
    return {"vehicles": len(res["cav_ids"]) + 1, "frames_per_pass": per_pass, "loop": loop,
            "replay_rate_hz": args.rate * 10, "exit_status": p.returncode, "frames_expected": res["frames_expected"],
            "frames_out": res["frames_out"], "missed_scans": res["frames_expected"] - res["frames_out"],
            "incomplete_frames": incomplete, "run_s": res["run_s"],
            "sustained_hz": round(res["frames_out"] / res["run_s"], 2) if res["run_s"] else None,
            "end_to_end_ms": res["end_to_end_ms"], "process_exits": res["process_exits"],
            "rss": {name: growth(s, t_warm, t_end) for name, s in sorted(samples.items())},
            "rss_samples": {name: [(round(t - t0, 1), round(mb, 1)) for t, mb in s] for name, s in samples.items()}}


def report_lines(r: dict) -> list[str]:
    """The printed summary."""
    lines = [f"{r['vehicles']} vehicles, {r['frames_out']}/{r['frames_expected']} frames ({r['loop']} passes of "
             f"{r['frames_per_pass']}) in {r['run_s']:.0f} s: sustained {r['sustained_hz']} Hz (replay "
             f"{r['replay_rate_hz']:.1f} Hz), missed scans {r['missed_scans']}, incomplete {r['incomplete_frames']}, "
             f"process exits {len(r['process_exits'])}, exit status {r['exit_status']}"]
    for name, g in r["rss"].items():
        lines.append(f"  {name:24s} RSS {g['rss_after_warmup_mb']:7.1f} -> {g['rss_end_mb']:7.1f} MB "
                     f"({g['growth_pct']:+.2f} %), peak {g['rss_peak_mb']:.1f} MB")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="v2vlc bench soak", description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=5, help="vehicles in the generated scene (ego included)")
    ap.add_argument("--minutes", type=float, default=10.0, help="length of the replay at --rate")
    ap.add_argument("--rate", type=float, default=0.5, help="replay rate x the recorded 10 Hz (0.5: 5 Hz)")
    ap.add_argument("--frames", type=int, default=20, help="frames of the generated scene (one pass)")
    ap.add_argument("--bag", default=None, help="a scene bag instead of the generated scene")
    ap.add_argument("--checkpoint", default=str(DEFAULT_CKPT))
    ap.add_argument("--sample-s", type=float, default=2.0, help="seconds between RSS samples")
    ap.add_argument("--warmup", type=float, default=0.2, help="share of the run before the RSS baseline")
    ap.add_argument("--out", default=None, help="work folder (default: a temporary one)")
    ap.add_argument("--json", default=None, help="write the report here")
    args = ap.parse_args(argv)
    if args.rate <= 0:
        ap.error("--rate must be > 0: the soak plays at a fixed rate and measures what is sustained")
    if args.out is None:
        import tempfile

        args.out = tempfile.mkdtemp(prefix="v2vlc_soak_")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    r = run(args)
    for line in report_lines(r):
        print(f"[soak] {line}", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(r, indent=1) + "\n")
    return 0 if r["exit_status"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
