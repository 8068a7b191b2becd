"""Ego side: check a received feature message before it can reach the fusion.

A message is described by :class:`FeatureFields` (the fields of ``msgs/FeatureMap`` as plain
Python: ``v2vlc_ros.convert.feature_fields`` copies them out of the ROS message; a dict with the
same keys works too).
:func:`validate_feature` returns the decoded ``(C, H, W)`` float32 tensor and its valid-element
mask, or raises :class:`RejectedMessage` whose ``reason`` is one of :data:`REASONS`. Nothing
else escapes: any malformed field ends in a rejection, never in another exception.

Checks, in this order (cheap ones first, the decode last):

``unknown_sender``  sender_id not in the known set
``wrong_ego``       ego_id is not this ego (the feature lies on another vehicle's grid)
``stale_stamp``     stamp older than ``now - max_age_s``
``future_stamp``    stamp newer than ``now + max_future_s`` (clock skew allowance)
``duplicate_seq``   this sender's seq was already accepted (replay / duplicate delivery)
``wrong_dtype``     dtype is not ``"float32"`` (the only decoded type the model takes)
``wrong_shape``     shape is not the model's ``(C, H, W)``
``bad_codec``       unknown codec, codec_params not a JSON object, missing_ranges not pairs
                    inside the payload, corrupt compressed data, bad int8 parameters
``wrong_size``      payload size does not match shape x codec element size
``nan_or_inf``      a decoded element is NaN or Inf

Only accepted messages enter the seq history, so a rejected (e.g. garbled) copy never makes
the good one a "duplicate".
"""

from __future__ import annotations

import json
from collections import deque
from dataclasses import dataclass, field, fields

import numpy as np
import torch

from ..channel.codec import BASE_CODECS, CODECS, CodecError, decode_tensor
from ..errors import V2VLCError

REASONS = ("unknown_sender", "wrong_ego", "wrong_shape", "wrong_dtype", "wrong_size", "bad_codec",
           "nan_or_inf", "stale_stamp", "future_stamp", "duplicate_seq")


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
    or None when not known.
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
    """Seq numbers accepted per sender, the last ``window`` of each (bounded memory)."""

    def __init__(self, window: int = 256):
        self.window = int(window)
        self._seen: dict[str, tuple[deque, set]] = {}

    def seen(self, sender: str, seq: int) -> bool:
        """True when ``seq`` of ``sender`` is among the remembered accepted ones."""
        entry = self._seen.get(sender)
        return entry is not None and seq in entry[1]

    def add(self, sender: str, seq: int) -> None:
        """Remember an accepted ``seq``; the oldest falls out beyond the window."""
        order, members = self._seen.setdefault(sender, (deque(), set()))
        if seq in members:
            return
        order.append(seq)
        members.add(seq)
        if len(order) > self.window:
            members.discard(order.popleft())


def _as_fields(msg) -> FeatureFields:
    if isinstance(msg, FeatureFields):
        return msg
    if isinstance(msg, dict):
        try:
            return FeatureFields.from_dict(msg)
        except TypeError as exc:  # a required key is missing
            raise RejectedMessage("bad_codec", f"message fields incomplete: {exc}") from None
    raise RejectedMessage("bad_codec", f"message must be FeatureFields or dict, got {type(msg).__name__}")


def _pairs(flat, n: int) -> list[tuple[int, int]]:
    try:
        vals = [int(v) for v in (flat if flat is not None else [])]
    except (TypeError, ValueError):
        raise RejectedMessage("bad_codec", f"missing_ranges must be integers, got {flat!r}") from None
    if len(vals) % 2:
        raise RejectedMessage("bad_codec", f"missing_ranges has an odd count ({len(vals)})")
    pairs = list(zip(vals[0::2], vals[1::2]))
    for s, e in pairs:
        if not (0 <= s <= e <= n):
            raise RejectedMessage("bad_codec", f"missing range [{s}, {e}) is outside the {n}-byte payload")
    return pairs


def validate_feature(msg, expected_shape, known_senders, ego_id, now_ns: int, max_age_s: float,
                     max_future_s: float = 0.1, seq_tracker: SeqTracker | None = None):
    """Check and decode one received feature message (see the module docstring for the checks).

    Args:
        msg: :class:`FeatureFields` or a dict with its keys.
        expected_shape: the model's ``(C, H, W)`` (``cfg.feature_shape``).
        known_senders: ids (strings) of the CAVs this ego accepts features from.
        ego_id: this ego's id (string).
        now_ns: reference time in integer ns - the ego's latest own scan stamp (replay) or
            its clock; stamps are judged against it.
        max_age_s / max_future_s: accepted stamp window ``[now - max_age, now + max_future]``.
        seq_tracker: per-sender seq history; when given, a repeated seq is ``duplicate_seq``
            and an accepted message's seq is recorded.

    Returns:
        ``(feature (C, H, W) torch.float32, valid_mask (C, H, W) torch.bool or None)``; invalid
        elements (lost bytes) are already 0 in the feature; ``None`` means all valid.

    Raises:
        RejectedMessage: with ``reason`` in :data:`REASONS`.
    """
    m = _as_fields(msg)
    sender, seq = _check_header(m, known_senders, ego_id, now_ns, max_age_s, max_future_s, seq_tracker)
    expected = _check_layout(m, expected_shape)
    feat, mask = _decode(m, expected)
    if seq_tracker is not None:
        seq_tracker.add(sender, seq)
    return feat, mask


