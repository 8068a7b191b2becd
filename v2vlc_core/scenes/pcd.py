"""PCD point-cloud files as OPV2V stores them (Open3D writer), read and written without Open3D.

Open3D writes `FIELDS x y z rgb` (all `F`, size 4) and packs an 8-bit colour into the `rgb` float:
the little-endian bytes are `[b, g, r, 0]`, i.e. the uint32 `r << 16 | g << 8 | b` reinterpreted
as float32 (ascii files print that float with `%.10g`). OPV2V keeps the LiDAR intensity in the
colour, so intensity = r / 255 on reading and r = g = b = round(intensity * 255) on writing.
The reader also accepts an explicit `intensity` field, `rgba`, integer-typed colour fields and
binary data; `binary_compressed` is rejected with a clear error.
"""

from pathlib import Path

import numpy as np

from ..errors import SceneFormatError

_HEADER_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT",
                "POINTS", "DATA")
_NP_TYPES = {("F", 4): "<f4", ("F", 8): "<f8", ("U", 1): "u1", ("U", 2): "<u2", ("U", 4): "<u4",
             ("I", 1): "i1", ("I", 2): "<i2", ("I", 4): "<i4", ("U", 8): "<u8", ("I", 8): "<i8"}


def _parse_header(raw: bytes, path) -> tuple[dict, int]:
    """Header fields and the byte offset where the data starts."""
    header: dict = {}
    pos = 0
    while True:
        end = raw.find(b"\n", pos)
        if end < 0:
            raise SceneFormatError(f"{path}: PCD header has no DATA line")
        line = raw[pos:end].decode("ascii", errors="replace").strip()
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        key = key.upper()
        if key not in _HEADER_KEYS:
            raise SceneFormatError(f"{path}: unknown PCD header line {line!r}")
        header[key] = values
        if key == "DATA":
            return header, pos


def _layout(header: dict, path):
    """(names, numpy dtype of one record) from FIELDS/SIZE/TYPE/COUNT."""
    try:
        names = header["FIELDS"]
        n = len(names)
        sizes = [int(v) for v in header.get("SIZE", ["4"] * n)]
        types = [v.upper() for v in header.get("TYPE", ["F"] * n)]
        counts = [int(v) for v in header.get("COUNT", ["1"] * n)]
    except (KeyError, ValueError) as err:
        raise SceneFormatError(f"{path}: bad PCD header ({err})") from None
    if not (len(sizes) == len(types) == len(counts) == n):
        raise SceneFormatError(f"{path}: PCD FIELDS/SIZE/TYPE/COUNT lengths differ")
    fields = []
    for i, (name, size, typ, count) in enumerate(zip(names, sizes, types, counts)):
        if (typ, size) not in _NP_TYPES:
            raise SceneFormatError(f"{path}: unsupported PCD field {name} TYPE {typ} SIZE {size}")
        # '_' padding fields may repeat; give every field a unique numpy name.
        fields.append((f"f{i}_{name}", _NP_TYPES[(typ, size)], (count,) if count > 1 else ()))
    for axis in "xyz":
        if axis not in names:
            raise SceneFormatError(f"{path}: PCD has no '{axis}' field (FIELDS {' '.join(names)})")
    return names, types, np.dtype(fields)


def _num_points(header: dict, path) -> int:
    try:
        if "POINTS" in header:
            return int(header["POINTS"][0])
        return int(header["WIDTH"][0]) * int(header.get("HEIGHT", ["1"])[0])
    except (KeyError, ValueError, IndexError):
        raise SceneFormatError(f"{path}: PCD header has no valid POINTS/WIDTH") from None


