"""Ego side: check a received feature message before it can reach the fusion.

A message is described by :class:`FeatureFields` (the fields of ``msgs/FeatureMap`` as plain
Python: ``v2vlc_ros.convert.feature_fields`` copies them out of the ROS message; a dict with the
same keys works too).
:func:`validate_feature` returns the decoded ``(C, H, W)`` float32 tensor and its valid-element
mask, or raises :class:`RejectedMessage` whose ``reason`` is one of :data:`REASONS`. Nothing
else escapes: any malformed field ends in a rejection, never in another exception.

Checks, in this order (cheap ones first, the decode last):

``unknown_sender``  sender_id not in the known set (ids longer than :data:`MAX_ID_LEN` never are)
``wrong_ego``       ego_id is not this ego (the feature lies on another vehicle's grid)
``stale_stamp``     stamp older than ``now - max_age_s``
``future_stamp``    stamp newer than ``now + max_future_s`` (clock skew allowance)
``wrong_dtype``     dtype is not ``"float32"`` (the only decoded type the model takes)
``wrong_shape``     shape is not the model's ``(C, H, W)``
``bad_codec``       unknown codec, codec_params not a JSON object, missing_ranges not pairs
                    inside the payload (or more of them than :func:`max_missing_pairs`), corrupt
                    compressed data, bad int8 parameters
``wrong_size``      payload size does not match shape x codec element size (zlib: larger than
                    the bound of compressing it, or inflating to another size) - checked before
                    the payload is copied or hashed
``unsigned``        signed mode (a keyring): the message carries no signature
``bad_signature``   signed mode: no key for the sender, or the signature does not verify
``duplicate_seq``   this sender's seq was already accepted in this epoch (replay / duplicate)
``nan_or_inf``      a decoded element is NaN or Inf
``out_of_range``    a valid element lies outside the plausible range (:func:`plausible_range` of
                    the checkpoint's recorded feature range)

Only accepted messages enter the seq history, so a rejected (e.g. garbled or spoofed) copy never
makes the good one a "duplicate". The seq history is per sender and per epoch (the sender's random
id of one node start, :func:`v2vlc_core.security.new_epoch`): a restarted sender starts a new
epoch and its seq may restart at 0. In signed mode, bytes whose chunk digest does not match the
signed one (lost or changed on the way) are erased like missing ranges
(:mod:`v2vlc_core.security.auth`). Without a keyring nothing is authenticated (benchmarks only):
any process reaching the ego's topics can then claim a known sender's id.
"""

from __future__ import annotations

import json
from collections import OrderedDict, deque
from dataclasses import dataclass, field, fields

import numpy as np
import torch

from ..channel.codec import CODECS, CodecError, decode_tensor, payload_bounds
from ..errors import V2VLCError
from ..security.auth import SignatureError

REASONS = ("unknown_sender", "wrong_ego", "wrong_shape", "wrong_dtype", "wrong_size", "bad_codec",
           "nan_or_inf", "stale_stamp", "future_stamp", "duplicate_seq", "unsigned", "bad_signature",
           "out_of_range")
#: longest sender id looked at; longer ones are unknown senders (and never logged whole)
MAX_ID_LEN = 64


class RejectedMessage(V2VLCError):
    """A feature message failed a check; ``reason`` is one of :data:`REASONS`."""

    def __init__(self, reason: str, detail: str = ""):
        if reason not in REASONS:
            raise ValueError(f"RejectedMessage: unknown reason {reason!r}")
        self.reason = reason
        self.detail = detail
        super().__init__(f"{reason}: {detail}" if detail else reason)


def stamp_to_ns(sec: int, nanosec: int) -> int:
    """ROS ``builtin_interfaces/Time`` (sec, nanosec) -> integer nanoseconds (the runtime's stamp key)."""
    return int(sec) * 1_000_000_000 + int(nanosec)


