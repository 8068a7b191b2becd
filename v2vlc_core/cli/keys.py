"""`v2vlc keys make OUT_DIR --vehicles 1 2 3`: a scenario keyring for signed V2V features.

Writes one Ed25519 private key per vehicle (``vehicle_<id>.key``, mode 0600) and the public
keyring (``keyring.json``: vehicle id -> public key) into OUT_DIR (``v2vlc_core.security.auth``).
A scenario uses it with ``keys: OUT_DIR``: every CAV signs its features with its own key, the
ego verifies them against the keyring.
"""

from __future__ import annotations


def register(sub):
    p = sub.add_parser("keys", help="make the signing keys of a scenario (signed V2V features)",
                       description="Key material for authenticated V2V features (Ed25519).")
    g = p.add_subparsers(dest="keys_verb", metavar="VERB")
    p.set_defaults(group_parser=p)
    m = g.add_parser("make", help="one private key per vehicle and the public keyring",
                     description="Write OUT_DIR/vehicle_<id>.key (mode 0600) for every vehicle and "
                     "OUT_DIR/keyring.json (vehicle id -> public key). Existing files are replaced.")
    m.add_argument("out_dir", help="folder for the keys (created)")
    m.add_argument("--vehicles", nargs="+", required=True, help="vehicle ids, e.g. the bag's ego and CAVs")
    m.set_defaults(func=_make)


def _make(args) -> int:
    import json

    from ..security.auth import make_keys

    made = make_keys(args.out_dir, args.vehicles)
    print(json.dumps({"keyring": str(made["keyring"]), "keys": {k: str(v) for k, v in made["keys"].items()}}))
    return 0
