"""PCD reader/writer: Open3D layout, ascii/binary round trips, rgb intensity, errors."""

import numpy as np
import pytest

from v2vlc_core.errors import SceneFormatError
from v2vlc_core.scenes.pcd import _format_rows, _format_rows_reference, _pack_grey, read_pcd, write_pcd


def _points(n=500, seed=0):
    rng = np.random.default_rng(seed)
    p = (rng.normal(size=(n, 4)) * 30).astype(np.float32)
    p[:, 3] = rng.integers(0, 256, n) / 255.0  # exactly representable 8-bit intensities
    return p


@pytest.mark.parametrize("binary", [False, True])
def test_round_trip_exact_xyz_and_8bit_intensity(tmp_path, binary):
    p = _points()
    write_pcd(tmp_path / "a.pcd", p, binary=binary)
    q = read_pcd(tmp_path / "a.pcd")
    assert q.dtype == np.float32 and q.shape == p.shape
    assert np.array_equal(q[:, :3], p[:, :3])  # bit-exact float32
    assert np.abs(q[:, 3] - p[:, 3]).max() < 1e-6


def test_header_is_open3d_style(tmp_path):
    write_pcd(tmp_path / "a.pcd", _points(3))
    lines = (tmp_path / "a.pcd").read_text().splitlines()
    assert lines[1:11] == ["VERSION 0.7", "FIELDS x y z rgb", "SIZE 4 4 4 4", "TYPE F F F F",
                           "COUNT 1 1 1 1", "WIDTH 3", "HEIGHT 1", "VIEWPOINT 0 0 0 1 0 0 0",
                           "POINTS 3", "DATA ascii"]


def test_intensity_quantised_like_open3d(tmp_path):
    p = np.array([[0, 0, 0, 0.5], [1, 1, 1, 0.1], [2, 2, 2, 1.0], [3, 3, 3, 0.0]], np.float32)
    write_pcd(tmp_path / "a.pcd", p)
    q = read_pcd(tmp_path / "a.pcd")
    assert np.allclose(q[:, 3], np.round(p[:, 3] * 255) / 255)


def test_hand_written_open3d_rgb_file(tmp_path):
    # Open3D packs bytes [b, g, r, 0] (uint32 r<<16|g<<8|b) into a float and prints %.10g.
    rows, expect = [], []
    for i, (r, g, b) in enumerate([(200, 200, 200), (17, 3, 250), (255, 0, 0), (0, 9, 9)]):
        f = np.array([(r << 16) | (g << 8) | b], np.uint32).view(np.float32)[0]
        rows.append(f"{i}.5 -{i}.25 {i * 0.1:.10g} {float(f):.10g}")
        expect.append(r / 255)
    text = ("# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z rgb\n"
            "SIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH 4\nHEIGHT 1\n"
            "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 4\nDATA ascii\n" + "\n".join(rows) + "\n")
    (tmp_path / "o3d.pcd").write_text(text)
    q = read_pcd(tmp_path / "o3d.pcd")
    assert np.allclose(q[:, 3], expect, atol=1e-7)
    assert np.allclose(q[:, 0], [0.5, 1.5, 2.5, 3.5]) and np.allclose(q[:, 1], [-0.25, -1.25, -2.25, -3.25])


def test_intensity_field_binary_with_extra_fields(tmp_path):
    rec = np.zeros(3, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"),
                             ("ring", "<u2")])
    rec["x"], rec["intensity"], rec["ring"] = [1, 2, 3], [0.25, 0.5, 0.75], [7, 8, 9]
    head = ("VERSION 0.7\nFIELDS x y z intensity ring\nSIZE 4 4 4 4 2\nTYPE F F F F U\n"
            "COUNT 1 1 1 1 1\nWIDTH 3\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 3\nDATA binary\n")
    (tmp_path / "b.pcd").write_bytes(head.encode() + rec.tobytes())
    q = read_pcd(tmp_path / "b.pcd")
    assert np.allclose(q[:, 0], [1, 2, 3]) and np.allclose(q[:, 3], [0.25, 0.5, 0.75])


def test_empty_cloud(tmp_path):
    write_pcd(tmp_path / "e.pcd", np.zeros((0, 4), np.float32))
    assert read_pcd(tmp_path / "e.pcd").shape == (0, 4)


def test_errors_name_the_file(tmp_path):
    write_pcd(tmp_path / "c.pcd", _points(10), binary=True)
    raw = (tmp_path / "c.pcd").read_bytes()
    (tmp_path / "trunc.pcd").write_bytes(raw[:-20])
    with pytest.raises(SceneFormatError, match="trunc.pcd.*truncated"):
        read_pcd(tmp_path / "trunc.pcd")
    (tmp_path / "comp.pcd").write_bytes(raw.replace(b"DATA binary", b"DATA binary_compressed"))
    with pytest.raises(SceneFormatError, match="comp.pcd.*binary_compressed"):
        read_pcd(tmp_path / "comp.pcd")
    (tmp_path / "junk.pcd").write_text("hello world\n")
    with pytest.raises(SceneFormatError, match="junk.pcd"):
        read_pcd(tmp_path / "junk.pcd")
    with pytest.raises(SceneFormatError, match="missing.pcd"):
        read_pcd(tmp_path / "missing.pcd")
    write_pcd(tmp_path / "t.pcd", _points(5))
    txt = (tmp_path / "t.pcd").read_text()
    (tmp_path / "nan.pcd").write_text(txt.rsplit("\n", 3)[0] + "\n1 2 abc 4\n")
    with pytest.raises(SceneFormatError, match="nan.pcd"):
        read_pcd(tmp_path / "nan.pcd")


# --- fast ascii writer: byte equality with the plain "%.10g" formatter -------------------------

