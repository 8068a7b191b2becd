"""Scene generation: town + traffic + CAVs + LiDAR scans -> OPV2V folders; the cooperation share."""

from __future__ import annotations

import datetime as _dt
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from v2vlc_core.errors import ConfigError, SceneFormatError
from v2vlc_core.scenes.opv2v import write_cav_frame, write_data_protocol
from v2vlc_core.scenes.stats import CPU_EVAL_RANGE
from v2vlc_core.twin.lidar import BoxSet, LidarConfig, scan, sensor_pose
from v2vlc_core.twin.town import MATERIAL, STYLES, Town, TownStyle, build_town, sample_vehicle
from v2vlc_core.twin.traffic import DIRS, Traffic, plan_route

SPLITS = ("train", "validate", "test", "test_heldout")
DEFAULT_STYLE = {"train": "grid", "validate": "grid", "test": "grid", "test_heldout": "suburb"}
# (x0, x1, y0, y1) here; the CPU range comes from the config via scenes.stats, which orders (x0, y0, x1, y1)
EVAL_RANGES = {"paper": (-140.0, 140.0, -40.0, 40.0),
               "cpu": (float(CPU_EVAL_RANGE[0]), float(CPU_EVAL_RANGE[2]),
                       float(CPU_EVAL_RANGE[1]), float(CPU_EVAL_RANGE[3]))}
DT = 0.1          # 10 Hz
TS_STEP = 2       # CARLA frame ids of saved frames advance by 2 (20 Hz world, every 2nd saved)
GPS_NOISE = (0.2, 0.2)  # predicted_ego_pos noise: metres, degrees
# CAV slots around the focus intersection (see _place_cavs): distance ranges (m before the entry
# line of the focus for approach / cross / oncoming, m past its exit for departed), the mix of slots for
# the third and further CAVs, the least gap between two CAVs and the farthest a CAV starts from the ego.
# The ego (first CAV) starts far enough back that the corner buildings hide the cross street from it;
# cross-street CAVs start close to the focus, inside the ego's lateral evaluation band (|y| < 28.8 m),
# where they see the cross street (as in OPV2V's intersection scenes, CAVs within 70 m of the ego).
CAV_SLOTS = {"approach": (18.0, 45.0), "cross": (4.0, 24.0), "oncoming": (6.0, 35.0), "departed": (4.0, 25.0),
             "p": {"cross": 0.45, "oncoming": 0.3, "departed": 0.25}, "min_gap": 12.0, "max_dist": 60.0}


def _scene_seed(seed: int, split: str, index: int) -> np.random.SeedSequence:
    return np.random.SeedSequence([int(seed), zlib.crc32(split.encode()), int(index)])


def _vehicle_label(x, y, yaw, length, w, h, speed_ms) -> dict:
    """OPV2V vehicle entry: location on the ground, centre offset (0,0,h/2), HALF extents, degrees."""
    return {"location": [float(x), float(y), 0.0], "center": [0.0, 0.0, float(h / 2)],
            "extent": [float(length / 2), float(w / 2), float(h / 2)],
            "angle": [0.0, float(np.rad2deg(yaw)), 0.0], "speed": float(speed_ms * 3.6)}


@dataclass
class _Scene:
    """What the phases of :func:`generate_scenario` share: the town, its focus intersection (fi, fj),
    the parked vehicles near it and the moving traffic with each vehicle's size and role."""

    town: Town
    style: TownStyle
    fi: int
    fj: int
    parked: list[dict]
    traffic: Traffic
    h0: int = 0                                        # heading of the ego's approach
    specs: list[dict] = field(default_factory=list)   # size dict per moving vehicle
    is_cav: list[bool] = field(default_factory=list)
    kinds: list[str] = field(default_factory=list)    # slot kind of each CAV


@dataclass
class _Actors:
    """Actor ids and the per-vehicle constants every frame needs."""

    moving_ids: list[int]
    parked_ids: list[int]
    cav_idx: list[int]          # index of each CAV among the moving vehicles
    static: BoxSet              # buildings, walls, trees near the focus
    p_arr: np.ndarray           # parked [x, y, l, w, h, yaw, reflectivity]
    p_labels: dict
    m_h: np.ndarray             # moving heights
    m_refl: np.ndarray          # moving reflectivities


