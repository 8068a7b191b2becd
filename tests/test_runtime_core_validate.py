"""Feature-message validation: every rejection reason from a crafted message, counted, and no
other exception escapes; good messages decode (with erasure masks)."""

import json
import math

import numpy as np
import pytest
import torch

from v2vlc_core.channel.codec import encode_tensor
from v2vlc_core.runtime import (
    REASONS,
    FeatureFields,
    FeatureValidator,
    RejectCounter,
    RejectedMessage,
    stamp_to_ns,
    validate_feature,
)

SHAPE = (4, 3, 5)
NOW = stamp_to_ns(100, 500_000_000)


def _good(seq=0, enc="raw", **over):
    x = np.arange(np.prod(SHAPE), dtype=np.float32).reshape(SHAPE) / 7.0
    data, params = encode_tensor(x, enc)
    d = {"sender_id": "3", "ego_id": "0", "stamp_ns": NOW, "seq": seq, "dtype": "float32", "shape": list(SHAPE),
         "codec": enc, "codec_params": json.dumps(params), "data": data, "missing_ranges": []}
    d.update(over)
    return d


def _nan_payload():
    x = np.ones(SHAPE, np.float32)
    b = bytearray(x.tobytes())
    b[4:8] = np.array([math.nan], np.float32).tobytes()
    return bytes(b)


CASES = {
    "unknown_sender": {"sender_id": "99"},
    "wrong_ego": {"ego_id": "5"},
    "wrong_shape": {"shape": [4, 3, 6]},
    "wrong_dtype": {"dtype": "float16"},
    "wrong_size": {"data": b"\x00" * 12},
    "bad_codec": {"codec": "jpeg"},
    "nan_or_inf": {"data": _nan_payload()},
    "stale_stamp": {"stamp_ns": NOW - int(0.6e9)},
    "future_stamp": {"stamp_ns": NOW + int(0.2e9)},
}


@pytest.mark.parametrize("reason", sorted(CASES))
def test_each_reason(reason):
    with pytest.raises(RejectedMessage) as exc:
        validate_feature(_good(**CASES[reason]), SHAPE, {"3", "7"}, "0", NOW, max_age_s=0.5, max_future_s=0.1)
    assert exc.value.reason == reason


def _signed(signer, d):
    m = FeatureFields.from_dict(d)
    m.chunk_digests, m.signature = signer.sign(m)
    return m


def test_all_reasons_counted_and_nothing_escapes(tmp_path):
    from v2vlc_core.security import Keyring, Signer, keyring_path, make_keys, private_key_path

    make_keys(tmp_path, ["3", "7"])
    make_keys(tmp_path / "other", ["3"])
    ring, signer = Keyring.from_file(keyring_path(tmp_path)), Signer.from_file(private_key_path(tmp_path, "3"))
    val = FeatureValidator(SHAPE, ["3", "7"], "0", max_age_s=0.5, max_future_s=0.1, keyring=ring,
                           value_range=(-10.0, 10.0))
    assert val.validate(_signed(signer, _good(seq=1)), NOW) is not None
    for i, (reason, over) in enumerate(sorted(CASES.items())):
        assert val.validate(_signed(signer, _good(seq=10 + i, **over)), NOW) is None
        assert val.last_error.reason == reason
    assert val.validate(_signed(signer, _good(seq=1)), NOW) is None  # replay of an accepted seq
    assert val.last_error.reason == "duplicate_seq"
    assert val.validate(_good(seq=2), NOW) is None
    assert val.last_error.reason == "unsigned"
    forged = _signed(Signer.from_file(private_key_path(tmp_path / "other", "3")), _good(seq=3))
    assert val.validate(forged, NOW) is None
    assert val.last_error.reason == "bad_signature"
    huge = np.full(SHAPE, 3e38, np.float32).tobytes()
    assert val.validate(_signed(signer, _good(seq=4, data=huge)), NOW) is None
    assert val.last_error.reason == "out_of_range"
    c = val.counter
    assert set(c.counts) == set(REASONS)
    assert all(c.counts[r] == 1 for r in REASONS), c.counts
    assert c.total == len(REASONS) and c.accepted == 1
    d = c.as_dict()
    assert d["rejected_total"] == len(REASONS) and d["rejected_wrong_size"] == 1


