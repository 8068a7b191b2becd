"""Pillarisation time of one 32-beam-like LiDAR scan and detector forward time per config.

    .venv/bin/python bench/bench_pillarize.py [--configs cpu_none paper_base ...] [--reps 20]
        [--agents 3] [--forward-reps 3] [--device cpu|cuda] [--threads N] [--json out.json]

The scan is synthetic: 32 rings from -30.67 to +10.67 deg elevation (HDL-32E-like) x 1800
azimuth steps (~57.6k points), the sensor 1.9 m above the ground; downward rays hit the ground
plane, the rest hit a wall at a random 10-80 m. Pillarisation is timed with max_pillars_train
(random subset path, as in training) and max_pillars_test (deterministic path); forward timing
covers encode (all agents) + channel ideal + fuse + head, under no_grad, in eval mode, for
`--agents` agents sharing the same scan (ego first).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def synth_scan(rng: np.random.Generator, rings: int = 32, steps: int = 1800, height: float = 1.9) -> np.ndarray:
    """(rings * steps, 4) float32 points [x, y, z, intensity] in the sensor frame."""
    elev = np.radians(np.linspace(-30.67, 10.67, rings))[:, None]
    azim = np.linspace(-np.pi, np.pi, steps, endpoint=False)[None, :] + rng.normal(0, 1e-3, (rings, steps))
    wall = rng.uniform(10.0, 80.0, (rings, steps))
    ground = np.where(np.sin(elev) < -1e-3, height / np.maximum(-np.sin(elev), 1e-3), np.inf)
    dist = np.minimum(ground / np.cos(elev), wall / np.cos(elev)) + rng.normal(0, 0.02, (rings, steps))
    horiz = dist * np.cos(elev)
    x, y, z = horiz * np.cos(azim), horiz * np.sin(azim), dist * np.sin(elev)
    inten = rng.uniform(0, 1, x.shape)
    return np.stack([x, y, z, inten], -1).reshape(-1, 4).astype(np.float32)


def _time(fn, reps):
    fn()  # warm-up
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append((time.perf_counter() - t) * 1000)
    return statistics.median(ts), min(ts)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", nargs="+", default=["cpu_none", "paper_base"])
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--agents", type=int, default=3)
    ap.add_argument("--forward-reps", type=int, default=3)
    ap.add_argument("--no-forward", action="store_true")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch default)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)

    import torch

    from v2vlc_core.config import load_config
    from v2vlc_core.data.batch import batch_to, make_batch
    from v2vlc_core.data.pillars import pillarize
    from v2vlc_core.models.detector import seeded_detector

    if args.threads:
        torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    scan = synth_scan(rng)
    results = {"points": int(len(scan)), "device": args.device, "torch_threads": torch.get_num_threads(),
               "configs": {}}
    print(f"scan: {len(scan)} points; torch threads {torch.get_num_threads()}; device {args.device}")
    for name in args.configs:
        cfg = load_config(name)
        pc = cfg.pillars
        res = {}
        for tag, mp, r in (("train", pc.max_pillars_train, np.random.default_rng(1)), ("test", pc.max_pillars_test, None)):
            pil = pillarize(scan, pc.lidar_range, pc.voxel_size, pc.max_points_per_pillar, mp, rng=r)
            med, best = _time(lambda mp=mp, r=r, pc=pc: pillarize(scan, pc.lidar_range, pc.voxel_size,
                                                           pc.max_points_per_pillar, mp, rng=r), args.reps)
            res[f"pillarize_{tag}_ms"] = round(med, 2)
            res[f"pillarize_{tag}_min_ms"] = round(best, 2)
            res["pillars"] = len(pil)
            print(f"{name}: pillarize ({tag}, max {mp}) {med:.2f} ms median, {best:.2f} ms min, {len(pil)} pillars")
        if not args.no_forward:
            model = seeded_detector(cfg, 0).to(args.device).eval()
            batch = batch_to(make_batch([[scan] * args.agents], [np.zeros((0, 7), np.float32)], cfg, False),
                             args.device)

            def fwd(model=model, batch=batch):
                with torch.no_grad():
                    out = model(batch)
                    if args.device.startswith("cuda"):
                        torch.cuda.synchronize()
                return out

            med, best = _time(fwd, args.forward_reps)
            res["forward_ms"] = round(med, 1)
            res["forward_min_ms"] = round(best, 1)
            res["agents"] = args.agents
            print(f"{name}: forward ({args.agents} agents, shared {cfg.feature_shape}) {med:.1f} ms median")
        results["configs"][name] = res
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
