"""Procedural towns: a road grid with lanes and intersections, buildings, walls, trees, parked vehicles.

Two styles (``STYLES``):
- ``grid`` (style A, the "CARLA towns" role): Manhattan-like dense blocks of 38-65 m, narrow streets
  (one or two lanes per direction plus parking on both sides), tall buildings close to the sidewalk, dense
  curb-side parking with vans and trucks.
- ``suburb`` (style B, the held-out "Culver City" role): long 70-110 m blocks, wider roads (one or two
  lanes per direction plus parking, wider sidewalks), low detached houses set back behind front yards,
  garden walls / hedges along most lots, trees and sparser parking.

Roads run along x (at ``ys``) and along y (at ``xs``); intersections are their crossings. Traffic is
right-hand in CARLA's frame (x forward, y right): a car heading ``h`` keeps its lane on the side of
``right(h) = (-sin h, cos h)``. The ground is the plane z = 0 and vehicle locations sit on it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from v2vlc_core.errors import ConfigError
from v2vlc_core.twin.lidar import BoxSet

# vehicle classes: (name, length range, width range, height range, share)
VEHICLE_TYPES = {
    "car": ((4.2, 4.9), (1.8, 2.0), (1.4, 1.6)),
    "suv": ((4.6, 5.0), (1.9, 2.0), (1.7, 1.85)),
    "van": ((5.0, 5.5), (2.0, 2.2), (2.0, 2.4)),
    "truck": ((7.5, 10.0), (2.4, 2.55), (3.0, 3.5)),
    "bus": ((11.0, 12.0), (2.5, 2.55), (3.1, 3.3)),
}


@dataclass(frozen=True)
class TownStyle:
    """Numbers that define a town style; every range is sampled per scene (the style's variations)."""

    name: str
    n_roads: tuple[int, int]          # roads per axis (inclusive range)
    block_pitch: tuple[float, float]  # distance between neighbouring road centre lines
    lanes_per_dir: tuple[int, int]  # travel lanes per direction (inclusive range)
    lane_width: float
    parking_width: float
    sidewalk: float
    lot_size: tuple[float, float]     # lot subdivision size range
    building_setback: tuple[float, float]
    building_height: tuple[float, float]
    building_fill: tuple[float, float]  # footprint share of a lot (per axis)
    empty_lot: float                  # probability that a lot has no building
    wall_prob: float                  # probability of a front wall / fence on a lot
    wall_height: tuple[float, float]
    tree_prob: float
    parked_prob: tuple[float, float]  # occupancy of a curb parking slot
    type_mix: dict = field(default_factory=dict)  # vehicle class -> share
    n_moving: tuple[int, int] = (20, 30)
    speed: tuple[float, float] = (5.0, 11.0)
    traffic_near: float = 0.7  # share of moving vehicles spawned within one intersection of the focus
    traffic_focus: float = 0.5  # share spawned on the two streets through the focus intersection
    traffic_cross: float = 0.0  # of those, extra share put on the street crossing the ego's
    # off-street parking, seen from the street only through a gap in the front wall / hedge:
    driveway_prob: float = 0.0   # a lot has a car in a front-yard driveway (needs a deep setback)
    lot_parking: float = 0.0     # probability that an empty lot is a walled parking lot
    lot_fill: tuple[float, float] = (0.5, 0.9)  # occupancy of a parking lot's bays
    curb_mix: dict = field(default_factory=dict)  # class mix of curb parking (empty: ``type_mix``);
    # delivery vans and trucks at the curb are what hides parked cars from a LiDAR at 1.9 m


STYLES: dict[str, TownStyle] = {
    "grid": TownStyle(
        name="grid", n_roads=(6, 7), block_pitch=(38.0, 65.0), lanes_per_dir=(1, 2), lane_width=3.5,
        parking_width=2.6, sidewalk=3.0, lot_size=(14.0, 28.0), building_setback=(0.0, 1.5),
        building_height=(9.0, 45.0), building_fill=(0.85, 1.0), empty_lot=0.08, wall_prob=0.25,
        wall_height=(2.0, 3.0), tree_prob=0.05, parked_prob=(0.25, 0.45),
        type_mix={"car": 0.45, "suv": 0.2, "van": 0.18, "truck": 0.11, "bus": 0.06}, n_moving=(60, 80),
        speed=(5.0, 10.0), lot_parking=0.8,
        curb_mix={"car": 0.38, "suv": 0.17, "van": 0.25, "truck": 0.15, "bus": 0.05}),
    "suburb": TownStyle(
        name="suburb", n_roads=(5, 6), block_pitch=(70.0, 110.0), lanes_per_dir=(1, 2), lane_width=3.5,
        parking_width=2.6, sidewalk=3.5, lot_size=(20.0, 34.0), building_setback=(7.0, 10.0),
        building_height=(3.5, 9.0), building_fill=(0.5, 0.8), empty_lot=0.1, wall_prob=0.85,
        wall_height=(2.0, 2.8), tree_prob=0.45, parked_prob=(0.12, 0.25),
        type_mix={"car": 0.5, "suv": 0.22, "van": 0.15, "truck": 0.08, "bus": 0.05}, n_moving=(40, 55),
        speed=(6.0, 13.0), traffic_near=0.85, driveway_prob=0.75, traffic_focus=0.9, traffic_cross=0.5,
        curb_mix={"car": 0.4, "suv": 0.2, "van": 0.25, "truck": 0.12, "bus": 0.03}),
}

MATERIAL = {"building": (0.45, 0.75), "wall": (0.35, 0.6), "tree": (0.15, 0.3), "vehicle": (0.55, 0.95)}


@dataclass
class Town:
    """A generated town: road geometry, static obstacles and parked vehicles."""

    style: TownStyle
    xs: np.ndarray   # x of the roads running along y
    ys: np.ndarray   # y of the roads running along x
    half_width: float   # carriageway half width (lanes + parking)
    lane_offsets: np.ndarray  # lateral offsets of the travel lanes (right of the centre line)
    static: BoxSet   # buildings, walls, trees
    parked: list[dict]  # parked vehicles: dict(type, l, w, h, x, y, yaw)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        return float(self.xs[0]), float(self.ys[0]), float(self.xs[-1]), float(self.ys[-1])


def sample_vehicle(rng: np.random.Generator, mix: dict, kind: str | None = None) -> dict:
    """Draw a vehicle class from ``mix`` (or use ``kind``) and its length/width/height."""
    if kind is None:
        names = list(mix)
        p = np.array([mix[n] for n in names], float)
        kind = names[int(rng.choice(len(names), p=p / p.sum()))]
    (l0, l1), (w0, w1), (h0, h1) = VEHICLE_TYPES[kind]
    return {"type": kind, "l": float(rng.uniform(l0, l1)), "w": float(rng.uniform(w0, w1)),
            "h": float(rng.uniform(h0, h1)),
            "reflectivity": float(rng.uniform(*MATERIAL["vehicle"]))}


def build_town(style: TownStyle | str, rng: np.random.Generator) -> Town:
    """Generate a town of ``style`` (a ``TownStyle`` or a key of ``STYLES``) from ``rng``."""
    if isinstance(style, str):
        if style not in STYLES:
            raise ConfigError(f"town_style must be one of {sorted(STYLES)}, got {style!r}")
        style = STYLES[style]
    nx = int(rng.integers(style.n_roads[0], style.n_roads[1] + 1))
    ny = int(rng.integers(style.n_roads[0], style.n_roads[1] + 1))
    xs = np.concatenate([[0.0], np.cumsum(rng.uniform(*style.block_pitch, nx - 1))])
    ys = np.concatenate([[0.0], np.cumsum(rng.uniform(*style.block_pitch, ny - 1))])
    xs -= xs.mean()
    ys -= ys.mean()
    lanes = int(rng.integers(style.lanes_per_dir[0], style.lanes_per_dir[1] + 1))
    hw = lanes * style.lane_width + style.parking_width
    lane_offsets = (np.arange(lanes) + 0.5) * style.lane_width

    centers, halves, yaws, refl = [], [], [], []
    offstreet: list[dict] = []  # vehicles parked in driveways and parking lots

    def add(cx, cy, cz, hx, hy, hz, yaw, material):
        centers.append((cx, cy, cz))
        halves.append((hx, hy, hz))
        yaws.append(yaw)
        refl.append(rng.uniform(*MATERIAL[material]))

    # blocks between neighbouring roads (the outer ring is built up too, so the town has no open edge)
    bx = np.concatenate([[xs[0] - style.block_pitch[0]], xs, [xs[-1] + style.block_pitch[0]]])
    by = np.concatenate([[ys[0] - style.block_pitch[0]], ys, [ys[-1] + style.block_pitch[0]]])
    m = hw + style.sidewalk
    for i in range(len(bx) - 1):
        for j in range(len(by) - 1):
            x0, x1 = bx[i] + m, bx[i + 1] - m
            y0, y1 = by[j] + m, by[j + 1] - m
            if x1 - x0 < 6 or y1 - y0 < 6:
                continue
            for lot in _split_lots((x0, y0, x1, y1), style.lot_size, rng):
                _fill_lot(lot, (x0, y0, x1, y1), style, rng, add, offstreet)
    static = BoxSet(np.array(centers, float).reshape(-1, 3), np.array(halves, float).reshape(-1, 3),
                    np.array(yaws, float), np.array(refl, float), np.zeros(len(yaws), bool))
    town = Town(style, xs, ys, hw, lane_offsets, static, [])
    town.parked = _park(town, rng) + offstreet
    return town


def _split_lots(rect, size, rng):
    """Recursive random split of a block into lots whose sides are within ``size`` (roughly)."""
    x0, y0, x1, y1 = rect
    w, h = x1 - x0, y1 - y0
    if w <= size[1] and h <= size[1]:
        return [rect]
    if w >= h:
        n = max(2, int(round(w / rng.uniform(*size))))
        cuts = np.sort(rng.uniform(0.15, 0.85, n - 1)) if n > 2 else np.array([rng.uniform(0.35, 0.65)])
        xs = np.concatenate([[x0], x0 + cuts * w, [x1]])
        parts = [(xs[k], y0, xs[k + 1], y1) for k in range(len(xs) - 1)]
    else:
        n = max(2, int(round(h / rng.uniform(*size))))
        cuts = np.sort(rng.uniform(0.15, 0.85, n - 1)) if n > 2 else np.array([rng.uniform(0.35, 0.65)])
        ys = np.concatenate([[y0], y0 + cuts * h, [y1]])
        parts = [(x0, ys[k], x1, ys[k + 1]) for k in range(len(ys) - 1)]
    out = []
    for p in parts:
        if p[2] - p[0] > 2 * size[1] or p[3] - p[1] > 2 * size[1]:
            out.extend(_split_lots(p, size, rng))
        elif (p[2] - p[0]) > size[1] * 1.4 and (p[3] - p[1]) > size[1] * 1.4:
            out.extend(_split_lots(p, size, rng))
        else:
            out.append(p)
    return out


def _side_frame(s, lot):
    """Street side ``s`` of ``lot``: (point on the lot boundary at the side's start, unit vector along the
    side, unit vector into the lot, side length)."""
    x0, y0, x1, y1 = lot
    if s == "x0":
        return np.array([x0, y0]), np.array([0.0, 1.0]), np.array([1.0, 0.0]), y1 - y0
    if s == "x1":
        return np.array([x1, y0]), np.array([0.0, 1.0]), np.array([-1.0, 0.0]), y1 - y0
    if s == "y0":
        return np.array([x0, y0]), np.array([1.0, 0.0]), np.array([0.0, 1.0]), x1 - x0
    return np.array([x0, y1]), np.array([1.0, 0.0]), np.array([0.0, -1.0]), x1 - x0


def _wall(add, p0, along, inward, a, b, height):
    """Front wall / hedge along a street side from ``a`` to ``b`` m (0.3 m inside the lot boundary)."""
    if b - a < 0.5:
        return
    c = p0 + along * (a + b) / 2 + inward * 0.3
    hx, hy = ((b - a) / 2, 0.15) if along[0] else (0.15, (b - a) / 2)
    add(c[0], c[1], height / 2, hx, hy, height / 2, 0.0, "wall")


def _parked_at(rng, mix, kind, centre, yaw):
    v = sample_vehicle(rng, mix, kind)
    v.update(x=float(centre[0]), y=float(centre[1]), yaw=float(yaw))
    return v


def _fill_lot(lot, block, style, rng, add, offstreet):
    """A building (set back from the street side of the lot), maybe a front wall or hedge (with a gap
    where a driveway car stands in the front yard), maybe a tree; an empty lot may be a walled parking
    lot. Off-street vehicles go to ``offstreet``; they are visible from the street only through the
    wall's gaps, i.e. mostly to a car passing right by (the cooperation the twin must exhibit)."""
    x0, y0, x1, y1 = lot
    bx0, by0, bx1, by1 = block
    # street sides of this lot (sides that touch the block boundary)
    sides = [s for s, on in (("x0", abs(x0 - bx0) < 1e-6), ("x1", abs(x1 - bx1) < 1e-6),
                             ("y0", abs(y0 - by0) < 1e-6), ("y1", abs(y1 - by1) < 1e-6)) if on]
    sb = rng.uniform(*style.building_setback)
    ix0 = x0 + (sb if "x0" in sides else 1.0)
    ix1 = x1 - (sb if "x1" in sides else 1.0)
    iy0 = y0 + (sb if "y0" in sides else 1.0)
    iy1 = y1 - (sb if "y1" in sides else 1.0)
    built = ix1 - ix0 > 3 and iy1 - iy0 > 3 and rng.random() >= style.empty_lot
    gaps: dict = {}  # street side -> (a, b) opening in its wall
    if built:
        _building(lot, sides, sb, (ix0, iy0, ix1, iy1), style, rng, add, offstreet, gaps)
    elif sides and x1 - x0 > 14 and y1 - y0 > 14 and rng.random() < style.lot_parking:
        _parking_lot(lot, sides[0], style, rng, offstreet, gaps)
    for s in sides:  # garden walls / fences / hedges along the street sides of the lot
        if s not in gaps and rng.random() >= style.wall_prob:
            continue
        wh = rng.uniform(*style.wall_height)
        p0, along, inward, length = _side_frame(s, lot)
        g0, g1 = gaps.get(s, (length, length))
        _wall(add, p0, along, inward, 0.5, min(g0, length - 0.5), wh)
        _wall(add, p0, along, inward, max(g1, 0.5), length - 0.5, wh)
    if sides and rng.random() < style.tree_prob:
        _sidewalk_tree(lot, sides[0], style, rng, add)


def _building(lot, sides, sb, inner, style, rng, add, offstreet, gaps):
    """The lot's building inside ``inner`` (the lot less its setbacks), pushed against the street
    side so that it occludes the corner; maybe a driveway car in the front yard, nose to the house,
    between wall line and building (its wall gap goes to ``gaps``)."""
    ix0, iy0, ix1, iy1 = inner
    fx, fy = rng.uniform(*style.building_fill, 2)
    w, h = (ix1 - ix0) * fx, (iy1 - iy0) * fy
    cx = ix0 + w / 2 if "x0" in sides else (ix1 - w / 2 if "x1" in sides else (ix0 + ix1) / 2)
    cy = iy0 + h / 2 if "y0" in sides else (iy1 - h / 2 if "y1" in sides else (iy0 + iy1) / 2)
    hz = rng.uniform(*style.building_height) / 2
    add(cx, cy, hz, w / 2, h / 2, hz, 0.0, "building")
    if sides and sb >= 6.8 and rng.random() < style.driveway_prob:
        s = sides[int(rng.integers(len(sides)))]
        p0, along, inward, length = _side_frame(s, lot)
        v = sample_vehicle(rng, style.type_mix, ["car", "suv", "suv", "van"][int(rng.integers(4))])
        if length > v["w"] + 6.0 and v["l"] + 1.2 < sb - 0.3:
            u = rng.uniform(2.5 + v["w"] / 2, length - 2.5 - v["w"] / 2)
            c = p0 + along * u + inward * (0.9 + v["l"] / 2)
            v.update(x=float(c[0]), y=float(c[1]), yaw=float(np.arctan2(inward[1], inward[0])))
            offstreet.append(v)
            gaps[s] = (u - v["w"] / 2 - 0.9, u + v["w"] / 2 + 0.9)


def _parking_lot(lot, s, style, rng, offstreet, gaps):
    """Walled parking lot: bays of 2.6 m x 5.5 m in rows parallel to street side ``s``, an entrance
    gap on that side (into ``gaps``), an aisle behind it; parked cars go to ``offstreet``."""
    x0, y0, x1, y1 = lot
    p0, along, inward, length = _side_frame(s, lot)
    depth = abs(float(np.dot(np.array([x1 - x0, y1 - y0]), inward)))
    occ = rng.uniform(*style.lot_fill)
    ent = rng.uniform(3.0, length - 9.0)
    gaps[s] = (ent, ent + 6.0)
    yaw_bay = float(np.arctan2(inward[1], inward[0]))
    row = 1.0
    while row + 5.5 <= depth - 1.0:
        for k in range(int((length - 2.0) // 2.7)):
            if rng.random() >= occ:
                continue
            kind = "van" if rng.random() < 0.15 else ("suv" if rng.random() < 0.3 else "car")
            u = 1.0 + 2.7 * k + 1.35
            if row < 7.0 and ent - 1.5 < u < ent + 7.5:
                continue  # keep the entrance drive clear
            c = p0 + along * u + inward * (row + 2.75)
            yaw = yaw_bay if rng.random() < 0.5 else yaw_bay + np.pi
            offstreet.append(_parked_at(rng, style.type_mix, kind, c, yaw))
        row += 5.5 + (6.5 if (row // 5.5) % 2 == 0 else 0.0)  # back-to-back rows, then an aisle


def _sidewalk_tree(lot, s, style, rng, add):
    """A tree on the sidewalk edge of street side ``s`` of the lot: trunk + canopy."""
    x0, y0, x1, y1 = lot
    u = rng.uniform(0.2, 0.8)
    if s in ("x0", "x1"):
        x = (x0 - style.sidewalk * 0.5) if s == "x0" else (x1 + style.sidewalk * 0.5)
        y = y0 + u * (y1 - y0)
    else:
        y = (y0 - style.sidewalk * 0.5) if s == "y0" else (y1 + style.sidewalk * 0.5)
        x = x0 + u * (x1 - x0)
    top = rng.uniform(4.0, 7.0)
    add(x, y, 1.5, 0.2, 0.2, 1.5, 0.0, "tree")
    cr = rng.uniform(1.2, 2.2)
    add(x, y, (3.0 + top) / 2, cr, cr, (top - 3.0) / 2, float(rng.uniform(0, np.pi / 2)), "tree")


def _park(town: Town, rng: np.random.Generator) -> list[dict]:
    """Parked vehicles in the curb lanes of every road segment, clear of the intersections."""
    st = town.style
    occ = rng.uniform(*st.parked_prob)
    off = town.half_width - st.parking_width / 2
    clear = town.half_width + 5.0
    out = []
    for axis, lines, cross in (("x", town.ys, town.xs), ("y", town.xs, town.ys)):
        for c in lines:
            for a, b in zip(cross[:-1], cross[1:]):
                for side in (1.0, -1.0):
                    s = a + clear + rng.uniform(0, 3)
                    while True:
                        v = sample_vehicle(rng, st.curb_mix or st.type_mix)
                        gap = rng.uniform(0.8, 2.5)
                        if s + v["l"] > b - clear:
                            break
                        if rng.random() < occ:
                            along = s + v["l"] / 2
                            lat = c + side * (off + (st.parking_width / 2 - v["w"] / 2 - 0.1) * 0.5)
                            # face the traffic of that side (right-hand traffic)
                            if axis == "x":
                                yaw = 0.0 if side > 0 else np.pi
                                v.update(x=along, y=lat, yaw=yaw)
                            else:
                                yaw = -np.pi / 2 if side > 0 else np.pi / 2
                                v.update(x=lat, y=along, yaw=yaw)
                            out.append(v)
                        s += v["l"] + gap
    return out
