"""PCD reader/writer: Open3D layout, ascii/binary round trips, rgb intensity, errors."""

import numpy as np
import pytest

from v2vlc_core.errors import SceneFormatError
from v2vlc_core.scenes.pcd import read_pcd, write_pcd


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