@dataclass
class FeatureFields:
    """One received feature message as plain Python (``msgs/FeatureMap``).

    stamp_ns: header stamp in integer nanoseconds (:func:`stamp_to_ns`);
    codec_params: JSON string (or an already parsed dict);
    missing_ranges: flattened ``[start, end)`` byte pairs, as in the message;
    sender_position: ``sender_pose.position`` (x, y, z) as in the message (ROS, right-handed),
    or None when not known; epoch: the sender's session id; chunk_digests / signature: its
    authentication (:mod:`v2vlc_core.security.auth`), empty when unsigned.
    """

    sender_id: str
    ego_id: str
    stamp_ns: int
    seq: int
    dtype: str
    shape: tuple
    codec: str
    codec_params: str | dict
    data: bytes
    missing_ranges: list = field(default_factory=list)
    frame_id: str = ""
    sender_position: tuple | None = None
    epoch: int = 0
    chunk_digests: bytes = b""
    signature: bytes = b""

    @classmethod
    def from_dict(cls, d: dict) -> FeatureFields:
        """Build from a dict with the same keys (unknown keys are ignored, missing ones default)."""
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


class RejectCounter:
    """Diagnostics: accepted count, rejections per reason, total rejections, last detail."""

    def __init__(self):
        self.counts = {r: 0 for r in REASONS}
        self.accepted = 0
        self.last: str = ""

    @property
    def total(self) -> int:
        """All rejections so far."""
        return sum(self.counts.values())

    def reject(self, err: RejectedMessage) -> None:
        """Count one rejection."""
        self.counts[err.reason] += 1
        self.last = str(err)

    def accept(self) -> None:
        """Count one accepted message."""
        self.accepted += 1

    def as_dict(self) -> dict:
        """Flat dict for a DiagnosticArray: ``accepted``, ``rejected_total``, ``rejected_<reason>``."""
        return {"accepted": self.accepted, "rejected_total": self.total,
                **{f"rejected_{r}": n for r, n in self.counts.items()}}


class SeqTracker:
    """Seq numbers accepted per sender and epoch, the last ``window`` of each; at most
    ``max_epochs`` epochs per sender and ``max_senders`` senders (least recently used out), so
    the state is bounded whatever arrives. Only verified senders may be added (the validator
    adds accepted messages only)."""

    def __init__(self, window: int = 256, max_epochs: int = 4, max_senders: int = 256):
        self.window, self.max_epochs, self.max_senders = int(window), int(max_epochs), int(max_senders)
        self._seen: OrderedDict[str, OrderedDict[int, tuple[deque, set]]] = OrderedDict()

    def seen(self, sender: str, seq: int, epoch: int = 0) -> bool:
        """True when ``seq`` of ``sender`` in ``epoch`` is among the remembered accepted ones."""
        entry = self._seen.get(sender, {}).get(epoch)
        return entry is not None and seq in entry[1]

    def add(self, sender: str, seq: int, epoch: int = 0) -> None:
        """Remember an accepted ``seq``; the oldest falls out beyond the window."""
        epochs = self._seen.setdefault(sender, OrderedDict())
        self._seen.move_to_end(sender)
        while len(self._seen) > self.max_senders:
            self._seen.popitem(last=False)
        order, members = epochs.setdefault(epoch, (deque(), set()))
        epochs.move_to_end(epoch)
        while len(epochs) > self.max_epochs:
            epochs.popitem(last=False)
        if seq in members:
            return
        order.append(seq)
        members.add(seq)
        if len(order) > self.window:
            members.discard(order.popleft())

    @property
    def senders(self) -> int:
        """Senders tracked now."""
        return len(self._seen)


def _as_fields(msg) -> FeatureFields:
    if isinstance(msg, FeatureFields):
        return msg
    if isinstance(msg, dict):
        try:
            return FeatureFields.from_dict(msg)
        except TypeError as exc:  # a required key is missing
            raise RejectedMessage("bad_codec", f"message fields incomplete: {exc}") from None
    raise RejectedMessage("bad_codec", f"message must be FeatureFields or dict, got {type(msg).__name__}")


def max_missing_pairs(n: int) -> int:
    """Most ``[start, end)`` pairs accepted in ``missing_ranges`` of an ``n``-byte payload: one per
    64 bytes (fragments are larger), so the list costs at most a fraction of the payload."""
    return 16 + n // 64


