"""Security of the V2V graph: signed feature messages and the scenario keyring (``auth``)."""

from .auth import (
    CHUNK,
    DIGEST,
    Keyring,
    SignatureError,
    Signer,
    chunk_digests,
    keyring_path,
    make_keys,
    new_epoch,
    private_key_path,
    signed_bytes,
)

__all__ = ["CHUNK", "DIGEST", "Keyring", "SignatureError", "Signer", "chunk_digests", "keyring_path",
           "make_keys", "new_epoch", "private_key_path", "signed_bytes"]