def generate_scenario(scenario_dir, n_frames: int, rng: np.random.Generator, n_cavs: int,
                      lidar: LidarConfig, town_style: str, binary_pcd: bool = False,
                      info: dict | None = None) -> dict:
    """Generate one scenario folder; returns its stats (frames, cav ids, boxes, points).

    Phases (each draws from ``rng`` in this order, so a seed gives the same files): the town and
    its focus intersection, the CAVs around the focus, background traffic, actor ids, the start
    frame id, then per frame every CAV's scan and the traffic step."""
    style = STYLES[town_style]
    scene = _new_scene(style, rng)
    route_len = n_frames * DT * style.speed[1] + 40.0
    _place_cavs(scene, n_cavs, route_len, rng)
    if sum(scene.is_cav) < n_cavs:
        raise ConfigError(f"could not place {n_cavs} CAVs in scenario {scenario_dir}")
    _add_background_traffic(scene, n_cavs, route_len, rng)
    actors = _make_actors(scene, n_cavs, rng)
    cav_ids = [actors.moving_ids[m] for m in actors.cav_idx]

    t0 = int(rng.integers(30, 400)) * 2
    scenario_dir = Path(scenario_dir)
    write_data_protocol(scenario_dir, {
        "generator": "v2vlc_core.twin", "town_style": town_style, "fixed_delta_seconds": DT,
        "cav_ids": cav_ids, "lidar": lidar.to_dict(), **(info or {})})

    stats = {"frames": 0, "cav_frames": 0, "boxes": 0, "points": 0, "cav_ids": sorted(cav_ids),
             "cav_slots": {cid: k for cid, k in zip(cav_ids, scene.kinds)}}
    for f in range(n_frames):
        _write_frame(scenario_dir, t0 + TS_STEP * f, scene.traffic, actors, lidar, rng, binary_pcd, stats)
        stats["frames"] += 1
        scene.traffic.step(DT, rng)
    return stats


def _new_scene(style: TownStyle, rng: np.random.Generator) -> _Scene:
    """The town, its focus intersection (interior, so every approach exists; the CAVs approach it
    from different roads), the parked vehicles near it and the traffic lights."""
    town = build_town(style, rng)
    nxs, nys = len(town.xs), len(town.ys)
    fi = int(rng.integers(1, nxs - 1))
    fj = int(rng.integers(1, nys - 1))
    focus = np.array([town.xs[fi], town.ys[fj]])
    # parked vehicles: only those near the focus matter (the rest are out of every LiDAR's range)
    parked = [p for p in town.parked if np.hypot(p["x"] - focus[0], p["y"] - focus[1]) < 230.0]
    parked_boxes = np.array([[p["x"], p["y"], p["l"], p["w"], p["yaw"]] for p in parked]).reshape(-1, 5)
    lights = {(i, j): float(rng.uniform(0, 16.0)) for i in range(nxs) for j in range(nys)}
    traffic = Traffic(parked_boxes, light_period=16.0, light_offsets=lights)
    return _Scene(town, style, fi, fj, parked, traffic)


def _segment_length(town: Town, node, h: int) -> float:
    """Drivable length of the street segment that ends at ``node`` coming from heading ``h``."""
    prev = (node[0] - DIRS[h][0], node[1] - DIRS[h][1])
    return abs(town.xs[node[0]] - town.xs[prev[0]]) + abs(town.ys[node[1]] - town.ys[prev[1]]) - \
        2 * town.half_width


