"""Digital-twin generation benchmark: frames/s per CAV (one LiDAR scan + its .pcd/.yaml files).

    .venv/bin/python bench/bench_twin.py [--scenes 2] [--frames 10] [--cavs 3]

Prints end-to-end throughput with Open3D-style ascii PCD (the default) and with binary PCD, the
ray-cast time of one default scan, and the cooperation share of the generated split.
"""

import argparse
import json
import os
import tempfile
import time

import numpy as np

from v2vlc_core.twin import LidarConfig, build_town, generate_split, scan
from v2vlc_core.twin.lidar import BoxSet


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=int, default=2)
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--cavs", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    cfg = LidarConfig()
    print(f"lidar: {cfg.channels} beams, {cfg.lower_fov}..{cfg.upper_fov} deg, "
          f"{cfg.azimuth_resolution} deg azimuth ({cfg.n_rays} rays/rotation), {cfg.range} m; "
          f"cpus={os.cpu_count()}")

    # ray casting alone: one scan from the centre of a grid town with parked vehicles
    rng = np.random.default_rng(args.seed)
    town = build_town("grid", rng)
    p = np.array([[v["x"], v["y"], v["h"] / 2, v["l"] / 2, v["w"] / 2, v["h"] / 2, v["yaw"]]
                  for v in town.parked])
    veh = BoxSet(p[:, :3], p[:, 3:6], p[:, 6], np.full(len(p), 0.7), np.ones(len(p), bool))
    world = BoxSet.concat([veh, town.static])
    origin = np.array([town.xs[len(town.xs) // 2] - 20.0, town.ys[len(town.ys) // 2] + 1.75, 1.9])
    times = []
    for _ in range(10):
        t0 = time.perf_counter()
        pts, _ = scan(origin, 0.0, world, cfg, rng)
        times.append(time.perf_counter() - t0)
    print(f"scan only: {1e3 * np.median(times):.1f} ms median ({len(world)} boxes in town, "
          f"{len(pts)} points)")

    results = {}
    for binary in (False, True):
        with tempfile.TemporaryDirectory() as tmp:
            s = generate_split(tmp, "test", args.scenes, args.frames, args.seed, n_cavs=args.cavs,
                               lidar=cfg, binary_pcd=binary)
        key = "binary" if binary else "ascii"
        results[key] = s
        print(f"generate ({key} PCD): {s['cav_frames']} CAV frames in {s['seconds']:.1f} s -> "
              f"{s['cav_frames_per_s']:.2f} frames/s per CAV; {s['points_per_scan']:.0f} points/scan, "
              f"{s['boxes'] / s['cav_frames']:.1f} labels/CAV frame")
    share = results["ascii"]["cooperation_share"]
    print("cooperation share (GT in ego eval range unseen by ego, seen by a CAV in 70 m):",
          json.dumps({k: round(v["share"], 3) for k, v in share.items()}), json.dumps(share))


if __name__ == "__main__":
    main()
