"""Tensor codecs for the shared feature on the wire (numpy).

Codecs (all little-endian, C order):

* ``"raw"``: float32, 4 bytes per element, exact.
* ``"fp16"``: IEEE half, 2 bytes per element; relative error <= 2**-11 for normal values;
  values beyond +-65504 cannot be sent and raise :class:`CodecError`.
* ``"int8"``: per-tensor affine quantisation to one unsigned byte (0..255):
  ``q = round((x - offset) / scale)``, ``x' = q * scale + offset`` with ``offset = min(x)``,
  ``scale = (max(x) - min(x)) / 255`` (1.0 for a constant tensor); error <= scale / 2.
  ``params`` carries ``scale`` and ``offset``.
* ``"zlib+<codec>"``: the bytes of ``<codec>`` compressed with zlib (level 6).
* ``"sparse+<codec>"``: the elements of ``<codec>`` in blocks of :data:`SPARSE_BLOCK`; each block
  is a bitmap of its elements that are not the codec's zero (bit i of byte j: element 8j + i),
  then those elements' bytes in order. ``params["nnz"]`` (base64 of one byte per block) says
  how many each block holds, so every block's byte range is known without the
  payload: a lost byte range loses only the blocks it touches. The codec's zero is the all-zero
  bit pattern for raw / fp16 (exact, +0.0 only) and, for int8, the code of 0.0 (``q = 0`` when
  the minimum is 0, as for a ReLU feature). Lossless with respect to ``<codec>``.

Element order on the wire (``layout``, in ``params`` when not the default): ``"chw"``, C order
(a lost run of bytes is a strip of rows of one channel); ``"hwc"``, channels last (a lost run is
every channel of a few locations); ``"spread"``, wire element k is tensor element k * K mod N for
a stride K near N / golden ratio, coprime with N (a lost run is elements scattered over the whole
tensor, as the paper's Lossy channel loses them). The codec's values are the same in every
layout; only which elements a lost fragment takes changes.

Missing byte ranges (from the packet channel, ``[start, end)`` offsets into ``payload``) are
zero-filled and the elements they touch are marked invalid. For zlib payloads the stream cannot
be resumed after a hole, so everything from the first missing byte on is invalid (the prefix
before it still decodes); for sparse payloads every block the hole touches is invalid.

Bounds: a payload larger than its declared shape allows (:func:`zlib_bound` for zlib) is refused
before it is copied, and inflation stops one byte past the tensor's size (a zlib bomb costs no
more memory than the tensor).
"""

from __future__ import annotations

import base64
import binascii
import zlib

import numpy as np

from v2vlc_core.errors import V2VLCError

BASE_CODECS = {"raw": np.dtype("<f4"), "fp16": np.dtype("<f2"), "int8": np.dtype("u1")}
WRAPPERS = ("zlib", "sparse")
CODECS = tuple(BASE_CODECS) + tuple(f"{w}+{c}" for w in WRAPPERS for c in BASE_CODECS)
_ZLIB_LEVEL = 6
LAYOUTS = ("chw", "hwc", "spread")
SPARSE_BLOCK = 248   # elements per sparse block: a count fits a byte; a lost 1200-byte fragment costs ~8 blocks


class CodecError(V2VLCError):
    """A tensor payload cannot be encoded or decoded (size, shape, codec, parameters, values)."""


def _split(codec) -> tuple[str | None, str]:
    """A codec name -> (its wrapper, "zlib" / "sparse" or None; its base codec)."""
    if not isinstance(codec, str) or codec not in CODECS:
        raise CodecError(f"codec: unknown codec {codec!r}; known: {', '.join(CODECS)}")
    wrapper, plus, base = codec.partition("+")
    return (wrapper, base) if plus else (None, codec)


