"""Signed V2V features without ROS: keys and keyring, signatures, chunk digests, epochs, and the
validator in signed mode (spoofed ids, replays, restarted senders, partial deliveries)."""

import json
import os
import stat

import numpy as np
import pytest

from v2vlc_core.channel.codec import encode_tensor
from v2vlc_core.cli.main import main as cli
from v2vlc_core.errors import ConfigError
from v2vlc_core.runtime import FeatureFields, FeatureValidator, stamp_to_ns
from v2vlc_core.security import (
    CHUNK,
    Keyring,
    SignatureError,
    Signer,
    keyring_path,
    make_keys,
    new_epoch,
    private_key_path,
)

SHAPE = (8, 16, 20)   # 10,240 bytes raw: 20 chunks
NOW = stamp_to_ns(50, 0)


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    d = tmp_path_factory.mktemp("keys")
    make_keys(d, ["0", "3", "7"])
    other = tmp_path_factory.mktemp("attacker")
    make_keys(other, ["3"])
    return {"ring": Keyring.from_file(keyring_path(d)), "3": Signer.from_file(private_key_path(d, "3")),
            "7": Signer.from_file(private_key_path(d, "7")),
            "attacker": Signer.from_file(private_key_path(other, "3"))}


def _msg(signer=None, seq=0, epoch=11, sender="3", x=None, **over):
    x = np.random.default_rng(seq).uniform(0, 2, SHAPE).astype(np.float32) if x is None else x
    data, params = encode_tensor(x, over.pop("codec", "raw"))
    m = FeatureFields(sender_id=sender, ego_id="0", stamp_ns=NOW, seq=seq, dtype="float32", shape=list(SHAPE),
                      codec=params["codec"], codec_params=json.dumps(params, sort_keys=True), data=data,
                      frame_id="cav_0_lidar", epoch=epoch)
    for k, v in over.items():
        setattr(m, k, v)
    if signer is not None:
        m.chunk_digests, m.signature = signer.sign(m)
    return m


def _validator(keys, **kw):
    return FeatureValidator(SHAPE, ["3", "7"], "0", max_age_s=1.0, keyring=keys["ring"], **kw)


def test_make_keys_files_modes_and_cli(tmp_path, capsys):
    assert cli(["keys", "make", str(tmp_path / "k"), "--vehicles", "1", "2", "3"]) == 0
    out = json.loads(capsys.readouterr().out)
    ring = json.loads((tmp_path / "k" / "keyring.json").read_text())
    assert sorted(ring["keys"]) == ["1", "2", "3"] and ring["algorithm"] == "ed25519"
    assert all(len(bytes.fromhex(v)) == 32 for v in ring["keys"].values())
    for v in ("1", "2", "3"):
        p = private_key_path(tmp_path / "k", v)
        assert str(p) == out["keys"][v] and stat.S_IMODE(os.stat(p).st_mode) == 0o600
    # another run gives other keys (a fresh pair per vehicle)
    make_keys(tmp_path / "k2", ["1"])
    assert json.loads((tmp_path / "k2" / "keyring.json").read_text())["keys"]["1"] != ring["keys"]["1"]
    with pytest.raises(ConfigError):
        make_keys(tmp_path / "bad", ["1", "1"])


def test_bad_key_files_are_one_clear_error(tmp_path):
    (tmp_path / "ring.json").write_text('{"format": "nope"}')
    with pytest.raises(ConfigError, match="ring.json"):
        Keyring.from_file(tmp_path / "ring.json")
    (tmp_path / "x.key").write_text("not a key")
    with pytest.raises(ConfigError, match="x.key"):
        Signer.from_file(tmp_path / "x.key")