def _place_cavs(scene: _Scene, n_cavs: int, route_len: float, rng: np.random.Generator) -> None:
    """CAV slots around the focus intersection, as in OPV2V scenes (CAVs at the same intersection): the
    first (the ego: CAV ids ascend in spawn order, like CARLA actor ids) approaches the focus, the
    second comes from a cross street; each further one is, at random, on the other cross street, the
    oncoming car on the ego's street, or a car that already crossed the focus. Every CAV has its own
    approach (node, heading), so no two drive in a line seeing the same things; each sees what the
    others' occluders (corner buildings, trucks, walls) hide."""
    town, traffic, fi, fj = scene.town, scene.traffic, scene.fi, scene.fj
    scene.h0 = h0 = int(rng.integers(4))
    mix = CAV_SLOTS["p"]
    placed = []  # (node, heading) of the CAVs
    tries = 0
    while len(placed) < n_cavs and tries < 300:
        tries += 1
        lane = int(rng.integers(len(town.lane_offsets)))
        if not placed:
            kind = "approach"
        elif len(placed) == 1:
            kind = "cross"
        else:
            kind = list(mix)[int(rng.choice(len(mix), p=np.array(list(mix.values())) / sum(mix.values())))]
        node, h = (fi, fj), h0
        if kind == "oncoming":
            h = (h0 + 2) % 4
        elif kind == "cross":
            h = (h0 + (1 if rng.random() < 0.5 else 3)) % 4
        elif kind == "departed":  # beyond the focus, heading away from it
            h = int(rng.integers(4))
            node = (fi + DIRS[h][0], fj + DIRS[h][1])
        if (node, h) in placed and tries < 150:  # late on (a crowded town): a follower on a slot
            continue
        seg = _segment_length(town, node, h)
        lo, hi = CAV_SLOTS[kind]
        d = rng.uniform(min(lo, seg - 4.0), min(hi, seg - 3.0))
        back = seg - d if kind == "departed" else d
        if not (3.0 <= back <= seg - 3.0):
            continue
        spec = sample_vehicle(rng, scene.style.type_mix, "car")
        route = plan_route(town, node, h, lane, float(back), route_len, rng)
        x, y, _ = route.pose(0.0)
        if traffic.routes:
            cav_xy = traffic.boxes()[:len(placed), :2]
            gaps = np.hypot(cav_xy[:, 0] - x, cav_xy[:, 1] - y)
            if gaps.min() < CAV_SLOTS["min_gap"] or gaps[0] > CAV_SLOTS["max_dist"]:
                continue
        if traffic.try_add(route, 0.0, float(rng.uniform(4.0, 9.0)), spec["l"], spec["w"]):
            scene.specs.append(spec)
            scene.is_cav.append(True)
            placed.append((node, h))
            scene.kinds.append(kind)


def _add_background_traffic(scene: _Scene, n_cavs: int, route_len: float, rng: np.random.Generator) -> None:
    """Background traffic on random lanes, most of it on the streets around the focus intersection
    (queues at its lights)."""
    town, style, traffic, fi, fj = scene.town, scene.style, scene.traffic, scene.fi, scene.fj
    nxs, nys = len(town.xs), len(town.ys)
    n_moving = int(rng.integers(style.n_moving[0], style.n_moving[1] + 1))
    tries = 0
    while len(scene.is_cav) - n_cavs < n_moving and tries < 20 * n_moving:
        tries += 1
        reach = 1 if rng.random() < style.traffic_near else 2
        i = int(np.clip(fi + rng.integers(-reach, reach + 1), 0, nxs - 1))
        j = int(np.clip(fj + rng.integers(-reach, reach + 1), 0, nys - 1))
        h = int(rng.integers(4))
        if rng.random() < style.traffic_focus:
            # on one of the two streets through the focus, driving along it: the cross street's queue
            # is what a CAV there sees and the corner buildings hide from a CAV on the other street
            # (style.traffic_cross: biased to the cross street, which the corner houses hide from the ego)
            if style.traffic_cross > 0 and rng.random() < style.traffic_cross:
                h = (scene.h0 + 1 + 2 * int(rng.integers(2))) % 4
            if h % 2 == 0:
                j = fj
            else:
                i = fi
        prev = (i - DIRS[h][0], j - DIRS[h][1])
        if not (0 <= prev[0] < nxs and 0 <= prev[1] < nys):
            continue
        seg = _segment_length(town, (i, j), h)
        back = float(rng.uniform(0.0, max(seg - 6.0, 1.0)))
        spec = sample_vehicle(rng, style.type_mix)
        lane = int(rng.integers(len(town.lane_offsets)))
        route = plan_route(town, (i, j), h, lane, back, route_len, rng)
        if traffic.try_add(route, 0.0, float(rng.uniform(*style.speed)), spec["l"], spec["w"]):
            scene.specs.append(spec)
            scene.is_cav.append(False)


