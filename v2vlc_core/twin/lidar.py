"""Spinning-LiDAR simulator: vectorised ray casting against a flat ground plane and oriented boxes.

Every obstacle (building, wall, tree part, vehicle) is an oriented 3-D box that may only rotate about z.
A scan is a regular grid of ``channels x n_azimuth`` rays from one origin. Rays are never looped over in
Python: each box is first culled to the azimuth columns and beam rows it can cover (from its corners and
height as seen from the sensor), the surviving (ray, box) pairs are tested with the slab method in one
vectorised pass, and the nearest hit per ray wins (``np.minimum.at``), so occlusion is physical: nothing
behind the first surface gets a point.

Coordinates follow CARLA (x forward, y right, z up); a sensor yaw ``psi`` maps sensor x to world
``(cos psi, sin psi)`` exactly as the CARLA pose matrix does, so with zero roll/pitch the sensor frame is a
plain rotation about z plus the mount offset.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from functools import lru_cache

import numpy as np

from v2vlc_core.errors import ConfigError

GROUND = -1  # object index reported for ground returns
NO_HIT = -2


@dataclass(frozen=True)
class LidarConfig:
    """Spinning LiDAR parameters (defaults follow the OPV2V / OpenCDA CARLA sensor).

    channels: number of beams, evenly spaced in elevation from ``lower_fov`` to ``upper_fov`` (degrees).
    azimuth_resolution: degrees between columns (0.2 -> 1800 columns, 57 600 rays per rotation; OPV2V's
      1.3 M points/s at 20 Hz rotation gives ~1600-2000 columns per 32-beam rotation).
    range: maximum return distance (m). noise_std: Gaussian range noise (m).
    dropout: probability that a return is dropped at random.
    mount: LiDAR position on the car (x, y, z) in the vehicle frame (OPV2V: x=-0.5, z=1.9).
    attenuation: intensity decays as ``reflectivity * exp(-attenuation * r)`` (CARLA's model).
    vehicle_margin: vehicle returns are kept at least this far inside the box (see ``scan``).
    """

    channels: int = 32
    upper_fov: float = 2.0
    lower_fov: float = -25.0
    azimuth_resolution: float = 0.2
    range: float = 120.0
    noise_std: float = 0.02
    dropout: float = 0.05
    mount: tuple[float, float, float] = (-0.5, 0.0, 1.9)
    attenuation: float = 0.004
    vehicle_margin: float = 0.005

    def __post_init__(self):
        if int(self.channels) < 1:
            raise ConfigError(f"lidar.channels must be >= 1, got {self.channels}")
        if not self.upper_fov > self.lower_fov and self.channels > 1:
            raise ConfigError(f"lidar.upper_fov ({self.upper_fov}) must exceed lower_fov ({self.lower_fov})")
        if not (0.01 <= self.azimuth_resolution <= 10.0):
            raise ConfigError(f"lidar.azimuth_resolution must be in [0.01, 10] deg, got {self.azimuth_resolution}")
        if not self.range > 0:
            raise ConfigError(f"lidar.range must be > 0, got {self.range}")
        if self.noise_std < 0 or not (0.0 <= self.dropout < 1.0):
            raise ConfigError(f"lidar.noise_std must be >= 0 and dropout in [0, 1), got "
                              f"{self.noise_std}, {self.dropout}")
        if len(self.mount) != 3:
            raise ConfigError(f"lidar.mount must be 3 numbers, got {self.mount}")

    @property
    def n_azimuth(self) -> int:
        return int(round(360.0 / self.azimuth_resolution))

    @property
    def n_rays(self) -> int:
        return int(self.channels) * self.n_azimuth

    def to_dict(self) -> dict:
        d = asdict(self)
        d["mount"] = [float(v) for v in self.mount]
        return d


@dataclass
class BoxSet:
    """Oriented boxes in the world: centres (K,3), half sizes (K,3), yaw (K,) radians,
    reflectivity (K,) in [0,1], and ``vehicle`` (K,) bool (vehicle returns get the inside-box margin)."""

    center: np.ndarray
    half: np.ndarray
    yaw: np.ndarray
    reflectivity: np.ndarray
    vehicle: np.ndarray

    @staticmethod
    def empty() -> BoxSet:
        return BoxSet(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0), np.zeros(0, bool))

    @staticmethod
    def concat(sets: list[BoxSet]) -> BoxSet:
        return BoxSet(*(np.concatenate([getattr(s, f) for s in sets])
                        for f in ("center", "half", "yaw", "reflectivity", "vehicle")))

    def __len__(self) -> int:
        return len(self.yaw)


@lru_cache(maxsize=8)
def _ray_grid(channels: int, upper: float, lower: float, n_az: int):
    """Beam elevations (B,), column azimuths (C,) and unit directions (B*C, 3) in the sensor frame."""
    elev = np.deg2rad(np.linspace(lower, upper, channels)) if channels > 1 else np.deg2rad([lower])
    az = -np.pi + (np.arange(n_az) + 0.5) * (2 * np.pi / n_az)
    ce, se = np.cos(elev)[:, None], np.sin(elev)[:, None]
    dirs = np.stack([np.broadcast_to(ce * np.cos(az), (channels, n_az)),
                     np.broadcast_to(ce * np.sin(az), (channels, n_az)),
                     np.broadcast_to(se, (channels, n_az))], axis=-1).reshape(-1, 3)
    dirs = np.ascontiguousarray(dirs)
    dirs.setflags(write=False)
    return elev, az, dirs


def sensor_pose(location: np.ndarray, yaw: float, cfg: LidarConfig) -> np.ndarray:
    """World LiDAR pose ``[x, y, z, roll, yaw, pitch]`` (degrees) of a car at ground ``location`` (3,)
    with heading ``yaw`` (radians), using the mount offset of ``cfg``."""
    c, s = np.cos(yaw), np.sin(yaw)
    mx, my, mz = cfg.mount
    return np.array([location[0] + c * mx - s * my, location[1] + s * mx + c * my, location[2] + mz,
                     0.0, np.rad2deg(yaw), 0.0])


def cast_raw(origin: np.ndarray, yaw: float, boxes: BoxSet, cfg: LidarConfig, ground_z: float = 0.0):
    """Noise-free ray cast of one rotation from world ``origin`` (3,) with sensor heading ``yaw`` (rad).

    Returns ``(t, obj, t_exit)``, each (R,) with R = channels * n_azimuth in the order of
    ``_ray_grid`` (beam-major): ``t`` the first-hit distance (inf when nothing within range),
    ``obj`` the index of the hit box, ``GROUND`` or ``NO_HIT``, ``t_exit`` where the ray leaves the hit box.
    Phases: the ground plane, the boxes near enough in the sensor frame, the (ray, box) pairs each
    box can cover, and the slab test of those pairs with the nearest hit per ray winning.
    """
    B, C = int(cfg.channels), cfg.n_azimuth
    elev, _, dirs = _ray_grid(B, float(cfg.upper_fov), float(cfg.lower_fov), C)
    oz = float(origin[2]) - ground_z
    t, obj = _ground_hits(elev, C, oz, cfg.range)
    t_exit = t.copy()
    if len(boxes) == 0:
        return t, obj, t_exit
    near = _sensor_boxes(origin, yaw, boxes, cfg.range, oz)
    if near is None:
        return t, obj, t_exit
    pairs = _candidate_pairs(near, elev, C)
    if pairs is not None:
        _nearest_box_hits(near, *pairs, dirs, cfg.range, t, obj, t_exit)
    return t, obj, t_exit


def _ground_hits(elev: np.ndarray, n_az: int, oz: float, max_range: float):
    """(t, obj) (R,) of the flat ground alone: one distance per beam (inf above the horizon or out of
    range), ``GROUND`` where it is hit, ``NO_HIT`` elsewhere."""
    sin_e = np.sin(elev)
    with np.errstate(divide="ignore"):
        tg = np.where(sin_e < 0, -oz / np.where(sin_e < 0, sin_e, -1.0), np.inf)
    tg = np.where(tg <= max_range, tg, np.inf)
    t = np.repeat(tg, n_az).astype(float)
    obj = np.full(len(t), NO_HIT, dtype=np.int64)
    obj[np.isfinite(t)] = GROUND
    return t, obj


@dataclass
class _SensorBoxes:
    """The boxes that may be hit, in the sensor frame (rotation about z only): index into the scene's
    boxes, centre, yaw cos/sin, half extents, BEV distance d and footprint radius r, the sensor origin
    in box-local coordinates (lx, ly) and whether the sensor stands inside the footprint."""

    idx: np.ndarray
    cx: np.ndarray
    cy: np.ndarray
    cz: np.ndarray
    cb: np.ndarray
    sb: np.ndarray
    hx: np.ndarray
    hy: np.ndarray
    hz: np.ndarray
    d: np.ndarray
    r: np.ndarray
    lx: np.ndarray
    ly: np.ndarray
    inside: np.ndarray


def _sensor_boxes(origin, yaw: float, boxes: BoxSet, max_range: float, oz: float) -> _SensorBoxes | None:
    """The boxes within range and not entirely below the ground, in the sensor frame; None if none."""
    cy, sy = np.cos(yaw), np.sin(yaw)
    rel = boxes.center - np.asarray(origin, float)[None, :]
    cx_s = cy * rel[:, 0] + sy * rel[:, 1]
    cy_s = -sy * rel[:, 0] + cy * rel[:, 1]
    cz_s = rel[:, 2]
    byaw = boxes.yaw - yaw
    hx, hy, hz = boxes.half[:, 0], boxes.half[:, 1], boxes.half[:, 2]
    d = np.hypot(cx_s, cy_s)
    r = np.hypot(hx, hy)
    keep = (d - r < max_range) & (cz_s + hz > -oz - 1.0)
    idx = np.nonzero(keep)[0]
    if len(idx) == 0:
        return None
    cx_s, cy_s, cz_s, byaw, hx, hy, hz, d, r = (a[idx] for a in (cx_s, cy_s, cz_s, byaw, hx, hy, hz, d, r))
    cb, sb = np.cos(byaw), np.sin(byaw)
    lx = cb * (-cx_s) + sb * (-cy_s)   # sensor origin in box-local coordinates
    ly = -sb * (-cx_s) + cb * (-cy_s)
    inside = (np.abs(lx) <= hx + 1e-6) & (np.abs(ly) <= hy + 1e-6)
    return _SensorBoxes(idx, cx_s, cy_s, cz_s, cb, sb, hx, hy, hz, d, r, lx, ly, inside)


def _candidate_pairs(b: _SensorBoxes, elev: np.ndarray, C: int):
    """(ray, box) pairs each box can cover, without a Python loop: ``(ray, bi)`` (ray index, index
    into ``b``), or None if there is none. Azimuth columns come from the footprint corners (all of
    them when the sensor is inside the footprint), beam rows from the elevation interval of the box
    (uniform beam spacing)."""
    B = len(elev)
    sgn = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]], float)
    hx, hy, cb, sb = b.hx[:, None], b.hy[:, None], b.cb[:, None], b.sb[:, None]
    kx = b.cx[:, None] + sgn[None, :, 0] * hx * cb - sgn[None, :, 1] * hy * sb
    ky = b.cy[:, None] + sgn[None, :, 0] * hx * sb + sgn[None, :, 1] * hy * cb
    ac = np.arctan2(b.cy, b.cx)
    off = np.angle(np.exp(1j * (np.arctan2(ky, kx) - ac[:, None])))
    res = 2 * np.pi / C
    c0 = np.floor((ac + off.min(axis=1) + np.pi) / res).astype(np.int64)
    c1 = np.floor((ac + off.max(axis=1) + np.pi) / res).astype(np.int64)
    nc = np.where(b.inside, C, np.minimum(c1 - c0 + 1, C))
    c0 = np.where(b.inside, 0, c0)

    dmin = np.where(b.inside, 0.0, np.maximum(b.d - b.r, 0.0))
    dmax = b.d + b.r
    zlo, zhi = b.cz - b.hz, b.cz + b.hz
    e_hi = np.arctan2(zhi, np.where(zhi > 0, dmin, dmax))
    e_lo = np.arctan2(zlo, np.where(zlo < 0, dmin, dmax))
    if B > 1:
        step = (elev[-1] - elev[0]) / (B - 1)
        b0 = np.clip(np.ceil((e_lo - elev[0]) / step - 1e-6), 0, B - 1).astype(np.int64)
        b1 = np.clip(np.floor((e_hi - elev[0]) / step + 1e-6), 0, B - 1).astype(np.int64)
        nb = np.where(e_hi < elev[0] - 1e-9, 0, np.where(e_lo > elev[-1] + 1e-9, 0, b1 - b0 + 1))
    else:
        b0 = np.zeros(len(b.idx), np.int64)
        nb = ((e_lo <= elev[0] + 1e-9) & (e_hi >= elev[0] - 1e-9)).astype(np.int64)
    nb = np.maximum(nb, 0)
    npair = nb * nc
    total = int(npair.sum())
    if total == 0:
        return None
    starts = np.cumsum(npair) - npair
    bi = np.repeat(np.arange(len(b.idx)), npair)
    k = np.arange(total) - starts[bi]
    ncb = nc[bi]
    ray = (b0[bi] + k // ncb) * C + (c0[bi] + k % ncb) % C
    return ray, bi


def _nearest_box_hits(b: _SensorBoxes, ray: np.ndarray, bi: np.ndarray, dirs: np.ndarray, max_range: float,
                      t: np.ndarray, obj: np.ndarray, t_exit: np.ndarray) -> None:
    """Slab test of the (ray, box) pairs in box-local coordinates; the nearest hit per ray (ground
    included, already in ``t``) wins and writes ``t``, ``obj`` and ``t_exit`` in place."""
    dx, dy, dz = dirs[ray, 0], dirs[ray, 1], dirs[ray, 2]
    cbb, sbb = b.cb[bi], b.sb[bi]
    ldx = cbb * dx + sbb * dy
    ldy = -sbb * dx + cbb * dy
    tn, tf = _slab(b.lx[bi], ldx, b.hx[bi])
    tn2, tf2 = _slab(b.ly[bi], ldy, b.hy[bi])
    tn = np.maximum(tn, tn2)
    tf = np.minimum(tf, tf2)
    tn2, tf2 = _slab(np.full(len(ray), 0.0) - b.cz[bi], dz, b.hz[bi])
    tn = np.maximum(tn, tn2)
    tf = np.minimum(tf, tf2)
    hit = (tn <= tf) & (tn > 1e-6) & (tn <= max_range)
    if not hit.any():
        return
    ray, tn, tf, bi = ray[hit], tn[hit], tf[hit], bi[hit]
    np.minimum.at(t, ray, tn)
    win = tn == t[ray]
    obj[ray[win]] = b.idx[bi[win]]
    t_exit[ray[win]] = tf[win]


def _slab(o: np.ndarray, dcomp: np.ndarray, h: np.ndarray):
    """Entry/exit distances of rays ``o + t * d`` through the slab ``|x| <= h`` (one axis)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dcomp
        t1 = (-h - o) * inv
        t2 = (h - o) * inv
    parallel = dcomp == 0
    if parallel.any():
        inside = np.abs(o) <= h
        t1 = np.where(parallel, np.where(inside, -np.inf, np.inf), t1)
        t2 = np.where(parallel, np.where(inside, np.inf, -np.inf), t2)
    return np.minimum(t1, t2), np.maximum(t1, t2)


def scan(origin: np.ndarray, yaw: float, boxes: BoxSet, cfg: LidarConfig, rng: np.random.Generator,
         ground_z: float = 0.0, ground_reflectivity: float = 0.3):
    """One noisy LiDAR rotation. Returns ``(points (N,4) float32 [x,y,z,intensity] in the sensor frame,
    obj (N,) int64)`` where ``obj`` is the index of the box each point hit, or ``GROUND``.

    Range noise is Gaussian (``noise_std``) and a random ``dropout`` share of returns is removed. For
    vehicle returns the noise is folded into the body (``t + |n| + vehicle_margin``, capped at the middle
    of the ray's path through the box) so that every vehicle return lies strictly inside its box: the
    label rule "at least one point inside the box" then agrees exactly with which object the ray hit.
    The random draws do not depend on the scene (one normal and one uniform per ray), so a scan is
    reproducible from the generator state alone.
    """
    t, obj, t_exit = cast_raw(origin, yaw, boxes, cfg, ground_z)
    R = len(t)
    noise = rng.normal(0.0, cfg.noise_std, R) if cfg.noise_std > 0 else np.zeros(R)
    keep_u = rng.random(R)
    refl_jitter = rng.random(R)
    valid = np.isfinite(t) & (keep_u >= cfg.dropout)
    ii = np.nonzero(valid)[0]
    tv, ov = t[ii], obj[ii]
    is_box = ov >= 0
    veh = np.zeros(len(ii), bool)
    veh[is_box] = boxes.vehicle[ov[is_box]]
    tn = tv + noise[ii]
    tveh = np.minimum(tv + np.abs(noise[ii]) + cfg.vehicle_margin, 0.5 * (tv + t_exit[ii]))
    tn = np.where(veh, tveh, tn)
    _, _, dirs = _ray_grid(int(cfg.channels), float(cfg.upper_fov), float(cfg.lower_fov), cfg.n_azimuth)
    pts = dirs[ii] * tn[:, None]
    refl = np.full(len(ii), ground_reflectivity)
    refl[is_box] = boxes.reflectivity[ov[is_box]]
    inten = np.clip(refl * (0.9 + 0.2 * refl_jitter[ii]) * np.exp(-cfg.attenuation * tv), 0.0, 1.0)
    out = np.empty((len(ii), 4), np.float32)
    out[:, :3] = pts
    out[:, 3] = inten
    return out, ov