def _pairs(flat, n: int) -> list[tuple[int, int]]:
    flat = flat if flat is not None else []
    try:
        count = len(flat)
    except TypeError:
        raise RejectedMessage("bad_codec", f"missing_ranges must be a list, got {type(flat).__name__}") from None
    if count > 2 * max_missing_pairs(n):   # before looking at the items
        raise RejectedMessage("bad_codec", f"missing_ranges has {count // 2} pairs (max {max_missing_pairs(n)})")
    try:
        vals = [int(v) for v in flat]
    except (TypeError, ValueError, OverflowError):
        raise RejectedMessage("bad_codec", f"missing_ranges must be integers, got {str(flat)[:80]}") from None
    if len(vals) % 2:
        raise RejectedMessage("bad_codec", f"missing_ranges has an odd count ({len(vals)})")
    pairs = list(zip(vals[0::2], vals[1::2]))
    for s, e in pairs:
        if not (0 <= s <= e <= n):
            raise RejectedMessage("bad_codec", f"missing range [{s}, {e}) is outside the {n}-byte payload")
    return pairs


def max_payload_bytes(expected_shape) -> int:
    """The largest payload any codec may carry for a tensor of ``expected_shape`` (zlib of raw
    float32 at its worst): the ego node cuts longer payloads before copying them."""
    return max(payload_bounds(c, expected_shape)[1] for c in CODECS)


def plausible_range(feature_range) -> tuple[float, float] | None:
    """The accepted value range for a checkpoint's recorded ``feature_range`` ``(lo, hi)`` (from
    training data): widened by its own span on each side, because other scenes reach a little
    further; None (no check) when the checkpoint recorded none."""
    if not feature_range:
        return None
    lo, hi = (float(v) for v in feature_range)
    span = max(hi - lo, 1e-6)
    return lo - span, hi + span


def validate_feature(msg, expected_shape, known_senders, ego_id, now_ns: int, max_age_s: float,
                     max_future_s: float = 0.1, seq_tracker: SeqTracker | None = None, keyring=None,
                     value_range: tuple[float, float] | None = None):
    """Check and decode one received feature message (see the module docstring for the checks).

    Args:
        msg: :class:`FeatureFields` or a dict with its keys.
        expected_shape: the model's ``(C, H, W)`` (``cfg.feature_shape``).
        known_senders: ids (strings) of the CAVs this ego accepts features from.
        ego_id: this ego's id (string).
        now_ns: reference time in integer ns - the ego's latest own scan stamp (replay) or
            its clock; stamps are judged against it.
        max_age_s / max_future_s: accepted stamp window ``[now - max_age, now + max_future]``.
        seq_tracker: per-sender seq history; when given, a repeated seq (in the same epoch) is
            ``duplicate_seq`` and an accepted message's seq is recorded.
        keyring: ``security.Keyring``: signed mode (unsigned / badly signed messages rejected,
            unverified bytes erased); None: no authentication.
        value_range: ``(lo, hi)`` plausible values (:func:`plausible_range`); None: no check.

    Returns:
        ``(feature (C, H, W) torch.float32, valid_mask (C, H, W) torch.bool or None)``; invalid
        elements (lost bytes) are already 0 in the feature; ``None`` means all valid.

    Raises:
        RejectedMessage: with ``reason`` in :data:`REASONS`.
    """
    m = _as_fields(msg)
    sender, seq, epoch = _check_header(m, known_senders, ego_id, now_ns, max_age_s, max_future_s)
    expected = _check_layout(m, expected_shape)
    unverified = _check_signature(m, keyring)
    if seq_tracker is not None and seq_tracker.seen(sender, seq, epoch):
        raise RejectedMessage("duplicate_seq", f"seq {seq} of sender {sender!r} (epoch {epoch}) was already received")
    feat, mask = _decode(m, expected, unverified)
    _check_values(feat, mask, value_range)
    if seq_tracker is not None:
        seq_tracker.add(sender, seq, epoch)
    return feat, mask