def read_pcd(path) -> np.ndarray:
    """Read a PCD file into `(N, 4) float32 [x, y, z, intensity]`.

    Intensity comes from an `intensity` field when present, else from the red channel of an
    `rgb`/`rgba` field (r / 255, as OPV2V stores it), else zeros. Raises `SceneFormatError`
    naming the file for anything unreadable.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise SceneFormatError(f"{path}: cannot read PCD file ({err.strerror})") from None
    header, start = _parse_header(raw, path)
    names, types, dtype = _layout(header, path)
    n = _num_points(header, path)
    mode = header["DATA"][0].lower() if header["DATA"] else "ascii"
    if mode == "binary_compressed":
        raise SceneFormatError(f"{path}: PCD 'DATA binary_compressed' is not supported; "
                               "re-save it as ascii or binary")
    if mode == "binary":
        need = n * dtype.itemsize
        if len(raw) - start < need:
            raise SceneFormatError(f"{path}: PCD binary data truncated "
                                   f"({len(raw) - start} bytes, {need} expected for {n} points)")
        rec = np.frombuffer(raw, dtype=dtype, count=n, offset=start)
        cols = {name: rec[key] for name, key in zip(names, dtype.names)}
    elif mode == "ascii":
        cols = _read_ascii(raw[start:], names, types, dtype, n, path)
    else:
        raise SceneFormatError(f"{path}: unknown PCD DATA mode {mode!r}")
    out = np.zeros((n, 4), dtype=np.float32)
    for j, axis in enumerate("xyz"):
        out[:, j] = cols[axis]
    if "intensity" in cols:
        inten = np.asarray(cols["intensity"])
        # 8-bit integer intensities are 0..255; floats are taken as they are.
        out[:, 3] = inten / 255.0 if inten.dtype == np.uint8 else inten
    elif "rgb" in cols or "rgba" in cols:
        packed = np.asarray(cols["rgb"] if "rgb" in cols else cols["rgba"])
        if packed.dtype.kind == "f":
            packed = packed.astype(np.float32).view(np.uint32)
        packed = packed.astype(np.uint32)
        out[:, 3] = ((packed >> 16) & 0xFF).astype(np.float32) / np.float32(255.0)
    return out


def _read_ascii(text: bytes, names, types, dtype, n, path) -> dict:
    """Columns of an ascii PCD body; each field of count 1 becomes one column."""
    widths = [int(np.prod(dtype[k].shape)) if dtype[k].shape else 1 for k in dtype.names]
    ncol = sum(widths)
    try:
        values = np.array(text.split(), dtype=np.float64) if n else np.zeros(0)
    except ValueError:
        raise SceneFormatError(f"{path}: PCD ascii data holds a non-numeric value") from None
    if values.size < n * ncol:
        raise SceneFormatError(f"{path}: PCD ascii data truncated "
                               f"({values.size} values, {n * ncol} expected for {n} points)")
    table = values[: n * ncol].reshape(n, ncol)
    cols, c = {}, 0
    for name, typ, key, w in zip(names, types, dtype.names, widths):
        col = table[:, c] if w == 1 else table[:, c:c + w]
        if typ == "F":
            col = col.astype(np.float32)
        else:
            col = col.astype(dtype[key].base)
        cols[name] = col
        c += w
    return cols


def _pack_grey(intensity: np.ndarray) -> np.ndarray:
    """Open3D's colour packing for the grey colour (i, i, i): uint32 viewed as float32."""
    v = np.round(np.clip(intensity.astype(np.float64), 0.0, 1.0) * 255.0).astype(np.uint32)
    return ((v << 16) | (v << 8) | v).view(np.float32)


def write_pcd(path, points: np.ndarray, binary: bool = False) -> None:
    """Write `(N, 4) [x, y, z, intensity]` points as an Open3D-style PCD (`FIELDS x y z rgb`).

    xyz are stored as float32 (ascii with `%.10g`, which round-trips float32 exactly); the
    intensity is quantised to 8 bits in the grey colour, as OPV2V's files hold it.
    """
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] < 4:
        raise SceneFormatError(f"{path}: write_pcd needs (N, 4) points, got shape {pts.shape}")
    n = len(pts)
    xyz = pts[:, :3].astype(np.float32)
    rgb = _pack_grey(pts[:, 3])
    header = ("# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z rgb\n"
              "SIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
              f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\n"
              f"DATA {'binary' if binary else 'ascii'}\n")
    table = np.empty((n, 4), dtype=np.float32)
    table[:, :3] = xyz
    table[:, 3] = rgb
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        if binary:
            f.write(table.astype("<f4").tobytes())
        elif n:
            # One C-level format call for the whole body (fast; %.10g as Open3D prints it).
            f.write((("%.10g %.10g %.10g %.10g\n" * n) % tuple(table.astype(np.float64).ravel()
                                                               .tolist())).encode("ascii"))
