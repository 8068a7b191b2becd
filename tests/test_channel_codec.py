import numpy as np
import pytest

from v2vlc_core.channel.codec import CODECS, CodecError, decode_tensor, encode_tensor
from v2vlc_core.errors import V2VLCError


def feature(seed=0, shape=(8, 10, 12)):
    rng = np.random.default_rng(seed)
    x = rng.uniform(0, 29.5, shape).astype(np.float32)
    x[rng.random(shape) < 0.5] = 0.0  # ReLU-like sparsity compresses under zlib
    return x


@pytest.mark.parametrize("codec", ["raw", "zlib+raw"])
def test_raw_exact(codec):
    x = feature()
    payload, params = encode_tensor(x, codec)
    y, mask = decode_tensor(payload, "float32", x.shape, codec, params)
    assert mask is None and y.dtype == np.float32 and y.shape == x.shape
    assert np.array_equal(y, x)
    if codec == "raw":
        assert payload == x.astype("<f4").tobytes()


@pytest.mark.parametrize("codec", ["fp16", "zlib+fp16"])
def test_fp16_tolerance(codec):
    x = feature(1)
    payload, params = encode_tensor(x, codec)
    y, _ = decode_tensor(payload, np.float32, x.shape, codec, params)
    np.testing.assert_allclose(y, x, rtol=2 ** -11, atol=1e-7)
    if codec == "fp16":
        assert len(payload) == 2 * x.size


@pytest.mark.parametrize("codec", ["int8", "zlib+int8"])
def test_int8_within_half_scale(codec):
    x = feature(2)
    payload, params = encode_tensor(x, codec)
    scale = params["scale"]
    assert scale == pytest.approx((x.max() - x.min()) / 255)
    y, _ = decode_tensor(payload, "float32", x.shape, codec, params)
    assert np.abs(y - x).max() <= scale / 2 + 1e-5
    assert y.min() == pytest.approx(x.min()) and y.max() == pytest.approx(x.max(), abs=1e-5)


def test_int8_constant_and_empty():
    x = np.full((2, 3), 4.25, np.float32)
    p, params = encode_tensor(x, "int8")
    y, _ = decode_tensor(p, "float32", x.shape, "int8", params)
    assert np.array_equal(y, x)
    e = np.zeros((0, 3), np.float32)
    p, params = encode_tensor(e, "zlib+fp16")
    y, _ = decode_tensor(p, "float32", (0, 3), "zlib+fp16", params)
    assert y.shape == (0, 3)


def test_zlib_compresses_sparse():
    x = feature(3, (16, 32, 32))
    raw, _ = encode_tensor(x, "raw")
    z, _ = encode_tensor(x, "zlib+raw")
    assert len(z) < len(raw)


@pytest.mark.parametrize("codec,itemsize", [("raw", 4), ("fp16", 2), ("int8", 1)])
def test_missing_ranges_map_to_elements(codec, itemsize):
    x = feature(4, (2, 3, 5))  # 30 elements
    payload, params = encode_tensor(x, codec)
    buf = bytearray(payload)
    # lose bytes [5, 9) and [20*itemsize, 22*itemsize + 1)
    ranges = [(5, 9), (20 * itemsize, 22 * itemsize + 1)]
    for s, e in ranges:
        buf[s:e] = bytes(e - s)
    y, mask = decode_tensor(bytes(buf), "float32", x.shape, codec, params, missing_ranges=ranges)
    lost = set()
    for s, e in ranges:
        lost |= set(range(s // itemsize, (e - 1) // itemsize + 1))
    expected_valid = np.array([i not in lost for i in range(30)]).reshape(x.shape)
    assert np.array_equal(mask, expected_valid)
    assert np.all(y[~mask] == 0)
    ref, _ = decode_tensor(payload, "float32", x.shape, codec, params)
    assert np.array_equal(y[mask], ref[mask])


def test_missing_range_zlib_prefix_survives():
    x = feature(5, (4, 16, 16))
    payload, params = encode_tensor(x, "zlib+raw")
    cut = len(payload) // 2
    buf = payload[:cut] + bytes(len(payload) - cut)
    y, mask = decode_tensor(buf, "float32", x.shape, "zlib+raw", params, missing_ranges=[(cut, len(payload))])
    flat = mask.reshape(-1)
    n_valid = int(flat.sum())
    assert 0 < n_valid < x.size
    assert flat[:n_valid].all() and not flat[n_valid:].any()  # a valid prefix, then nothing
    assert np.array_equal(y.reshape(-1)[:n_valid], x.reshape(-1)[:n_valid])
    assert np.all(y.reshape(-1)[n_valid:] == 0)


def test_empty_missing_ranges_give_none_mask():
    x = feature(6, (2, 2))
    p, params = encode_tensor(x, "raw")
    assert decode_tensor(p, "float32", (2, 2), "raw", params, missing_ranges=[])[1] is None
    assert decode_tensor(p, "float32", (2, 2), "raw", params, missing_ranges=[(3, 3)])[1] is None


def test_malformed_inputs_raise_codec_error():
    x = feature(7, (2, 3, 4))
    p, params = encode_tensor(x, "raw")
    assert issubclass(CodecError, V2VLCError)
    with pytest.raises(CodecError, match="needs 96"):
        decode_tensor(p[:-1], "float32", x.shape, "raw", params)
    with pytest.raises(CodecError, match="needs"):
        decode_tensor(p, "float32", (2, 3, 5), "raw", params)  # shape product mismatch
    with pytest.raises(CodecError, match="unknown codec"):
        decode_tensor(p, "float32", x.shape, "jpeg", params)
    with pytest.raises(CodecError, match="unknown codec"):
        encode_tensor(x, "zlib+zlib+raw")
    with pytest.raises(CodecError, match="float32"):
        decode_tensor(p, "float64", x.shape, "raw", params)
    with pytest.raises(CodecError, match="NaN"):
        decode_tensor(np.full(24, np.nan, "<f4").tobytes(), "float32", x.shape, "raw", params)
    bad = x.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(CodecError, match="NaN"):
        encode_tensor(bad, "fp16")
    with pytest.raises(CodecError, match="65504"):
        encode_tensor(np.array([1e6], np.float32), "fp16")
    with pytest.raises(CodecError, match="float array"):
        encode_tensor(np.arange(4), "raw")
    pi, _ = encode_tensor(x, "int8")
    with pytest.raises(CodecError, match="scale"):
        decode_tensor(pi, "float32", x.shape, "int8", {"offset": 0.0})
    with pytest.raises(CodecError, match="scale > 0"):
        decode_tensor(pi, "float32", x.shape, "int8", {"offset": 0.0, "scale": -1})
    pz, _ = encode_tensor(x, "zlib+raw")
    with pytest.raises(CodecError, match="zlib"):
        decode_tensor(b"\x00" + pz[1:], "float32", x.shape, "zlib+raw", {})
    with pytest.raises(CodecError, match="outside"):
        decode_tensor(p, "float32", x.shape, "raw", params, missing_ranges=[(90, 100)])
    with pytest.raises(CodecError, match="shape"):
        decode_tensor(p, "float32", (2, -3, 4), "raw", params)


def test_all_codecs_listed():
    assert set(CODECS) == {"raw", "fp16", "int8", "zlib+raw", "zlib+fp16", "zlib+int8"}