def _check_header(m: FeatureFields, known_senders, ego_id, now_ns: int, max_age_s: float,
                  max_future_s: float) -> tuple[str, int, int]:
    """Who, for whom, when: sender, ego, stamp window -> (sender, seq, epoch)."""
    sender = m.sender_id if isinstance(m.sender_id, str) else str(m.sender_id)[:MAX_ID_LEN + 1]
    if len(sender) > MAX_ID_LEN or sender not in {str(s) for s in known_senders}:
        raise RejectedMessage("unknown_sender", f"sender {sender[:MAX_ID_LEN]!r}{'...' * (len(sender) > MAX_ID_LEN)} "
                              f"is not one of {sorted(map(str, known_senders))}")
    if str(m.ego_id)[:MAX_ID_LEN + 1] != str(ego_id):
        raise RejectedMessage("wrong_ego", f"message is for ego {str(m.ego_id)[:MAX_ID_LEN]!r}, this ego is {ego_id!r}")
    try:
        stamp, seq, epoch = int(m.stamp_ns), int(m.seq), int(m.epoch)
    except (TypeError, ValueError, OverflowError):   # OverflowError: int(inf)
        raise RejectedMessage("stale_stamp", f"stamp/seq/epoch not integers: {str(m.stamp_ns)[:40]}, "
                              f"{str(m.seq)[:40]}, {str(m.epoch)[:40]}") from None
    if not -2**63 <= stamp < 2**63:   # beyond int64 ns (a ROS stamp never is): its age is no float
        raise RejectedMessage("stale_stamp" if stamp < 0 else "future_stamp", "stamp outside the int64 range")
    age = (int(now_ns) - stamp) / 1e9
    if age > max_age_s:
        raise RejectedMessage("stale_stamp", f"stamp is {age:.3f} s old (max {max_age_s} s)")
    if -age > max_future_s:
        raise RejectedMessage("future_stamp", f"stamp is {-age:.3f} s in the future (max {max_future_s} s)")
    return sender, seq, epoch


def _check_layout(m: FeatureFields, expected_shape) -> tuple:
    """What the payload claims to be: dtype, shape, codec name, payload size -> the expected (C, H, W)."""
    if str(m.dtype) != "float32":
        raise RejectedMessage("wrong_dtype", f"dtype {str(m.dtype)[:40]!r}, expected 'float32'")
    expected = tuple(int(s) for s in expected_shape)
    try:
        if len(m.shape) != len(expected):   # before looking at the items
            raise RejectedMessage("wrong_shape", f"shape has {len(m.shape)} dimensions, expected {list(expected)}")
        shape = tuple(int(s) for s in m.shape)
    except (TypeError, ValueError):
        raise RejectedMessage("wrong_shape", f"shape {str(m.shape)[:80]} is not a list of integers") from None
    if shape != expected:
        raise RejectedMessage("wrong_shape", f"shape {list(shape)[:8]}, expected {list(expected)}")
    if m.codec not in CODECS:
        raise RejectedMessage("bad_codec", f"unknown codec {str(m.codec)[:40]!r}")
    if not isinstance(m.data, (bytes, bytearray, memoryview)):
        raise RejectedMessage("wrong_size", f"data must be bytes, got {type(m.data).__name__}")
    least, most = payload_bounds(m.codec, expected)
    n = len(m.data)
    if not least <= n <= most:
        need = f"needs {most}" if least == most else f"allows {least} to {most}"
        raise RejectedMessage("wrong_size", f"{n} bytes, {m.codec} of shape {list(expected)} {need}")
    return expected


def _check_signature(m: FeatureFields, keyring) -> list[tuple[int, int]]:
    """Signed mode: the message's signature (raises ``unsigned`` / ``bad_signature``) -> the byte
    ranges whose chunks do not match their signed digests (to erase). No keyring: nothing."""
    if keyring is None:
        return []
    try:
        return keyring.verify(m)
    except SignatureError as err:
        raise RejectedMessage(err.reason, str(err)) from None
    except (TypeError, ValueError) as exc:   # signature / digest fields that are not bytes
        raise RejectedMessage("bad_signature", f"signature fields malformed ({exc})") from None


def _check_values(feat: torch.Tensor, mask, value_range) -> None:
    """Plausibility: every valid element inside ``value_range`` (a finite 3e38 must not reach fusion)."""
    if value_range is None:
        return
    lo, hi = value_range
    bad = (feat < lo) | (feat > hi)
    if mask is not None:
        bad &= mask
    if bool(bad.any()):
        vals = feat[bad]
        raise RejectedMessage("out_of_range", f"{int(bad.sum())} values outside [{lo:.4g}, {hi:.4g}] "
                              f"(min {float(vals.min()):.4g}, max {float(vals.max()):.4g})")