def _table(xyz, rgb=None):
    """(N, 4) float32 table: xyz as given, rgb the grey packing of random 8-bit intensities."""
    xyz = np.asarray(xyz, np.float32).reshape(-1, 3)
    t = np.empty((len(xyz), 4), np.float32)
    t[:, :3] = xyz
    if rgb is None:
        r = np.arange(len(xyz), dtype=np.uint32) % 256
        rgb = (r * 0x010101).view(np.float32)
    t[:, 3] = rgb
    return t


def _assert_same(table):
    fast, ref = _format_rows(table), _format_rows_reference(table)
    if fast != ref:  # name the first differing row
        for i, (a, b) in enumerate(zip(fast.split(b"\n"), ref.split(b"\n"))):
            assert a == b, f"row {i}: {a!r} != {b!r} (values {table[i].tolist()})"
    assert fast == ref


def _ties():
    """float32 values whose 10-digit rounding is an exact tie: m * 2**(-d-1), m odd."""
    out = []
    for d in range(3, 14):
        lo = -(-2 * 10**9 // 5**d)
        hi = min(2 * 10**10 // 5**d, 2**24)
        ms = [m for m in range(lo | 1, hi, 2)][:40]
        out += [m * 2.0 ** (-d - 1) for m in ms]
    return np.array(out)


def test_fast_rows_match_reference_on_scan_like_points():
    rng = np.random.default_rng(1)
    _assert_same(_table(rng.normal(size=(30000, 3)) * 40))
    _assert_same(_table(rng.uniform(-120, 120, size=(20000, 3))))


def test_fast_rows_match_reference_across_magnitudes_and_specials():
    rng = np.random.default_rng(2)
    mags = 10.0 ** rng.uniform(-12, 14, size=60000) * rng.choice([-1, 1], 60000)
    powers = np.array([10.0**k for k in range(-46, 39)], np.float32)
    near = np.concatenate([powers, np.nextafter(powers, np.float32(np.inf)),
                           np.nextafter(powers, np.float32(0)), -powers])
    ints = rng.integers(-10**7, 10**7, size=3000).astype(np.float32)
    specials = np.array([0.0, -0.0, np.nan, -np.nan, np.inf, -np.inf, 1e-8, -1e-8, 1e6, -1e6,
                         1e-45, -1e-45, 1e-40, 3.4028235e38, -3.4028235e38, 1.17549435e-38,
                         1e-4, 9.9999e-5, 0.0001000001, 9999999999.0, 1e10, 0.1, 0.5, 1.0,
                         -0.0001234567891, -0.0009999999, 123456789.0, 4294967296.0],
                        np.float32)
    ties = _ties()
    vals = np.concatenate([mags, near, ints, specials, ties, -ties]).astype(np.float32)
    assert len(ties) > 300
    vals = np.concatenate([vals, np.zeros((-len(vals)) % 3, np.float32)])
    _assert_same(_table(vals))
    _assert_same(_table(rng.permutation(vals)))


def test_fast_rows_match_reference_on_random_bit_patterns():
    rng = np.random.default_rng(3)
    bits = rng.integers(0, 2**32, size=(40000, 4), dtype=np.uint64).astype(np.uint32)
    # every float32: all exponents, subnormals, NaN payloads; also odd rgb values (not grey)
    _assert_same(bits.view(np.float32))


def test_fast_rows_near_rounding_ties():
    # values whose 11th significant digit sits next to a half, from a dense random sample
    rng = np.random.default_rng(4)
    v = rng.uniform(-1000, 1000, 400000).astype(np.float32)
    a = np.abs(v).astype(np.float64)
    scaled = a * 10.0 ** (9 - np.floor(np.log10(a)))
    v = v[np.abs(scaled - np.floor(scaled) - 0.5) < 2e-3]
    assert len(v) > 500
    _assert_same(_table(v[: len(v) // 3 * 3]))


def test_all_256_intensities_and_rgb_column(tmp_path):
    r = np.arange(256, dtype=np.uint32)
    t = _table(np.zeros((256, 3)) + np.arange(256)[:, None] * 0.25, (r * 0x010101).view(np.float32))
    _assert_same(t)
    p = np.zeros((256, 4), np.float32)
    p[:, 3] = r / 255.0
    write_pcd(tmp_path / "i.pcd", p)
    q = read_pcd(tmp_path / "i.pcd")
    assert np.array_equal(np.round(q[:, 3] * 255), r.astype(np.float32))


def test_write_pcd_file_bytes_equal_reference(tmp_path):
    rng = np.random.default_rng(5)
    p = rng.normal(size=(3000, 4)) * 25  # float64 input, intensities out of [0, 1] get clipped
    p[:5, :3] = [[0.0, -0.0, 1e-8], [1e6, -1e6, 1e12], [np.nan, np.inf, -np.inf],
                 [-0.0001234567891, 3e-5, 2.5], [7.0, -7.0, 1e-4]]
    p[5, 3] = np.nan
    p[6:10, 3] = [0.0, 1.0, 0.5, 1 / 255]
    write_pcd(tmp_path / "r.pcd", p)
    raw = (tmp_path / "r.pcd").read_bytes()
    head, body = raw.split(b"DATA ascii\n")
    table = np.empty((len(p), 4), np.float32)
    table[:, :3] = p[:, :3].astype(np.float32)
    table[:, 3] = _pack_grey(p[:, 3])
    assert body == _format_rows_reference(table)
    assert head.endswith(b"POINTS 3000\n")


def test_fast_rows_small_and_empty():
    assert _format_rows(np.zeros((0, 4), np.float32)) == b""
    for n in (1, 2, 3, 7):
        _assert_same(_table(np.linspace(-3.3, 3.3, 3 * n)))