GARBAGE = [
    {"shape": "abc"}, {"shape": None}, {"shape": [4, 3]}, {"seq": "x"}, {"stamp_ns": None},
    {"codec_params": "{not json"}, {"codec_params": "[1, 2]"}, {"codec": "int8", "data": b"\x00" * 60,
                                                                 "codec_params": "{}"},
    {"codec": "int8", "data": b"\x00" * 60, "codec_params": json.dumps({"scale": -1, "offset": 0})},
    {"codec": "zlib+raw", "data": b"garbage"}, {"data": None}, {"data": "text"},
    {"missing_ranges": [1, 2, 3]}, {"missing_ranges": [0, 10**6]}, {"missing_ranges": ["a", "b"]},
    {"codec": None}, {"dtype": None}, {"sender_id": None},
]


@pytest.mark.parametrize("over", GARBAGE, ids=[str(i) for i in range(len(GARBAGE))])
def test_garbage_is_rejected_not_crashing(over):
    val = FeatureValidator(SHAPE, ["3"], "0", max_age_s=0.5)
    assert val.validate(_good(**over), NOW) is None
    assert val.last_error.reason in REASONS


def test_zlib_size_mismatch_is_wrong_size():
    data, params = encode_tensor(np.zeros((4, 3, 4), np.float32), "zlib+raw")
    with pytest.raises(RejectedMessage) as exc:
        validate_feature(_good(enc="zlib+raw", data=data, codec_params=json.dumps(params)), SHAPE, {"3"}, "0",
                         NOW, max_age_s=0.5)
    assert exc.value.reason == "wrong_size"


def test_good_message_and_missing_ranges():
    x = np.arange(np.prod(SHAPE), dtype=np.float32).reshape(SHAPE) / 7.0
    feat, mask = validate_feature(FeatureFields(**_good()), SHAPE, ["3"], "0", NOW, max_age_s=0.5)
    assert feat.dtype == torch.float32 and mask is None
    assert torch.equal(feat, torch.from_numpy(x))
    # bytes [8, 20) lost -> elements 2..4 invalid and zero
    feat, mask = validate_feature(_good(missing_ranges=[8, 20]), SHAPE, ["3"], "0", NOW, max_age_s=0.5)
    flat_m, flat_f = mask.reshape(-1), feat.reshape(-1)
    assert flat_m[:2].all() and not flat_m[2:5].any() and flat_m[5:].all()
    assert (flat_f[2:5] == 0).all() and torch.equal(flat_f[5:], torch.from_numpy(x.reshape(-1)[5:]))
    # codec_params may already be a dict; stamps at the window edges are accepted
    d = _good(stamp_ns=NOW - int(0.5e9))
    d["codec_params"] = json.loads(d["codec_params"])
    assert validate_feature(d, SHAPE, ["3"], "0", NOW, max_age_s=0.5)[0].shape == SHAPE


def test_rejected_copy_does_not_poison_seq():
    val = FeatureValidator(SHAPE, ["3", "7"], "0", max_age_s=0.5)
    assert val.validate(_good(seq=5, data=b"\x00"), NOW) is None  # garbled copy of seq 5
    assert val.validate(_good(seq=5), NOW) is not None            # the good one still passes
    assert val.validate(_good(seq=5, sender_id="7"), NOW) is not None  # seqs are per sender
    assert val.counter.counts["wrong_size"] == 1 and val.counter.accepted == 2


def test_counter_and_reason_contract():
    c = RejectCounter()
    c.reject(RejectedMessage("stale_stamp", "x"))
    assert c.total == 1 and c.counts["stale_stamp"] == 1 and "stale_stamp" in c.last
    with pytest.raises(ValueError):
        RejectedMessage("nonsense")
    assert stamp_to_ns(1, 2) == 1_000_000_002