def _codec_params(params) -> dict:
    if isinstance(params, (str, bytes)):
        if len(params) > 4096:
            raise RejectedMessage("bad_codec", f"codec_params has {len(params)} characters (max 4096)")
        try:
            params = json.loads(params) if params else {}
        except (ValueError, UnicodeDecodeError, RecursionError):   # RecursionError: "[[[[..." nesting
            raise RejectedMessage("bad_codec", f"codec_params is not JSON: {params[:80]!r}") from None
    if not isinstance(params, dict):
        raise RejectedMessage("bad_codec", f"codec_params must be a JSON object, got {type(params).__name__}")
    return params


def _decode(m: FeatureFields, expected: tuple, unverified=()):
    """The payload itself: codec parameters, missing ranges (+ the ``unverified`` ones of signed
    mode), decode, NaN/Inf -> (feature, mask or None). Layout and size are already checked."""
    params = _codec_params(m.codec_params)
    ranges = _pairs(m.missing_ranges, len(m.data)) + list(unverified)
    try:
        arr, mask = decode_tensor(m.data, "float32", expected, m.codec, params, ranges)
    except CodecError as exc:
        text = str(exc)
        if "NaN or Inf" in text:
            raise RejectedMessage("nan_or_inf", text) from None
        if "decompresses to" in text or "allows at most" in text or "block counts need" in text:
            raise RejectedMessage("wrong_size", text) from None
        raise RejectedMessage("bad_codec", text) from None
    feat = torch.from_numpy(np.ascontiguousarray(arr, dtype=np.float32))
    return feat, (None if mask is None else torch.from_numpy(np.ascontiguousarray(mask)))


class FeatureValidator:
    """Stateful wrapper for the ego node: one seq history and one :class:`RejectCounter`.

    ``validate(msg, now_ns)`` returns what :func:`validate_feature` returns, or ``None`` for a
    rejected message (counted in ``self.counter``; the exception is in ``self.last_error``).
    ``keyring`` (``security.Keyring``) switches on signed mode; ``value_range`` the plausibility check.
    """

    def __init__(self, expected_shape, known_senders, ego_id, max_age_s: float,
                 max_future_s: float = 0.1, seq_window: int = 256, keyring=None,
                 value_range: tuple[float, float] | None = None):
        self.expected_shape = tuple(int(s) for s in expected_shape)
        self.known_senders = {str(s) for s in known_senders}
        self.ego_id = str(ego_id)
        self.max_age_s = float(max_age_s)
        self.max_future_s = float(max_future_s)
        self.keyring = keyring
        self.value_range = value_range
        self.seq = SeqTracker(seq_window, max_senders=max(1, len(self.known_senders)))
        self.counter = RejectCounter()
        self.last_error: RejectedMessage | None = None

    @property
    def signed(self) -> bool:
        """Whether senders are authenticated (a keyring was given)."""
        return self.keyring is not None

    @property
    def mode(self) -> str:
        """One line for logs and diagnostics: signed, or the unauthenticated benchmark mode."""
        if self.signed:
            return "signed (ed25519, keyring)"
        return "UNSIGNED: no keyring, any sender id is believed (benchmarks only)"

    def validate(self, msg, now_ns: int):
        """Validated ``(feature, mask)`` or ``None`` (rejected and counted)."""
        try:
            out = validate_feature(msg, self.expected_shape, self.known_senders, self.ego_id, now_ns,
                                   self.max_age_s, self.max_future_s, self.seq, self.keyring, self.value_range)
        except RejectedMessage as err:
            self.counter.reject(err)
            self.last_error = err
            return None
        self.counter.accept()
        return out


__all__ = ["MAX_ID_LEN", "REASONS", "FeatureFields", "FeatureValidator", "RejectCounter", "RejectedMessage",
           "SeqTracker", "max_missing_pairs", "max_payload_bytes", "plausible_range", "stamp_to_ns", "validate_feature"]
