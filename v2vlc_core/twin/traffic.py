"""Traffic on the road grid: lane-following routes with turns at intersections, and a 10 Hz stepper.

A route is a polyline (arc-length parametrised) through the grid graph: straight lane pieces between
intersections and quadratic-Bezier turn arcs inside them (no U-turns). Vehicles advance along their route
at their own speed; a vehicle whose next pose would overlap another vehicle (BEV boxes with a margin)
waits that step, so boxes never intersect (which keeps LiDAR labels unambiguous).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from v2vlc_core.twin.town import Town

DIRS = {0: (1, 0), 1: (0, 1), 2: (-1, 0), 3: (0, -1)}  # heading index -> grid step (+x, +y, -x, -y)


def _fwd(h: int) -> np.ndarray:
    return np.array(DIRS[h], float)


def _right(h: int) -> np.ndarray:
    a = h * np.pi / 2
    return np.array([-np.sin(a), np.cos(a)]).round(12)


@dataclass
class Route:
    """Arc-length parametrised polyline ``pts`` (P,2) with cumulative lengths ``s`` (P,)."""

    pts: np.ndarray
    s: np.ndarray
    stops: list = None  # (arc length of an intersection entry line, heading axis 0:x 1:y, node)

    @staticmethod
    def from_points(pts: list, entries=()) -> Route:
        """Route through ``pts``; ``entries`` are (point index, axis, node) of intersection entry lines."""
        p = np.asarray(pts, float)
        seg = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        stops = [(float(seg[i]), ax, node) for i, ax, node in entries]
        keep = np.concatenate([[True], np.diff(seg) > 1e-6])
        return Route(p[keep], seg[keep], stops)

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def pose(self, s: float) -> tuple[float, float, float]:
        """(x, y, yaw) at arc length ``s`` (clamped to the route); yaw from a 1.5 m chord around ``s``."""
        s = min(max(float(s), 0.0), self.length)
        a, b = max(s - 0.75, 0.0), min(s + 0.75, self.length)
        if b - a < 1e-6:
            a, b = float(self.s[-2]), float(self.s[-1])
        q = np.array([s, a, b])
        i = np.clip(np.searchsorted(self.s, q, side="right") - 1, 0, len(self.s) - 2)
        seg = self.s[i + 1] - self.s[i]
        u = ((q - self.s[i]) / np.where(seg > 0, seg, 1.0))[:, None]
        p = self.pts[i] * (1 - u) + self.pts[i + 1] * u
        return float(p[0, 0]), float(p[0, 1]), float(np.arctan2(p[2, 1] - p[1, 1], p[2, 0] - p[1, 0]))


def plan_route(town: Town, node: tuple[int, int], heading: int, lane: int, start_back: float,
               min_length: float, rng: np.random.Generator) -> Route:
    """Route that starts ``start_back`` metres before the entry of intersection ``node`` (i, j) while
    heading ``heading`` (0:+x, 1:+y, 2:-x, 3:-y) in travel lane ``lane`` and drives through the grid
    (random straight / left / right choices, never leaving the grid) for at least ``min_length`` m."""
    hw = town.half_width
    nxs, nys = len(town.xs), len(town.ys)

    def centre(n):
        return np.array([town.xs[n[0]], town.ys[n[1]]])

    off = town.lane_offsets[lane]
    c = centre(node)
    entry = c + off * _right(heading) - hw * _fwd(heading)
    pts = [entry - start_back * _fwd(heading), entry]
    entries = [(1, heading % 2, node)]
    length = start_back
    h = heading
    while True:
        opts = []
        for turn, nh in (("straight", h), ("left", (h - 1) % 4), ("right", (h + 1) % 4)):
            nn = (node[0] + DIRS[nh][0], node[1] + DIRS[nh][1])
            if 0 <= nn[0] < nxs and 0 <= nn[1] < nys:
                opts.append((turn, nh, nn))
        if not opts:
            break
        w = np.array([{"straight": 0.5, "left": 0.25, "right": 0.25}[o[0]] for o in opts])
        turn, nh, nn = opts[int(rng.choice(len(opts), p=w / w.sum()))]
        c = centre(node)
        exit_ = c + off * _right(nh) + hw * _fwd(nh)
        if turn != "straight":
            ctrl = c + off * _right(h) + off * _right(nh)
            p0 = pts[-1]
            u = np.linspace(0, 1, 9)[1:, None]
            pts.extend(list((1 - u) ** 2 * p0 + 2 * u * (1 - u) * ctrl + u ** 2 * exit_))
        else:
            pts.append(exit_)
        nxt = centre(nn) + off * _right(nh) - hw * _fwd(nh)
        pts.append(nxt)
        entries.append((len(pts) - 1, nh % 2, nn))
        length += float(np.linalg.norm(nxt - exit_)) + 2 * hw
        node, h = nn, nh
        if length >= min_length:
            break
    if length < min_length:  # grid edge: run on a little past the last intersection
        pts.append(pts[-1] + (min_length - length + 5.0) * _fwd(h))
    return Route.from_points(pts, entries)


def obb_overlap(a: np.ndarray, b: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """Separating-axis BEV overlap test of box ``a`` (5,) [x, y, l, w, yaw] against boxes ``b`` (M,5),
    each grown by ``margin`` on every side. Returns (M,) bool."""
    if len(b) == 0:
        return np.zeros(0, bool)

    def axes(yaw):
        return np.stack([np.cos(yaw), np.sin(yaw)], -1), np.stack([-np.sin(yaw), np.cos(yaw)], -1)

    d = b[:, :2] - a[None, :2]
    ha = np.array([a[2] / 2 + margin, a[3] / 2 + margin])
    hb = np.stack([b[:, 2] / 2 + margin, b[:, 3] / 2 + margin], -1)
    a1, a2 = axes(np.array(a[4]))
    b1, b2 = axes(b[:, 4])
    sep = np.zeros(len(b), bool)
    for ax in (np.broadcast_to(a1, b1.shape), np.broadcast_to(a2, b1.shape), b1, b2):
        ra = ha[0] * np.abs(ax @ a1) + ha[1] * np.abs(ax @ a2)
        rb = hb[:, 0] * np.abs(np.sum(ax * b1, -1)) + hb[:, 1] * np.abs(np.sum(ax * b2, -1))
        sep |= np.abs(np.sum(d * ax, -1)) > ra + rb
    return ~sep


class Traffic:
    """Moving vehicles (each with a route, arc position and speed) next to static parked vehicles."""

    def __init__(self, parked_boxes: np.ndarray, margin: float = 0.4, parked_margin: float = 0.15,
                 light_period: float = 16.0, light_offsets: dict | None = None):
        # traffic lights: at every intersection the x-axis roads are green for the first half of the
        # period, the y-axis roads for the second half (per-node offsets de-synchronise them)
        self.time = 0.0
        self.light_period = light_period
        self.light_offsets = light_offsets or {}
        self.parked = np.asarray(parked_boxes, float).reshape(-1, 5)  # [x, y, l, w, yaw]
        self.margin = margin
        self.parked_margin = parked_margin  # small: a truck in its lane passes a parked truck
        self.routes: list[Route] = []
        self.s: list[float] = []
        self.v: list[float] = []
        self.size: list[tuple[float, float]] = []
        self.speed_now: list[float] = []
        self._cur = np.zeros((0, 5))  # current boxes, updated as vehicles move
        self._pradius = 0.5 * np.hypot(self.parked[:, 2], self.parked[:, 3])

    def boxes(self) -> np.ndarray:
        """(N,5) [x, y, l, w, yaw] of the moving vehicles now."""
        return self._cur.copy()

    def _blocked(self, box: np.ndarray, skip: int = -1) -> bool:
        """Whether ``box`` overlaps a parked vehicle or a moving one other than ``skip``."""
        x, y = box[0], box[1]
        ra = 0.5 * np.hypot(box[2], box[3])
        cur = self._cur
        # bounding-circle prefilter, so the exact SAT test only runs for close pairs
        near = np.hypot(cur[:, 0] - x, cur[:, 1] - y) < ra + 0.5 * np.hypot(cur[:, 2], cur[:, 3]) + \
            2 * self.margin
        if 0 <= skip < len(near):
            near[skip] = False
        pn = np.hypot(self.parked[:, 0] - x, self.parked[:, 1] - y) < \
            ra + self._pradius + 2 * self.parked_margin
        return bool((near.any() and obb_overlap(box, cur[near], self.margin).any()) or
                    (pn.any() and obb_overlap(box, self.parked[pn], self.parked_margin).any()))

    def try_add(self, route: Route, s0: float, speed: float, length: float, width: float) -> bool:
        """Add a vehicle at arc ``s0`` of ``route`` unless it would overlap anything; True if added."""
        x, y, yaw = route.pose(s0)
        box = np.array([x, y, length, width, yaw])
        if self._blocked(box):
            return False
        self._cur = np.concatenate([self._cur, box[None]])
        self.routes.append(route)
        self.s.append(float(s0))
        self.v.append(float(speed))
        self.size.append((float(length), float(width)))
        self.speed_now.append(float(speed))
        return True

    def green(self, node, axis: int) -> bool:
        """Whether roads along ``axis`` (0: x, 1: y) have green at intersection ``node`` now."""
        ph = ((self.time + self.light_offsets.get(node, 0.0)) % self.light_period) < self.light_period / 2
        return ph if axis == 0 else not ph

    def step(self, dt: float, rng: np.random.Generator) -> None:
        """Advance every vehicle by ``speed * dt``; it stops at a red light's entry line, and waits when
        the move would overlap another vehicle."""
        for k in rng.permutation(len(self.routes)):
            r = self.routes[k]
            ns = min(self.s[k] + self.v[k] * dt, r.length)
            half_l = self.size[k][0] / 2
            for s_e, ax, node in r.stops or ():
                if self.s[k] + half_l <= s_e + 0.5 and ns + half_l > s_e and not self.green(node, ax):
                    ns = max(self.s[k], s_e - half_l - 0.5)
                    break
            if ns <= self.s[k]:
                self.speed_now[k] = 0.0
                continue
            x, y, yaw = r.pose(ns)
            box = np.array([x, y, self.size[k][0], self.size[k][1], yaw])
            if self._blocked(box, skip=k):
                self.speed_now[k] = 0.0
                continue
            self.speed_now[k] = (ns - self.s[k]) / dt
            self.s[k] = ns
            self._cur[k] = box
        self.time += dt
