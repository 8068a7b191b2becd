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


# --- fast ascii body -------------------------------------------------------------------------
# `"%.10g" % float(v)` per value costs ~0.5 us in Python, ~100 ms for a 54k-point scan. Instead
# each value becomes a left-aligned string of at most 16 bytes held in two little-endian uint64
# words, built by vectorised word arithmetic and table look-ups; rows of words are dumped and the
# NUL padding is dropped by one C-level `bytes.translate`.
# Digits: %.10g prints fixed notation with 10 significant digits when the decimal exponent X of
# the rounded value is in [-4, 9]. The float64 |v| * 10**(9 - X) has at most two roundings (error
# < 3e-6 on a value below 1e10), so rint() of it is the correctly rounded significand unless it
# lies within 1e-5 of a half or next to 1e9 / 1e10; those few values are redone with exact int64
# arithmetic on v = m * 2**e (half-even on the exact remainder, as Python's correctly rounded
# formatter does). Anything else (exponent form, NaN/inf, subnormals) is formatted by Python
# itself, so every byte matches "%.10g".

_U = np.uint64
_POW5 = 5 ** np.arange(14, dtype=np.int64)


def _build_static_tables() -> dict:
    t = {}
    # first k bytes of a 16-byte string (k = 0..16), low and high word; their complements
    t["mlo"] = np.array([(1 << (8 * min(k, 8))) - 1 for k in range(17)], dtype=_U)
    t["mhi"] = np.array([(1 << (8 * max(k - 8, 0))) - 1 for k in range(17)], dtype=_U)
    t["nmlo"], t["nmhi"] = ~t["mlo"], ~t["mhi"]
    # a '.' (decimal point) or ' ' (separator) at byte k; nothing at k = 16
    for name, ch in (("dot", 0x2E), ("sp", 0x20)):
        t[name + "lo"] = np.array([ch << (8 * k) if k < 8 else 0 for k in range(17)], dtype=_U)
        t[name + "hi"] = np.array([ch << (8 * (k - 8)) if 8 <= k < 16 else 0
                                   for k in range(17)], dtype=_U)
    t["has_dot"] = (np.arange(17) < 16).astype(np.intp)
    # per float32 sign+exponent t = bits >> 23: with the power of ten XG <= |v| (|v| in
    # [2**E, 2**(E+1)) holds at most one power of ten, so X is XG or XG + 1) the scale
    # 10**(9 - XG); NaN where no fixed-notation X is possible.
    scale = np.full(512, np.nan)
    xg = np.zeros(512, np.int64)
    for ti in range(512):
        ex = ti & 0xFF
        if 0 < ex < 255:
            e2 = ex - 127
            # 10**k <= 2**e2 < 10**(k+1); for e2 < 0, 2**e2 = 5**-e2 / 10**-e2
            k = len(str(2 ** e2)) - 1 if e2 >= 0 else len(str(5 ** -e2)) - 1 + e2
            xg[ti] = k
            if -5 <= k <= 9:
                scale[ti] = 10.0 ** (9 - k)
    t["scale"], t["xg"] = scale, xg
    # key2 = 2 * t + (scaled >= 1e10) -> multiplier (1, 0.1 or NaN) and key = sign * 14 + X + 4
    big = np.arange(1024) & 1
    ti = np.arange(1024) >> 1
    x = xg[ti] + big
    valid = np.isfinite(scale[ti]) & (x >= -4) & (x <= 9)
    t["mult"] = np.where(valid, np.where(big == 1, 0.1, 1.0), np.nan)
    t["key"] = np.where(valid, (ti >> 8) * 14 + x + 4, 0).astype(np.intp)
    t["key_valid"] = valid
    # per key: X + 1, the point position (16 when X < 0: no point), prefix "-" / "0.00..."
    keys = np.arange(28)
    kx = keys % 14 - 4
    t["x1"] = (kx + 1).astype(np.intp)
    t["jx"] = np.where(kx >= 0, kx + 1, 16).astype(np.intp)
    pre = [("-" if k >= 14 else "") + ("0." + "0" * (-x - 1) if x < 0 else "")
           for k, x in zip(keys, kx)]
    t["pre"] = np.array([int.from_bytes(p.encode(), "little") for p in pre], dtype=_U)
    t["plen"] = np.array([len(p) for p in pre], dtype=np.intp)
    t["sh"] = (8 * t["plen"]).astype(_U)
    t["shc"] = (63 - 8 * t["plen"]).astype(_U)
    return t