def _make_actors(scene: _Scene, n_cavs: int, rng: np.random.Generator) -> _Actors:
    """Actor ids (4-digit, unique; CAV ids drawn from the same pool, like CARLA actor ids) and the
    constant part of the scene: static boxes near the focus and the parked vehicles."""
    specs, parked = scene.specs, scene.parked
    ids = rng.choice(np.arange(1000, 9999), size=len(specs) + len(parked), replace=False)
    moving_ids = [int(v) for v in ids[:len(specs)]]
    # the CAVs are the first moving vehicles; they get ascending ids in spawn order, so the ego (the
    # smallest id, the OpenCOOD rule) is the first CAV
    moving_ids[:n_cavs] = sorted(moving_ids[:n_cavs])
    parked_ids = [int(v) for v in ids[len(specs):]]
    focus = (scene.town.xs[scene.fi], scene.town.ys[scene.fj])
    static = scene.town.static
    s_far = np.hypot(static.center[:, 0] - focus[0], static.center[:, 1] - focus[1]) - \
        np.hypot(static.half[:, 0], static.half[:, 1])
    static = BoxSet(*(getattr(static, f)[s_far < 240.0] for f in
                      ("center", "half", "yaw", "reflectivity", "vehicle")))
    p_arr = np.array([[p["x"], p["y"], p["l"], p["w"], p["h"], p["yaw"], p["reflectivity"]]
                      for p in parked]).reshape(-1, 7)
    p_labels = {pid: _vehicle_label(r[0], r[1], r[5], r[2], r[3], r[4], 0.0)
                for pid, r in zip(parked_ids, p_arr)}
    return _Actors(moving_ids, parked_ids, [m for m in range(len(specs)) if scene.is_cav[m]], static, p_arr,
                   p_labels, np.array([s["h"] for s in specs]), np.array([s["reflectivity"] for s in specs]))


def _write_frame(scenario_dir: Path, ts: int, traffic: Traffic, actors: _Actors, lidar: LidarConfig,
                 rng: np.random.Generator, binary_pcd: bool, stats: dict) -> None:
    """One frame: the world boxes now, then every CAV's scan and yaml (counted in ``stats``)."""
    a = actors
    mb = traffic.boxes()   # [x, y, l, w, yaw]
    n_m = len(mb)
    veh = BoxSet(
        center=np.concatenate([np.c_[mb[:, 0], mb[:, 1], a.m_h / 2],
                               np.c_[a.p_arr[:, 0], a.p_arr[:, 1], a.p_arr[:, 4] / 2]]),
        half=np.concatenate([np.c_[mb[:, 2] / 2, mb[:, 3] / 2, a.m_h / 2],
                             np.c_[a.p_arr[:, 2] / 2, a.p_arr[:, 3] / 2, a.p_arr[:, 4] / 2]]),
        yaw=np.concatenate([mb[:, 4], a.p_arr[:, 5]]),
        reflectivity=np.concatenate([a.m_refl, a.p_arr[:, 6]]),
        vehicle=np.ones(n_m + len(a.p_arr), bool))
    labels = {a.moving_ids[m]: _vehicle_label(mb[m, 0], mb[m, 1], mb[m, 4], mb[m, 2], mb[m, 3], a.m_h[m],
                                              traffic.speed_now[m]) for m in range(n_m)}
    labels.update(a.p_labels)
    world = BoxSet.concat([veh, a.static])
    for m in a.cav_idx:
        pts, meta = _cav_scan(m, mb[m], world, len(veh), a.moving_ids + a.parked_ids, labels, traffic, lidar, rng)
        write_cav_frame(scenario_dir, a.moving_ids[m], ts, pts, meta, binary=binary_pcd)
        stats["cav_frames"] += 1
        stats["boxes"] += len(meta["vehicles"])
        stats["points"] += len(pts)


def _cav_scan(m: int, box, world: BoxSet, n_veh: int, all_ids: list[int], labels: dict, traffic: Traffic,
              lidar: LidarConfig, rng: np.random.Generator):
    """(points, yaml meta) of CAV ``m`` (moving vehicle index, its box ``[x, y, l, w, yaw]``): its scan
    of the world without its own body (no own-car points; see package docs), the vehicles it hit
    (the label rule), its planned trajectory and a noisy GPS pose."""
    x, y, yaw = box[0], box[1], box[4]
    pose = sensor_pose(np.array([x, y, 0.0]), yaw, lidar)
    sel = np.ones(len(world), bool)
    sel[m] = False
    sub = BoxSet(*(getattr(world, fld)[sel] for fld in ("center", "half", "yaw", "reflectivity", "vehicle")))
    pts, obj = scan(pose[:3], yaw, sub, lidar, rng)
    hit = np.nonzero(sel)[0][obj[obj >= 0]]
    vehicles = {all_ids[vi]: labels[all_ids[vi]] for vi in np.unique(hit[hit < n_veh])}
    route, s_now = traffic.routes[m], traffic.s[m]
    plan = [[*route.pose(s_now + traffic.v[m] * 0.5 * q)[:2], traffic.v[m] * 3.6] for q in range(1, 6)]
    noisy = pose.copy()
    noisy[:2] += rng.normal(0, GPS_NOISE[0], 2)
    noisy[4] += rng.normal(0, GPS_NOISE[1])
    true_ego = [float(x), float(y), 0.0, 0.0, float(np.rad2deg(yaw)), 0.0]
    pred_ego = [float(noisy[0] - pose[0] + x), float(noisy[1] - pose[1] + y), 0.0, 0.0, float(noisy[4]), 0.0]
    meta = {"lidar_pose": [float(v) for v in pose], "true_ego_pos": true_ego,
            "predicted_ego_pos": pred_ego, "ego_speed": float(traffic.speed_now[m] * 3.6),
            "plan_trajectory": [[float(a) for a in p] for p in plan],
            "vehicles": dict(sorted(vehicles.items()))}
    return pts, meta