def _blocks(count: int) -> tuple[np.ndarray, np.ndarray]:
    """(elements, bitmap bytes) of each sparse block of a ``count``-element tensor."""
    n = -(-count // SPARSE_BLOCK)
    sizes = np.full(n, SPARSE_BLOCK, dtype=np.int64)
    if n and count % SPARSE_BLOCK:
        sizes[-1] = count % SPARSE_BLOCK
    return sizes, -(-sizes // 8)


def payload_bounds(codec: str, shape) -> tuple[int, int]:
    """The fewest and most payload bytes a tensor of ``shape`` can take in ``codec``: what a
    receiver checks before it looks inside (zlib: up to :func:`zlib_bound`; sparse: from the
    bitmaps alone to every element sent)."""
    wrapper, base = _split(codec)
    shp = _check_shape(shape)
    count = int(np.prod(shp, dtype=np.int64)) if shp else 1
    raw = count * BASE_CODECS[base].itemsize
    if wrapper == "zlib":
        return 0, zlib_bound(raw)
    if wrapper == "sparse":
        bitmaps = int(_blocks(count)[1].sum())
        return bitmaps, bitmaps + raw
    return raw, raw


def _zero_code(base: str, params: dict) -> int:
    """The wire code ``sparse+`` leaves out, as an unsigned integer of the element's width: the
    all-zero pattern (+0.0) for raw / fp16, the code of 0.0 for int8."""
    if base != "int8":
        return 0
    _, offset, scale = _int8_params(params)
    return int(np.clip(np.rint(-offset / scale), 0, 255))


def _as_bits(wire: np.ndarray) -> np.ndarray:
    """The wire elements as unsigned integers of their width (exact comparisons, -0.0 != +0.0)."""
    return wire.view({1: np.uint8, 2: np.uint16, 4: np.uint32}[wire.dtype.itemsize])


def _value_bytes(starts: np.ndarray, counts: np.ndarray, itemsize: int) -> np.ndarray:
    """Payload byte indices of every sent element, block by block: block b's ``counts[b]``
    elements of ``itemsize`` bytes each begin at ``starts[b]``."""
    # element k (in order over all blocks) of block b begins at k * itemsize + the block's shift
    shift = starts - (np.cumsum(counts) - counts) * itemsize
    first = np.arange(int(counts.sum())) * itemsize + np.repeat(shift, counts)
    return first if itemsize == 1 else (first[:, None] + np.arange(itemsize)).reshape(-1)


def _sparse_encode(wire: np.ndarray, base: str, params: dict) -> bytes:
    """Wire elements -> blocks of (bitmap, the elements that are not zero); ``params["nnz"]`` set."""
    sizes, bitmap_bytes = _blocks(wire.size)
    keep = np.zeros(sizes.size * SPARSE_BLOCK, dtype=bool)
    keep[:wire.size] = _as_bits(wire) != _zero_code(base, params)
    keep = keep.reshape(sizes.size, SPARSE_BLOCK)
    nnz = keep.sum(axis=1)
    lengths = bitmap_bytes + nnz * wire.itemsize
    starts = np.cumsum(lengths) - lengths
    out = np.empty(int(lengths.sum()), dtype=np.uint8)
    used = np.arange(SPARSE_BLOCK // 8) < bitmap_bytes[:, None]   # a short last block: fewer bytes
    out[(starts[:, None] + np.arange(SPARSE_BLOCK // 8))[used]] = np.packbits(keep, axis=1, bitorder="little")[used]
    out[_value_bytes(starts + bitmap_bytes, nnz, wire.itemsize)] = wire[keep.reshape(-1)[:wire.size]].view(np.uint8)
    params["nnz"] = base64.b64encode(nnz.astype(np.uint8).tobytes()).decode("ascii")
    return out.tobytes()


def _sparse_nnz(params: dict, n_blocks: int, sizes: np.ndarray) -> np.ndarray:
    """``params["nnz"]`` checked: exactly one count per block, none above its block's size."""
    text = params.get("nnz")
    if not isinstance(text, str) or len(text) != 4 * -(-n_blocks // 3):   # before decoding it
        raise CodecError(f"codec: sparse params need 'nnz', base64 of {n_blocks} one-byte block counts")
    try:
        nnz = np.frombuffer(base64.b64decode(text, validate=True), dtype=np.uint8).astype(np.int64)
    except (binascii.Error, ValueError) as exc:
        raise CodecError(f"codec: sparse params 'nnz' is not base64 of one-byte counts ({exc})") from None
    if nnz.size != n_blocks or (nnz > sizes).any():
        raise CodecError(f"codec: sparse params 'nnz' must hold {n_blocks} counts, each at most its block's size")
    return nnz


def _sparse_decode(payload: bytes, ranges, count: int, wire_dtype, base: str, codec: str, params: dict
                   ) -> tuple[np.ndarray, np.ndarray | None]:
    """A sparse payload -> (the ``count`` wire elements, valid-element mask or None). A block a
    missing range touches is invalid (zero code); an intact block whose bitmap does not match its
    count is a corrupt payload."""
    sizes, bitmap_bytes = _blocks(count)
    nnz = _sparse_nnz(params, sizes.size, sizes)
    ends = np.cumsum(bitmap_bytes + nnz * wire_dtype.itemsize)
    if int(ends[-1] if ends.size else 0) != len(payload):
        raise CodecError(f"codec: {codec} payload has {len(payload)} bytes, its block counts need "
                         f"{int(ends[-1]) if ends.size else 0}")
    starts = ends - (bitmap_bytes + nnz * wire_dtype.itemsize)
    lost = np.zeros(sizes.size, dtype=bool)
    for s, e in ranges:   # blocks overlapping [s, e)
        lost |= (starts < e) & (ends > s)
    buf = np.frombuffer(payload, dtype=np.uint8)
    used = np.arange(SPARSE_BLOCK // 8) < bitmap_bytes[:, None]
    bitmaps = np.zeros(used.shape, dtype=np.uint8)
    bitmaps[used] = buf[(starts[:, None] + np.arange(SPARSE_BLOCK // 8))[used]]
    # a short last block's padding bits are not elements: never read
    kept = np.unpackbits(bitmaps, axis=1, bitorder="little").astype(bool) & (np.arange(SPARSE_BLOCK) < sizes[:, None])
    kept[lost] = False
    counts = kept.sum(axis=1)
    bad = np.flatnonzero((counts != nnz) & ~lost)
    if bad.size:
        b = int(bad[0])
        raise CodecError(f"codec: corrupt {codec} payload (block {b}: its bitmap holds {int(counts[b])} "
                         f"elements, its count says {int(nnz[b])})")
    wire = np.zeros(count, dtype=wire_dtype)
    _as_bits(wire)[:] = _zero_code(base, params)
    values = buf[_value_bytes(starts + bitmap_bytes, counts, wire_dtype.itemsize)].view(wire_dtype)
    wire[kept.reshape(-1)[:count]] = values
    return wire, (np.repeat(~lost, sizes) if lost.any() else None)


def _spread_stride(n: int) -> int:
    """The stride of the ``spread`` layout for ``n`` elements: the first integer from n / golden
    ratio up that is coprime with n (so k -> k * K mod n is a permutation)."""
    k = max(1, int(round(n * 0.6180339887)))
    while np.gcd(k, n) != 1:
        k += 1
    return k


def layout_order(layout: str, shape) -> np.ndarray | None:
    """Wire position k -> flat (C order) index of the tensor element sent there; None for
    ``"chw"`` (the identity). ``"hwc"`` needs a 3-D shape."""
    if layout not in LAYOUTS:
        raise CodecError(f"codec: unknown layout {str(layout)[:40]!r}; known: {', '.join(LAYOUTS)}")
    shp = _check_shape(shape)
    n = int(np.prod(shp, dtype=np.int64)) if shp else 1
    if layout == "chw" or n <= 1:
        return None
    if layout == "hwc":
        if len(shp) != 3:
            raise CodecError(f"codec: layout hwc needs a (C, H, W) tensor, got shape {shp}")
        return np.arange(n).reshape(shp).transpose(1, 2, 0).reshape(-1)
    return (np.arange(n, dtype=np.int64) * _spread_stride(n)) % n


def _unorder(wire: np.ndarray, order: np.ndarray) -> np.ndarray:
    out = np.empty_like(wire)
    out[order] = wire
    return out


def encode_tensor(array: np.ndarray, codec: str = "raw", layout: str = "chw") -> tuple[bytes, dict]:
    """Encode a float tensor (e.g. the ``(C, H, W)`` shared feature) -> ``(payload, params)``.

    ``params`` is a small JSON-friendly dict (``codec``, ``scale``/``offset`` for int8, ``layout``
    unless ``"chw"``) that the receiver needs besides dtype and shape. NaN/Inf values raise
    :class:`CodecError`.
    """
    wrapper, base = _split(codec)
    order = layout_order(layout, np.shape(array))
    arr = np.asarray(array)
    if not np.issubdtype(arr.dtype, np.floating):
        raise CodecError(f"codec: encode_tensor needs a float array, got dtype {arr.dtype}")
    arr = np.ascontiguousarray(arr, dtype=np.float32)
    if not np.isfinite(arr).all():
        raise CodecError("codec: encode_tensor got NaN or Inf values")
    params: dict = {"codec": codec}
    if base == "raw":
        wire = arr.astype("<f4", copy=False).reshape(-1)
    elif base == "fp16":
        if arr.size and float(np.abs(arr).max()) > float(np.finfo(np.float16).max):
            raise CodecError(f"codec: fp16 cannot hold |x| = {float(np.abs(arr).max()):.6g} (> 65504)")
        wire = arr.astype("<f2").reshape(-1)
    else:  # int8
        lo = float(arr.min()) if arr.size else 0.0
        hi = float(arr.max()) if arr.size else 0.0
        scale = (hi - lo) / 255.0 if hi > lo else 1.0
        wire = np.clip(np.rint((arr.astype(np.float64) - lo) / scale), 0, 255).astype(np.uint8).reshape(-1)
        params.update(scale=scale, offset=lo)
    if order is not None:
        wire = wire[order]
        params["layout"] = layout
    if wrapper == "sparse":
        return _sparse_encode(wire, base, params), params
    data = wire.tobytes()
    return (zlib.compress(data, _ZLIB_LEVEL) if wrapper == "zlib" else data), params


def _check_shape(shape) -> tuple[int, ...]:
    try:
        shp = tuple(int(s) for s in shape)
    except (TypeError, ValueError) as exc:
        raise CodecError(f"codec: shape must be a sequence of ints, got {shape!r}") from exc
    if any(s < 0 for s in shp) or any(int(s) != s for s in shape):
        raise CodecError(f"codec: shape must hold non-negative integers, got {shape!r}")
    return shp


def _check_ranges(missing_ranges, n: int) -> list[tuple[int, int]]:
    out = []
    for rng in missing_ranges or []:
        try:
            s, e = (int(v) for v in rng)
        except (TypeError, ValueError) as exc:
            raise CodecError(f"codec: a missing range must be (start, end), got {rng!r}") from exc
        if not (0 <= s <= e <= n):
            raise CodecError(f"codec: missing range [{s}, {e}) is outside the {n}-byte payload")
        if e > s:
            out.append((s, e))
    return out


def decode_tensor(payload: bytes, dtype, shape, codec: str, params: dict | None = None,
                  missing_ranges=None) -> tuple[np.ndarray, np.ndarray | None]:
    """Decode a payload from :func:`encode_tensor` -> ``(array float32 of shape, valid_mask)``.

    Args:
        payload: the bytes as received (holes zero-filled by the reassembler).
        dtype: the declared element type of the tensor; only ``float32`` is supported.
        shape: declared shape; its product must match the payload size for the codec.
        codec: one of :data:`CODECS`.
        params: the dict from :func:`encode_tensor` (``scale``/``offset`` needed for int8).
        missing_ranges: ``[start, end)`` byte ranges of ``payload`` that were lost.

    Returns:
        The float32 array (invalid elements are 0) and a bool mask of valid elements of the
        same shape, or ``None`` when no byte was missing (everything valid).

    Raises:
        CodecError: unknown codec, dtype other than float32, bad shape, payload size not
        matching the shape, missing/bad int8 parameters, corrupt zlib data, NaN/Inf values.
    """
    wrapper, base = _split(codec)
    shp = _check_declared(dtype, shape)
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise CodecError(f"codec: payload must be bytes, got {type(payload).__name__}")
    wire = BASE_CODECS[base]
    count = int(np.prod(shp, dtype=np.int64)) if shp else 1
    expected = count * wire.itemsize
    least, limit = payload_bounds(codec, shp)
    if len(payload) > limit:   # before any copy: an oversized payload costs nothing more
        raise CodecError(f"codec: {codec} payload has {len(payload)} bytes, shape {shp} "
                         f"({count} elements) allows at most {limit}")
    if len(payload) < least:
        raise CodecError(f"codec: {codec} payload has {len(payload)} bytes, shape {shp} "
                         f"({count} elements) needs {least}" + ("" if least == limit else " at least"))
    payload = bytes(payload)
    ranges = _check_ranges(missing_ranges, len(payload))
    mask = None
    if wrapper == "sparse":
        if base == "int8":
            _int8_params(params)   # the zero code needs them: a clear error before any work
        q, mask = _sparse_decode(payload, ranges, count, wire, base, codec, params or {})
    else:
        if wrapper == "zlib":
            raw, valid_bytes = _inflate(payload, ranges, expected, codec, shp)
        else:
            raw, valid_bytes = payload, None
            if ranges:
                valid_bytes = np.ones(expected, dtype=bool)
                for s, e in ranges:
                    valid_bytes[s:e] = False
        q = np.frombuffer(raw, dtype=wire, count=count)
        if valid_bytes is not None:
            mask = valid_bytes.reshape(count, wire.itemsize).all(axis=1)
    arr = _dequantise(q, base, params)
    if mask is not None:
        arr = np.where(mask, arr, np.float32(0.0))
    if not np.isfinite(arr).all():
        raise CodecError(f"codec: decoded {codec} tensor holds NaN or Inf values")
    order = layout_order((params or {}).get("layout", "chw"), shp)
    if order is not None:   # wire order back to C order
        arr, mask = _unorder(arr, order), (None if mask is None else _unorder(mask, order))
    arr = arr.reshape(shp)
    return arr, (None if mask is None else mask.reshape(shp))


def _check_declared(dtype, shape) -> tuple[int, ...]:
    """The declared dtype (float32 only) and shape of a payload -> the shape."""
    try:
        dt = np.dtype(dtype)
    except TypeError as exc:
        raise CodecError(f"codec: unknown dtype {dtype!r}") from exc
    if dt != np.float32:
        raise CodecError(f"codec: only float32 tensors are supported, got dtype {dt}")
    return _check_shape(shape)


def _inflate(payload: bytes, ranges, expected: int, codec: str, shp) -> tuple[bytes, np.ndarray | None]:
    """A zlib payload -> (``expected`` raw bytes, valid-byte mask or None when nothing was missing).

    After the first missing byte the stream cannot be resynchronised: only the prefix decodes."""
    cut = min((s for s, _ in ranges), default=None)
    # the output is capped at one byte beyond the tensor: a zlib bomb stops there, never inflates
    inflater = zlib.decompressobj()
    if cut is None:
        try:
            data = inflater.decompress(payload, expected + 1)
        except zlib.error as exc:
            raise CodecError(f"codec: corrupt zlib payload ({exc})") from exc
        if len(data) == expected and not inflater.eof:
            raise CodecError("codec: corrupt zlib payload (the stream does not end)")
    else:
        try:
            data = inflater.decompress(payload[:cut], expected)
        except zlib.error:
            data = b""
    if len(data) > expected or (cut is None and len(data) != expected):
        raise CodecError(f"codec: {codec} payload decompresses to {len(data)} bytes, "
                         f"shape {shp} needs {expected}")
    valid_bytes = None
    if cut is not None:
        valid_bytes = np.zeros(expected, dtype=bool)
        valid_bytes[:len(data)] = True
    return data + bytes(expected - len(data)), valid_bytes


def zlib_bound(n: int) -> int:
    """The most bytes zlib's deflate can make of ``n`` input bytes (stored blocks + header), the
    size cap of a compressed payload of an ``n``-byte tensor."""
    return n + (n >> 12) + (n >> 14) + (n >> 25) + 13 + 6


def _int8_params(params: dict | None) -> tuple[dict, float, float]:
    """(params, offset, scale) of an int8 payload, checked: finite numbers, scale > 0."""
    params = params or {}
    try:
        scale = float(params["scale"])
        offset = float(params["offset"])
    except KeyError as exc:
        raise CodecError(f"codec: int8 params need key {exc.args[0]!r}, got {sorted(params)[:8]}") from exc
    except (TypeError, ValueError, OverflowError) as exc:   # OverflowError: a 400-digit JSON integer
        raise CodecError(f"codec: int8 params scale/offset must be numbers, got {str(params)[:80]}") from exc
    if not (np.isfinite(scale) and np.isfinite(offset)) or scale <= 0:
        raise CodecError(f"codec: int8 params need finite scale > 0 and finite offset, got {str(params)[:80]}")
    return params, offset, scale


def _dequantise(q: np.ndarray, base: str, params: dict | None) -> np.ndarray:
    """Wire elements of codec ``base`` -> float32 (int8: ``q * scale + offset`` from ``params``)."""
    if base != "int8":
        return q.astype(np.float32)
    _, offset, scale = _int8_params(params)
    return (q.astype(np.float64) * scale + offset).astype(np.float32)