def _check_header(m: FeatureFields, known_senders, ego_id, now_ns: int, max_age_s: float,
                  max_future_s: float, seq_tracker: SeqTracker | None) -> tuple[str, int]:
    """Who, for whom, when: sender, ego, stamp window, seq -> (sender, seq)."""
    sender = str(m.sender_id)
    if sender not in {str(s) for s in known_senders}:
        raise RejectedMessage("unknown_sender", f"sender {sender!r} is not one of {sorted(map(str, known_senders))}")
    if str(m.ego_id) != str(ego_id):
        raise RejectedMessage("wrong_ego", f"message is for ego {m.ego_id!r}, this ego is {ego_id!r}")
    try:
        stamp, seq = int(m.stamp_ns), int(m.seq)
    except (TypeError, ValueError):
        raise RejectedMessage("stale_stamp", f"stamp/seq not integers: {m.stamp_ns!r}, {m.seq!r}") from None
    age = (int(now_ns) - stamp) / 1e9
    if age > max_age_s:
        raise RejectedMessage("stale_stamp", f"stamp is {age:.3f} s old (max {max_age_s} s)")
    if -age > max_future_s:
        raise RejectedMessage("future_stamp", f"stamp is {-age:.3f} s in the future (max {max_future_s} s)")
    if seq_tracker is not None and seq_tracker.seen(sender, seq):
        raise RejectedMessage("duplicate_seq", f"seq {seq} of sender {sender!r} was already received")
    return sender, seq


def _check_layout(m: FeatureFields, expected_shape) -> tuple:
    """What the payload claims to be: dtype, shape, codec name -> the expected (C, H, W)."""
    if str(m.dtype) != "float32":
        raise RejectedMessage("wrong_dtype", f"dtype {m.dtype!r}, expected 'float32'")
    try:
        shape = tuple(int(s) for s in m.shape)
    except (TypeError, ValueError):
        raise RejectedMessage("wrong_shape", f"shape {m.shape!r} is not a list of integers") from None
    expected = tuple(int(s) for s in expected_shape)
    if shape != expected:
        raise RejectedMessage("wrong_shape", f"shape {list(shape)}, expected {list(expected)}")
    if m.codec not in CODECS:
        raise RejectedMessage("bad_codec", f"unknown codec {m.codec!r}")
    return expected


def _codec_params(params) -> dict:
    if isinstance(params, (str, bytes)):
        try:
            params = json.loads(params) if params else {}
        except (ValueError, UnicodeDecodeError):
            raise RejectedMessage("bad_codec", f"codec_params is not JSON: {params[:80]!r}") from None
    if not isinstance(params, dict):
        raise RejectedMessage("bad_codec", f"codec_params must be a JSON object, got {type(params).__name__}")
    return params


def _decode(m: FeatureFields, expected: tuple):
    """The payload itself: codec parameters, missing ranges, size, decode, NaN/Inf ->
    (feature, mask or None)."""
    params = _codec_params(m.codec_params)
    if not isinstance(m.data, (bytes, bytearray, memoryview)):
        raise RejectedMessage("wrong_size", f"data must be bytes, got {type(m.data).__name__}")
    data = bytes(m.data)
    ranges = _pairs(m.missing_ranges, len(data))
    use_zlib = m.codec.startswith("zlib+")
    base = m.codec[5:] if use_zlib else m.codec
    n_elem = int(np.prod(expected, dtype=np.int64))
    if not use_zlib and len(data) != n_elem * BASE_CODECS[base].itemsize:
        raise RejectedMessage("wrong_size", f"{len(data)} bytes, {m.codec} of shape {list(expected)} "
                              f"needs {n_elem * BASE_CODECS[base].itemsize}")
    try:
        arr, mask = decode_tensor(data, "float32", expected, m.codec, params, ranges)
    except CodecError as exc:
        text = str(exc)
        if "NaN or Inf" in text:
            raise RejectedMessage("nan_or_inf", text) from None
        if "decompresses to" in text:
            raise RejectedMessage("wrong_size", text) from None
        raise RejectedMessage("bad_codec", text) from None
    feat = torch.from_numpy(np.ascontiguousarray(arr, dtype=np.float32))
    return feat, (None if mask is None else torch.from_numpy(np.ascontiguousarray(mask)))


class FeatureValidator:
    """Stateful wrapper for the ego node: one seq history and one :class:`RejectCounter`.

    ``validate(msg, now_ns)`` returns what :func:`validate_feature` returns, or ``None`` for a
    rejected message (counted in ``self.counter``; the exception is in ``self.last_error``).
    """

    def __init__(self, expected_shape, known_senders, ego_id, max_age_s: float,
                 max_future_s: float = 0.1, seq_window: int = 256):
        self.expected_shape = tuple(int(s) for s in expected_shape)
        self.known_senders = {str(s) for s in known_senders}
        self.ego_id = str(ego_id)
        self.max_age_s = float(max_age_s)
        self.max_future_s = float(max_future_s)
        self.seq = SeqTracker(seq_window)
        self.counter = RejectCounter()
        self.last_error: RejectedMessage | None = None

    def validate(self, msg, now_ns: int):
        """Validated ``(feature, mask)`` or ``None`` (rejected and counted)."""
        try:
            out = validate_feature(msg, self.expected_shape, self.known_senders, self.ego_id, now_ns,
                                   self.max_age_s, self.max_future_s, self.seq)
        except RejectedMessage as err:
            self.counter.reject(err)
            self.last_error = err
            return None
        self.counter.accept()
        return out


__all__ = ["REASONS", "FeatureFields", "FeatureValidator", "RejectCounter", "RejectedMessage", "SeqTracker",
           "stamp_to_ns", "validate_feature"]