_T = _build_static_tables()
_TABLES: dict = {}


def _tables() -> dict:
    """Lazily built: 4 ascii digits of 0..9999 as a word, significant digits per group, rgb."""
    if not _TABLES:
        k = np.arange(10000, dtype=np.int64)
        words = np.zeros(10000, _U)
        tz = np.zeros(10000, np.int64)
        seen = np.zeros(10000, bool)
        for j in range(3, -1, -1):
            k, r = np.divmod(k, 10)
            words |= (r + 48).astype(_U) << _U(8 * j)
            seen |= r != 0
            tz += ~seen
        nz = np.arange(10000) != 0
        rgb = np.zeros((256, 2), "<u8")
        for r in range(256):
            txt = _g10_python(np.array([r * 0x010101], np.uint32).view(np.float32)[0]) + b"\n"
            rgb[r] = np.frombuffer(txt.ljust(16, b"\0"), "<u8")  # at most "2.350988562e-38\n"
        _TABLES.update(dig=words, dig2=words >> _U(16), dig16=words << _U(16),
                       # significant digits of the 10 digits g0 g1 g2 (2 + 4 + 4): the max
                       # over the groups of where the group's last non-zero digit sits
                       # (a zero significand prints "0")
                       nsig0=np.where(nz, 2 - tz, 1).astype(np.uint8),
                       nsig1=np.where(nz, 6 - tz, 0).astype(np.uint8),
                       nsig2=np.where(nz, 10 - tz, 0).astype(np.uint8), rgb=rgb)
    return _TABLES


def _g10_python(value) -> bytes:
    return ("%.10g" % float(value)).encode("ascii")  # noqa: UP031 (as the reference prints)


def _scaled(m, e, x):
    """floor and half-even rounding of m * 2**e * 10**(9 - x), exactly, in int64."""
    d = 9 - x
    q = m * _POW5[d]  # < 2**24 * 5**13 < 2**55
    s = -(d + e)
    sp = np.maximum(s, 0)
    fl = q >> sp
    rem = q - (fl << sp)
    half = (np.int64(1) << sp) >> 1
    up = (sp > 0) & ((rem > half) | ((rem == half) & ((fl & 1) == 1)))
    fl = fl << np.maximum(-s, 0)
    return fl, fl + up


def _exact(bits, key2):
    """(ok, significand, key) by exact arithmetic for the values the float path is unsure of."""
    sign = (bits >> 31).astype(np.int64)
    x = _T["xg"][key2 >> 1] + (key2 & 1)
    ok = _T["key_valid"][key2]
    m = ((bits & 0x7FFFFF) | 0x800000).astype(np.int64)
    e = ((bits >> 23) & 0xFF).astype(np.int64) - 150
    x = np.where(ok, x, 0)
    fl, _ = _scaled(m, e, x)
    x = np.where(fl < 10**9, x - 1, np.where(fl >= 10**10, x + 1, x))  # guess off by one
    ok &= (x >= -4) & (x <= 9)
    x = np.where(ok, x, 0)
    fl, sig = _scaled(m, e, x)
    ok &= (fl >= 10**9) & (fl < 10**10)
    carry = sig == 10**10  # rounding reached an 11th digit: one power of ten more
    sig[carry] = 10**9
    x[carry] += 1
    ok &= x <= 9
    zero = (bits & 0x7FFFFFFF) == 0  # +-0 print as "0" / "-0"
    ok |= zero
    sig[zero | ~ok] = 0
    x[zero | ~ok] = 0
    return ok, sig.astype(np.float64), (sign * 14 + x + 4).astype(np.intp)