def generate_split(out_dir, split: str, n_scenes: int, n_frames: int, seed: int,
                   n_cavs: tuple[int, int] | int = (2, 5), lidar: LidarConfig | None = None,
                   town_style: str | None = None, binary_pcd: bool = False, progress=None) -> dict:
    """Generate ``n_scenes`` scenarios of ``n_frames`` frames into ``<out_dir>/<split>/`` (OPV2V layout).

    ``n_cavs`` is a fixed count or an inclusive ``(min, max)`` range drawn per scene; ``town_style``
    ``None`` picks by split (``DEFAULT_STYLE``: style ``grid`` for train/validate/test with per-scene
    variations, ``suburb`` for ``test_heldout``). ``progress`` is an optional callable
    ``(scene_index, n_scenes, scenario_name)``. Returns a summary dict: split_dir, scenarios, frames,
    cav_frames, boxes, points_per_scan, seconds, cav_frames_per_s, town_style and the cooperation share.
    """
    if split not in SPLITS:
        raise ConfigError(f"split must be one of {SPLITS}, got {split!r}")
    style = town_style or DEFAULT_STYLE[split]
    if style not in STYLES:
        raise ConfigError(f"town_style must be one of {sorted(STYLES)}, got {style!r}")
    if isinstance(n_cavs, (int, np.integer)):
        lo = hi = int(n_cavs)
    else:
        lo, hi = (int(v) for v in n_cavs)
    if not (1 <= lo <= hi <= 8):
        raise ConfigError(f"n_cavs must be within 1..8 (min <= max), got {n_cavs!r}")
    if int(n_scenes) < 1 or int(n_frames) < 1:
        raise ConfigError(f"n_scenes and n_frames must be >= 1, got {n_scenes}, {n_frames}")
    lidar = lidar or LidarConfig()
    split_dir = Path(out_dir) / split
    split_dir.mkdir(parents=True, exist_ok=True)
    base = _dt.datetime(2021, 8, 16, 8, 0, 0)
    summary = {"split": split, "split_dir": str(split_dir), "town_style": style, "scenarios": [],
               "frames": 0, "cav_frames": 0, "boxes": 0, "points": 0}
    start = time.perf_counter()
    for i in range(int(n_scenes)):
        rng = np.random.default_rng(_scene_seed(seed, split, i))
        n = int(rng.integers(lo, hi + 1))
        stamp = base + _dt.timedelta(hours=3 * i, seconds=int(rng.integers(0, 3 * 3600 - 60)))
        name = stamp.strftime("%Y_%m_%d_%H_%M_%S")
        if (split_dir / name).exists():
            # never mix a new scene with the CAV folders of an older run under the same name
            raise ConfigError(f"{split_dir / name}: scenario folder already exists; remove it or choose "
                              "another output folder or seed")
        if progress:
            progress(i, n_scenes, name)
        st = generate_scenario(split_dir / name, int(n_frames), rng, n, lidar, style, binary_pcd,
                               info={"seed": int(seed), "scene_index": i, "split": split})
        summary["scenarios"].append(name)
        for key in ("frames", "cav_frames", "boxes", "points"):
            summary[key] += st[key]
    summary["seconds"] = time.perf_counter() - start
    summary["cav_frames_per_s"] = summary["cav_frames"] / max(summary["seconds"], 1e-9)
    summary["points_per_scan"] = summary["points"] / max(summary["cav_frames"], 1)
    summary["cooperation_share"] = cooperation_share(split_dir, scenarios=summary["scenarios"])
    return summary


