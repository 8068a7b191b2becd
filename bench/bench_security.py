"""Cost of authenticated V2V features: sign + verify of one feature message, and the ego's whole
validation signed against unsigned.

    .venv/bin/python bench/bench_security.py [--checkpoint v2vlc_core/checkpoints/cpu_rt_v2vam_lcrn__lossy.pt]
        [--codec raw] [--reps 200] [--json out.json]

The feature is a seeded tensor of the checkpoint's feature shape (the default's: 147 KB raw),
in a message as a CAV node builds it. Timed per message (median and p95 over ``--reps``):
``sign_ms`` (chunk digests + Ed25519 signature, the CAV), ``verify_ms`` (signature and chunk
digests, the ego), ``validate_unsigned_ms`` / ``validate_signed_ms`` (the ego's whole
``validate_feature``: checks, decode, plausibility, with and without the signature).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from v2vlc_core.channel.codec import encode_tensor  # noqa: E402
from v2vlc_core.runtime.validate import FeatureFields, SeqTracker, plausible_range, validate_feature  # noqa: E402
from v2vlc_core.security import Keyring, Signer, keyring_path, make_keys, private_key_path  # noqa: E402

DEFAULT_CKPT = Path(__file__).resolve().parents[1] / "v2vlc_core" / "checkpoints" / "cpu_rt_v2vam_lcrn__lossy.pt"


def _timed(fn, reps: int) -> dict:
    fn()   # warm
    ms = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ms.append((time.perf_counter() - t0) * 1e3)
    ms.sort()
    return {"p50": statistics.median(ms), "p95": ms[int(0.95 * (len(ms) - 1))], "mean": statistics.fmean(ms)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", default=str(DEFAULT_CKPT), help="its feature shape and range are used")
    ap.add_argument("--codec", default="raw", help="wire codec of the feature")
    ap.add_argument("--reps", type=int, default=200, help="messages timed per measurement")
    ap.add_argument("--json", default=None, help="also write the results here")
    args = ap.parse_args(argv)
    import torch

    from v2vlc_core.checkpoint import read_checkpoint

    torch.set_num_threads(1)   # as the ego node (threads: 1)
    state = read_checkpoint(args.checkpoint)
    shape = tuple(int(s) for s in state["config_obj"].feature_shape)
    vrange = plausible_range(state.get("feature_range"))
    x = np.random.default_rng(0).uniform(0.0, 4.0, shape).astype(np.float32)
    data, params = encode_tensor(x, args.codec)
    with tempfile.TemporaryDirectory() as tmp:
        make_keys(tmp, ["0", "1"])
        signer, ring = Signer.from_file(private_key_path(tmp, "1")), Keyring.from_file(keyring_path(tmp))
    msg = FeatureFields(sender_id="1", ego_id="0", stamp_ns=10**18, seq=0, dtype="float32", shape=list(shape),
                        codec=args.codec, codec_params=json.dumps(params, sort_keys=True), data=data,
                        frame_id="cav_0_lidar", epoch=12345)
    msg.chunk_digests, msg.signature = signer.sign(msg)
    def validate(keyring):
        return lambda: validate_feature(msg, shape, ["1"], "0", 10**18, 2.0, 0.5, SeqTracker(), keyring=keyring,
                                        value_range=vrange)

    out = {"checkpoint": str(args.checkpoint), "shape": list(shape), "codec": args.codec, "payload_bytes": len(data),
           "auth_bytes": len(msg.chunk_digests) + len(msg.signature), "reps": args.reps,
           "sign_ms": _timed(lambda: signer.sign(msg), args.reps),
           "verify_ms": _timed(lambda: ring.verify(msg), args.reps),
           "validate_unsigned_ms": _timed(validate(None), args.reps),
           "validate_signed_ms": _timed(validate(ring), args.reps)}
    out["sign_plus_verify_ms_p50"] = out["sign_ms"]["p50"] + out["verify_ms"]["p50"]
    print(json.dumps(out, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