def _g10_words(v: np.ndarray, chunk: int = 12288):
    """"%.10g" of each float32 of `v`, left-aligned in 16 bytes: (low word, high word, length)."""
    t, tb = _T, _tables()
    bits = v.view(np.uint32)
    key2 = (bits >> np.uint32(23)).astype(np.intp)
    with np.errstate(invalid="ignore"):  # signalling NaNs
        y = np.abs(v).astype(np.float64) * np.take(t["scale"], key2)
    key2 += key2
    key2 += y >= 1e10
    y *= np.take(t["mult"], key2)
    key = np.take(t["key"], key2)
    sig = np.rint(y)
    sure = np.abs(y - sig) < 0.49999  # float error < 3e-6
    sure &= np.abs(y - 5.5e9) < 4.5e9 - 2  # NaN (no fixed notation) is unsure too
    u = np.flatnonzero(~sure)
    slow = ()
    if len(u):
        ok, sig[u], key[u] = _exact(bits[u], key2[u])
        slow = u[~ok]
    n = len(v)
    a_all, b_all = np.empty(n, _U), np.empty(n, _U)
    len_all = np.empty(n, np.intp)
    # the word arithmetic runs on chunks whose temporaries stay in cache
    for c0 in range(0, n, chunk):
        s, k = sig[c0:c0 + chunk], key[c0:c0 + chunk]
        g0 = np.floor(s / 1e8)
        s = s - g0 * 1e8
        g1 = np.floor(s / 1e4)
        g2 = (s - g1 * 1e4).astype(np.intp)
        g0, g1 = g0.astype(np.intp), g1.astype(np.intp)
        x1 = np.take(t["x1"], k)
        ndig = np.maximum(np.take(tb["nsig2"], g2), np.take(tb["nsig1"], g1))
        np.maximum(ndig, np.take(tb["nsig0"], g0), out=ndig)
        ndig = np.maximum(ndig, x1)  # trailing zeros go, integer digits stay
        a = np.take(tb["dig2"], g0)
        a |= np.take(tb["dig16"], g1)
        d2 = np.take(tb["dig"], g2)
        a |= d2 << _U(48)
        a &= np.take(t["mlo"], ndig)
        b = (d2 >> _U(16)) & np.take(t["mhi"], ndig)
        # the point goes after digit X + 1 when fraction digits remain (j = 16: no point)
        j = np.where(ndig > x1, np.take(t["jx"], k), 16)
        rest = a & np.take(t["nmlo"], j)
        b = ((b & np.take(t["mhi"], j)) | ((b & np.take(t["nmhi"], j)) << _U(8))
             | (rest >> _U(56)) | np.take(t["dothi"], j))
        a &= np.take(t["mlo"], j)
        a |= rest << _U(8)
        a |= np.take(t["dotlo"], j)
        sh = np.take(t["sh"], k)
        b <<= sh
        b |= (a >> _U(1)) >> np.take(t["shc"], k)
        a <<= sh
        a |= np.take(t["pre"], k)
        a_all[c0:c0 + chunk], b_all[c0:c0 + chunk] = a, b
        len_all[c0:c0 + chunk] = np.take(t["plen"], k) + ndig + np.take(t["has_dot"], j)
    for i in slow:
        txt = _g10_python(v[i])
        a_all[i], b_all[i] = np.frombuffer(txt.ljust(16, b"\0"), "<u8")
        len_all[i] = len(txt)
    return a_all, b_all, len_all


def _format_rows(table: np.ndarray) -> bytes:
    """Ascii PCD body of a `(N, 4) float32` table, byte-identical to `_format_rows_reference`."""
    n = len(table)
    table = np.ascontiguousarray(table, dtype=np.float32)
    a, b, length = _g10_words(table[:, :3].ravel())
    wide = bool((length >= 16).any())  # no room for the space inside the 16 bytes
    if not wide:
        a |= np.take(_T["splo"], length)
        b |= np.take(_T["sphi"], length)
    w = 3 if wide else 2
    rgb = table[:, 3].view(np.uint32)
    r = (rgb & 0xFF).astype(np.intp)
    odd = np.flatnonzero(rgb != r.astype(np.uint32) * 0x010101)  # not a grey colour
    odd_txt = [_g10_python(table[i, 3]) + b"\n" for i in odd]
    rw = 3 if any(len(txt) > 16 for txt in odd_txt) else 2
    rows = np.zeros((n, 3 * w + rw), "<u8")
    for f in range(3):
        rows[:, w * f] = a[f::3]
        rows[:, w * f + 1] = b[f::3]
        if wide:
            rows[:, w * f + 2] = 0x20
    rows[:, 3 * w:3 * w + 2] = np.take(_tables()["rgb"], r, axis=0)
    for i, txt in zip(odd, odd_txt):
        rows[i, 3 * w:] = 0
        rows[i, 3 * w:].view(np.uint8)[:len(txt)] = np.frombuffer(txt, np.uint8)
    return rows.tobytes().translate(None, b"\0")


def _format_rows_reference(table: np.ndarray) -> bytes:
    """Straightforward ascii PCD body: "%.10g" of every value, space-separated rows."""
    n = len(table)
    return (("%.10g %.10g %.10g %.10g\n" * n) % tuple(table.astype(np.float64).ravel().tolist())
            ).encode("ascii")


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
            f.write(_format_rows(table))