# ---------------------------------------------------------------- cooperation share
_Loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def _in_range_all_corners(loc, ext, yaw_deg, ego_pose, rng_box) -> bool:
    """True if all four BEV corners of the vehicle box lie in ``rng_box`` of the ego LiDAR frame."""
    a = np.deg2rad(yaw_deg)
    c, s = np.cos(a), np.sin(a)
    sx = np.array([1, 1, -1, -1]) * ext[0]
    sy = np.array([1, -1, 1, -1]) * ext[1]
    wx = loc[0] + c * sx - s * sy - ego_pose[0]
    wy = loc[1] + s * sx + c * sy - ego_pose[1]
    e = np.deg2rad(ego_pose[4])
    ce, se = np.cos(e), np.sin(e)
    ex = ce * wx + se * wy
    ey = -se * wx + ce * wy
    x0, x1, y0, y1 = rng_box
    return bool(np.all((ex >= x0) & (ex <= x1) & (ey >= y0) & (ey <= y1)))


def cooperation_share_from_frames(frames, ranges=None, comm_range: float = 70.0) -> dict:
    """Share of ground-truth vehicles in the ego's evaluation range that the ego does not see but a
    CAV within ``comm_range`` does.

    ``frames`` yields one dict per (scenario, timestamp): ``{cav_id: (lidar_pose (6,), vehicles)}`` with
    ``vehicles`` the OPV2V yaml mapping (id -> location/extent/angle). The ego is the smallest CAV id
    (the OpenCOOD rule); ground truth is the union of the labels of the ego and the CAVs in range,
    de-duplicated by id, boxes fully inside the range (all BEV corners); the ego itself is not counted.
    Returns per range name ``{"share", "coop_only", "total"}`` (``ranges`` defaults to ``EVAL_RANGES``).
    """
    ranges = ranges or EVAL_RANGES
    acc = {k: [0, 0] for k in ranges}
    for fr in frames:
        ego = min(fr)
        ego_pose, ego_veh = fr[ego]
        others = [c for c in fr if c != ego and
                  np.hypot(fr[c][0][0] - ego_pose[0], fr[c][0][1] - ego_pose[1]) <= comm_range]
        union = dict(ego_veh)
        coop = set()
        for c in others:
            for vid, v in fr[c][1].items():
                union.setdefault(vid, v)
                coop.add(vid)
        union.pop(ego, None)
        for vid, v in union.items():
            for name, box in ranges.items():
                if _in_range_all_corners(v["location"], v["extent"], v["angle"][1], ego_pose, box):
                    acc[name][1] += 1
                    if vid not in ego_veh and vid in coop:
                        acc[name][0] += 1
    return {k: {"share": (a / t if t else 0.0), "coop_only": a, "total": t} for k, (a, t) in acc.items()}


def _frames_from_split(split_dir, scenarios=None):
    split_dir = Path(split_dir)
    if not split_dir.is_dir():
        raise SceneFormatError(f"{split_dir}: not a folder")
    names = sorted(p.name for p in split_dir.iterdir() if p.is_dir()) if scenarios is None else sorted(scenarios)
    for scen in (split_dir / n for n in names):
        cavs = sorted(int(p.name) for p in scen.iterdir() if p.is_dir() and p.name.lstrip("-").isdigit())
        if not cavs:
            continue
        stamps = sorted(p.stem for p in (scen / str(cavs[0])).glob("*.yaml") if "additional" not in p.name)
        for ts in stamps:
            fr = {}
            for c in cavs:
                path = scen / str(c) / f"{ts}.yaml"
                try:
                    with open(path) as f:
                        d = yaml.load(f, Loader=_Loader)
                    fr[c] = (np.asarray(d["lidar_pose"], float), d.get("vehicles") or {})
                except (OSError, yaml.YAMLError, KeyError, TypeError) as exc:
                    raise SceneFormatError(f"{path}: cannot read lidar_pose/vehicles ({exc})") from exc
            yield fr


def cooperation_share(split_dir, ranges=None, comm_range: float = 70.0, scenarios=None) -> dict:
    """``cooperation_share_from_frames`` over every timestamp of the scenarios of an OPV2V split folder
    (all of them, or the names in ``scenarios``); reads only the yaml files."""
    return cooperation_share_from_frames(_frames_from_split(split_dir, scenarios), ranges, comm_range)


__all__ = ["generate_split", "generate_scenario", "cooperation_share", "cooperation_share_from_frames",
           "SPLITS", "DEFAULT_STYLE", "EVAL_RANGES", "MATERIAL"]
