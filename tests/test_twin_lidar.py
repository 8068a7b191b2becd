"""Ray caster: analytic hit distances, physical occlusion, vehicle returns inside their box."""

import numpy as np
import pytest

from v2vlc_core.errors import ConfigError
from v2vlc_core.twin.lidar import GROUND, BoxSet, LidarConfig, cast_raw, scan, sensor_pose


def _boxes(rows, vehicle=None):
    rows = np.asarray(rows, float).reshape(-1, 7)  # cx, cy, cz, hx, hy, hz, yaw
    k = len(rows)
    veh = np.ones(k, bool) if vehicle is None else np.asarray(vehicle, bool)
    return BoxSet(rows[:, :3], rows[:, 3:6], rows[:, 6], np.full(k, 0.7), veh)


def _box_mask(points, row, origin=(0.0, 0.0, 1.9)):
    """Points (sensor frame of an unrotated sensor at ``origin``) inside a world box row."""
    cx, cy, cz, hx, hy, hz, yaw = row
    d = points[:, :3].astype(float) + np.asarray(origin) - np.array([cx, cy, cz])
    c, s = np.cos(yaw), np.sin(yaw)
    lx, ly = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
    return (np.abs(lx) <= hx) & (np.abs(ly) <= hy) & (np.abs(d[:, 2]) <= hz)


FLAT = LidarConfig(channels=3, upper_fov=1.0, lower_fov=-1.0, azimuth_resolution=0.5,
                   noise_std=0.0, dropout=0.0)


def test_single_box_front_face_at_analytic_distance():
    boxes = _boxes([[10.0, 0.0, 1.0, 1.0, 1.0, 1.0, 0.0]])
    t, obj, t_exit = cast_raw(np.array([0.0, 0.0, 1.0]), 0.0, boxes, FLAT)
    hit = obj == 0
    assert hit.sum() > 0
    from v2vlc_core.twin.lidar import _ray_grid
    _, _, dirs = _ray_grid(3, 1.0, -1.0, FLAT.n_azimuth)
    # every ray that hits comes in through the face x = 9, and leaves through x = 11
    np.testing.assert_allclose(t[hit] * dirs[hit, 0], 9.0, atol=1e-9)
    assert np.all(t_exit[hit] > t[hit]) and np.all(t_exit[hit] * dirs[hit, 0] <= 11.0 + 1e-9)
    # the face spans |y| <= 1 at x = 9: the hit azimuths are exactly those columns
    az = np.arctan2(dirs[:, 1], dirs[:, 0])
    expected = (np.abs(9.0 * np.tan(az)) <= 1.0) & (np.cos(az) > 0) & (np.abs(dirs[:, 2]) < 0.5)
    expected &= np.abs(9.0 / np.cos(az) * dirs[:, 2] / np.hypot(dirs[:, 0], dirs[:, 1])) <= 1.0
    np.testing.assert_array_equal(hit, expected)
    # ground: the -1 deg beam from 1 m height meets z = 0 at 1 / sin(1 deg)
    ground = obj == GROUND
    np.testing.assert_allclose(t[ground], 1.0 / np.sin(np.deg2rad(1.0)), rtol=1e-9)
    assert np.all(np.isinf(t[(obj != 0) & (obj != GROUND)]))


def test_hits_invariant_under_world_rotation():
    """A sensor turned by psi and a box placed and turned with it give the same ranges."""
    psi = 0.7
    c, s = np.cos(psi), np.sin(psi)
    origin = np.array([3.0, -2.0, 1.9])
    base = _boxes([[12.0, 3.0, 1.0, 2.0, 1.0, 1.0, 0.3]])
    t0, o0, _ = cast_raw(np.array([0.0, 0.0, 1.9]), 0.0, base, FLAT)
    cx, cy = 12.0 * c - 3.0 * s + origin[0], 12.0 * s + 3.0 * c + origin[1]
    turned = _boxes([[cx, cy, 1.0, 2.0, 1.0, 1.0, 0.3 + psi]])
    t1, o1, _ = cast_raw(origin, psi, turned, FLAT)
    np.testing.assert_array_equal(o0, o1)
    np.testing.assert_allclose(t0[o0 == 0], t1[o1 == 0], rtol=1e-9)


def test_box_fully_behind_wall_gets_no_points():
    cfg = LidarConfig()
    rng = np.random.default_rng(0)
    car = [20.0, 0.0, 0.75, 2.25, 0.95, 0.75, 0.0]
    wall = [12.0, 0.0, 2.0, 0.15, 10.0, 2.0, 0.0]
    origin = np.array([0.0, 0.0, 1.9])
    pts, obj = scan(origin, 0.0, _boxes([car]), cfg, rng)
    assert _box_mask(pts, car).sum() > 20  # visible without the wall
    pts, obj = scan(origin, 0.0, _boxes([car, wall], vehicle=[True, False]), cfg, rng)
    assert not np.any(obj == 0)
    assert _box_mask(pts, car).sum() == 0
    assert np.any(obj == 1)
    # nothing at all beyond the wall inside its angular shadow
    behind = (pts[:, 0] > 12.2) & (np.abs(pts[:, 1]) < 5.0)  # ground there is shadowed too
    assert not behind.any()


def test_vehicle_returns_inside_their_box_and_ranges_limited():
    cfg = LidarConfig(noise_std=0.05)
    rng = np.random.default_rng(1)
    cars = [[8.0, 3.0, 0.75, 2.25, 0.95, 0.75, 0.4], [-15.0, -6.0, 1.1, 2.6, 1.05, 1.1, 1.2]]
    pts, obj = scan(np.array([0.0, 0.0, 1.9]), 0.0, _boxes(cars), cfg, rng)
    for k, row in enumerate(cars):
        inside = _box_mask(pts, row)
        assert (obj == k).sum() > 0
        np.testing.assert_array_equal(inside, obj == k)
    assert pts.dtype == np.float32 and pts.shape[1] == 4
    assert np.all((pts[:, 3] >= 0) & (pts[:, 3] <= 1))
    assert np.linalg.norm(pts[:, :3], axis=1).max() <= cfg.range + 0.3


def test_default_scan_size_and_pose():
    cfg = LidarConfig()
    assert cfg.n_rays == 32 * 1800
    pose = sensor_pose(np.array([10.0, 5.0, 0.0]), np.pi / 2, cfg)
    np.testing.assert_allclose(pose, [10.0, 4.5, 1.9, 0.0, 90.0, 0.0], atol=1e-12)
    with pytest.raises(ConfigError):
        LidarConfig(channels=0)
    with pytest.raises(ConfigError):
        LidarConfig(dropout=1.5)
