import numpy as np
import pytest

from v2vlc_core.channel.codec import CODECS, LAYOUTS, SPARSE_BLOCK, CodecError, decode_tensor, encode_tensor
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
    assert set(CODECS) == {"raw", "fp16", "int8", "zlib+raw", "zlib+fp16", "zlib+int8",
                           "sparse+raw", "sparse+fp16", "sparse+int8"}


@pytest.mark.parametrize("base", ["raw", "fp16", "int8"])
@pytest.mark.parametrize("shape", [(8, 10, 12), (3, 7, 13), (1,)])   # 960, 273 (a short last block), 1 element
def test_sparse_is_its_base_codec_in_fewer_bytes(base, shape):
    """sparse+<base> decodes to exactly what <base> decodes to, and the zeros cost one bit each."""
    x = feature(11, shape)
    p, params = encode_tensor(x, f"sparse+{base}")
    want, _ = decode_tensor(*encode_tensor(x, base)[:1], "float32", shape, base, encode_tensor(x, base)[1])
    got, mask = decode_tensor(p, "float32", shape, f"sparse+{base}", params)
    assert mask is None and np.array_equal(got, want)
    itemsize = {"raw": 4, "fp16": 2, "int8": 1}[base]
    blocks = -(-x.size // SPARSE_BLOCK)
    bitmaps = sum(-(-min(SPARSE_BLOCK, x.size - b * SPARSE_BLOCK) // 8) for b in range(blocks))
    assert len(p) == bitmaps + int((want != 0).sum()) * itemsize


def test_sparse_int8_leaves_out_the_code_of_zero_even_when_the_minimum_is_negative():
    x = feature(12, (4, 8, 8)) - 3.0    # min -3: the code of 0.0 is not 0
    x[x < 0] = 0.0
    x[0, 0, :4] = -3.0
    p, params = encode_tensor(x, "sparse+int8")
    got, _ = decode_tensor(p, "float32", x.shape, "sparse+int8", params)
    want, _ = decode_tensor(*encode_tensor(x, "int8")[:1], "float32", x.shape, "int8", encode_tensor(x, "int8")[1])
    assert np.array_equal(got, want)
    assert len(p) < 0.7 * x.size   # half the elements are zero, so left out


def test_sparse_loss_costs_exactly_the_blocks_the_hole_touches():
    x = feature(13, (4, SPARSE_BLOCK))   # 4 blocks
    p, params = encode_tensor(x, "sparse+fp16")
    full, _ = decode_tensor(p, "float32", x.shape, "sparse+fp16", params)
    nnz = np.frombuffer(__import__("base64").b64decode(params["nnz"]), np.uint8)
    ends = np.cumsum(SPARSE_BLOCK // 8 + nnz.astype(int) * 2)
    hole = (int(ends[0]) + 5, int(ends[1]) + 3)   # inside block 1, into block 2's bitmap
    got, mask = decode_tensor(p, "float32", x.shape, "sparse+fp16", params, missing_ranges=[hole])
    blocks_lost = ~mask.reshape(-1).reshape(4, SPARSE_BLOCK).all(axis=1)
    assert blocks_lost.tolist() == [False, True, True, False]
    assert not got.reshape(-1)[~mask.reshape(-1)].any()
    assert np.array_equal(got[mask], full[mask])


def test_sparse_malformed_payloads_and_params_raise_codec_error():
    x = feature(14, (2, 16, 16))
    p, params = encode_tensor(x, "sparse+int8")
    with pytest.raises(CodecError, match="nnz"):
        decode_tensor(p, "float32", x.shape, "sparse+int8", {k: v for k, v in params.items() if k != "nnz"})
    with pytest.raises(CodecError, match="nnz"):
        decode_tensor(p, "float32", x.shape, "sparse+int8", {**params, "nnz": params["nnz"] + "AAAA"})
    with pytest.raises(CodecError, match="nnz"):
        decode_tensor(p, "float32", x.shape, "sparse+int8", {**params, "nnz": "!" * len(params["nnz"])})
    x = feature(14, (2, SPARSE_BLOCK - 8))   # blocks of 248 and 232 elements
    p, params = encode_tensor(x, "sparse+int8")
    big = __import__("base64").b64encode(np.array([0, 240], np.uint8).tobytes()).decode()
    with pytest.raises(CodecError, match="at most its block"):
        decode_tensor(p, "float32", x.shape, "sparse+int8", {**params, "nnz": big})
    with pytest.raises(CodecError, match="block counts need"):
        decode_tensor(p[:-1], "float32", x.shape, "sparse+int8", params)
    flipped = bytearray(p)
    byte = next(j for j in range(SPARSE_BLOCK // 8) if flipped[j] != 0xFF)   # block 0's bitmap
    flipped[byte] |= 1 << next(i for i in range(8) if not flipped[byte] >> i & 1)   # one element more
    with pytest.raises(CodecError, match="corrupt"):
        decode_tensor(bytes(flipped), "float32", x.shape, "sparse+int8", params)
    with pytest.raises(CodecError, match="at least"):
        decode_tensor(p[:10], "float32", x.shape, "sparse+int8", params)   # less than the bitmaps
    with pytest.raises(CodecError, match="scale"):
        decode_tensor(p, "float32", x.shape, "sparse+int8", {"nnz": params["nnz"]})


@pytest.mark.parametrize("codec", CODECS)
@pytest.mark.parametrize("layout", LAYOUTS)
def test_every_layout_decodes_to_the_same_tensor(codec, layout):
    """The element order on the wire changes which elements a lost fragment takes, never a value."""
    x = feature(21, (6, 5, 7))
    p, params = encode_tensor(x, codec, layout)
    got, mask = decode_tensor(p, "float32", x.shape, codec, params)
    want, _ = decode_tensor(*encode_tensor(x, codec)[:1], "float32", x.shape, codec, encode_tensor(x, codec)[1])
    assert mask is None and np.array_equal(got, want)
    assert params.get("layout") == (None if layout == "chw" else layout)   # the default leaves params as they were


def test_what_a_lost_run_of_bytes_takes_in_each_layout():
    x = feature(22, (16, 20, 30)) + 1.0   # no zeros: every element is sent
    lost_at = {}
    for layout in LAYOUTS:
        p, params = encode_tensor(x, "int8", layout)
        _, mask = decode_tensor(p, "float32", x.shape, "int8", params, missing_ranges=[(1260, 1560)])
        lost_at[layout] = np.argwhere(~mask)
        assert len(lost_at[layout]) == 300
    c, h, w = lost_at["chw"].T
    assert set(c) == {2} and set(h) == set(range(2, 12))   # a strip of 10 rows of one channel
    c, h, w = lost_at["hwc"].T
    assert len(set(c)) == 16 and len(set(zip(h, w))) <= 300 // 16 + 2   # every channel of a few locations
    c, h, w = lost_at["spread"].T
    assert len(set(c)) == 16 and len(set(zip(h, w))) > 250 and len(set(h)) == 20   # all over the tensor


def test_layout_errors_and_the_spread_stride():
    from v2vlc_core.channel.codec import _spread_stride, layout_order

    x = feature(23, (4, 6))
    p, params = encode_tensor(x, "raw")
    with pytest.raises(CodecError, match="unknown layout"):
        decode_tensor(p, "float32", x.shape, "raw", {**params, "layout": "zigzag"})
    with pytest.raises(CodecError, match="hwc needs"):
        encode_tensor(x, "raw", "hwc")
    for n in (2, 36864, 73728, 1000, 97):
        order = layout_order("spread", (n,))
        assert np.array_equal(np.sort(order), np.arange(n)) and np.gcd(_spread_stride(n), n) == 1