def test_signature_covers_every_field_the_ego_uses(keys):
    ring = keys["ring"]
    good = _msg(keys["3"])
    assert ring.verify(good) == []
    for field, value in [("stamp_ns", NOW + 1), ("seq", 1), ("epoch", 12), ("sender_id", "7"), ("ego_id", "5"),
                         ("frame_id", "x"), ("dtype", "float16"), ("shape", [8, 16, 21]), ("codec", "fp16"),
                         ("codec_params", '{"codec": "raw", "x": 1}')]:
        m = _msg(keys["3"])
        setattr(m, field, value)
        with pytest.raises(SignatureError) as e:
            ring.verify(m)
        assert e.value.reason == "bad_signature", field
    with pytest.raises(SignatureError) as e:
        ring.verify(_msg(None))
    assert e.value.reason == "unsigned"
    with pytest.raises(SignatureError):   # a valid signature, but by a key that is not 3's
        ring.verify(_msg(keys["attacker"]))
    m = _msg(keys["3"])
    m.chunk_digests = m.chunk_digests[:-16]
    with pytest.raises(SignatureError):
        ring.verify(m)
    assert 0 < new_epoch() < 2**32 and len({new_epoch() for _ in range(50)}) > 45


def test_changed_or_lost_chunks_are_the_unverified_ranges(keys):
    m = _msg(keys["3"])
    data = bytearray(m.data)
    data[CHUNK + 5] ^= 0xFF                      # a bit flipped in chunk 1
    data[10 * CHUNK:10 * CHUNK + 700] = bytes(700)   # lost bytes zero-filled (chunks 10, 11)
    m.data = bytes(data)
    assert keys["ring"].verify(m) == [(CHUNK, 2 * CHUNK), (10 * CHUNK, 12 * CHUNK)]
    # the validator erases them (and what missing_ranges says) and keeps the rest bit-exact
    m.missing_ranges = [10 * CHUNK, 10 * CHUNK + 700]
    feat, mask = _validator(keys).validate(m, NOW)
    flat, x = mask.reshape(-1).numpy(), np.frombuffer(_msg(None).data, "<f4")
    lost = np.zeros(flat.size, bool)
    lost[CHUNK // 4:2 * CHUNK // 4] = lost[10 * CHUNK // 4:12 * CHUNK // 4] = True
    assert np.array_equal(~flat, lost)
    assert np.array_equal(feat.reshape(-1).numpy()[~lost], x[~lost]) and (feat.reshape(-1)[lost] == 0).all()


def test_spoofed_ids_rejected_and_cannot_lock_the_genuine_sender_out(keys):
    val = _validator(keys)
    for seq in range(100):   # seq poisoning: unsigned and attacker-signed copies under 3's id
        assert val.validate(_msg(None, seq=seq), NOW) is None
        assert val.validate(_msg(keys["attacker"], seq=seq), NOW) is None
    c = val.counter.counts
    assert c["unsigned"] == 100 and c["bad_signature"] == 100
    for seq in range(100):   # the genuine sender is not a duplicate of any of them
        assert val.validate(_msg(keys["3"], seq=seq), NOW) is not None
    assert val.counter.accepted == 100


def test_replays_rejected_and_a_restarted_sender_rejoins_at_once(keys):
    val = _validator(keys)
    first = [_msg(keys["3"], seq=s, epoch=100) for s in range(5)]
    assert all(val.validate(m, NOW) is not None for m in first)
    assert all(val.validate(m, NOW) is None for m in first)   # captured and replayed
    assert val.counter.counts["duplicate_seq"] == 5
    # the node restarts: a new epoch, seq from 0 again - accepted from its first message
    assert all(val.validate(_msg(keys["3"], seq=s, epoch=200), NOW) is not None for s in range(5))
    assert val.validate(first[0], NOW) is None                # the old epoch's messages stay replays
    assert val.counter.counts["duplicate_seq"] == 6
    assert val.validate(_msg(keys["7"], seq=0, epoch=100, sender="7"), NOW) is not None   # per sender
    assert val.signed and "signed" in val.mode


def test_unsigned_mode_says_so_and_still_keys_seqs_on_epochs():
    val = FeatureValidator(SHAPE, ["3"], "0", max_age_s=1.0)
    assert not val.signed and "UNSIGNED" in val.mode
    assert val.validate(_msg(None, seq=0, epoch=1), NOW) is not None
    assert val.validate(_msg(None, seq=0, epoch=1), NOW) is None
    assert val.validate(_msg(None, seq=0, epoch=2), NOW) is not None
