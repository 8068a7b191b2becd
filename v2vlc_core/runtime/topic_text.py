"""Text of the topic tool (``v2vlc topic``): messages as YAML-like lines, the FeatureMap summary,
the ``hz`` / ``bw`` reports. Works on any generated message object (duck-typed through
``get_fields_and_field_types``); no ROS import.
"""

from __future__ import annotations

MAX_ARRAY = 8


def _fmt_scalar(v) -> str:
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return repr(v) if (not v or v.strip() != v or ":" in v) else v
    return str(v)


def to_lines(msg, indent: int = 0, max_array: int = MAX_ARRAY) -> list[str]:
    """YAML-like lines of a ROS message; sequences longer than ``max_array`` are elided."""
    pad = "  " * indent
    lines = []
    for name in msg.get_fields_and_field_types():
        v = getattr(msg, name)
        if hasattr(v, "get_fields_and_field_types"):
            lines.append(f"{pad}{name}:")
            lines += to_lines(v, indent + 1, max_array)
        elif isinstance(v, (bytes, bytearray, list, tuple)) or hasattr(v, "__len__") and not isinstance(v, str):
            n = len(v)
            if n > max_array:
                lines.append(f"{pad}{name}: '<sequence of {n} elements>'")
            elif n and hasattr(v[0], "get_fields_and_field_types"):
                lines.append(f"{pad}{name}:")
                for item in v:
                    sub = to_lines(item, indent + 2, max_array)
                    lines.append(f"{pad}- " + sub[0].lstrip())
                    lines += sub[1:]
            else:
                lines.append(f"{pad}{name}: [{', '.join(_fmt_scalar(x) for x in list(v))}]")
        else:
            lines.append(f"{pad}{name}: {_fmt_scalar(v)}")
    return lines


def feature_summary(msg) -> list[str]:
    """The summary printed for a FeatureMap (no payload)."""
    mr = [int(x) for x in msg.missing_ranges]
    missing = sum(mr[i + 1] - mr[i] for i in range(0, len(mr) - 1, 2))
    pairs = [f"[{mr[i]}, {mr[i + 1]})" for i in range(0, min(len(mr), 2 * MAX_ARRAY) - 1, 2)]
    more = " ..." if len(mr) > 2 * MAX_ARRAY else ""
    return [
        f"sender_id: {msg.sender_id}", f"ego_id: {msg.ego_id}", f"seq: {msg.seq}",
        f"stamp: {msg.header.stamp.sec}.{msg.header.stamp.nanosec:09d}",
        f"frame_id: {msg.header.frame_id}",
        f"shape: {[int(s) for s in msg.shape]}", f"dtype: {msg.dtype}",
        f"codec: {msg.codec}", f"codec_params: {msg.codec_params}",
        f"bytes: {len(msg.data)}",
        f"missing_ranges: {len(mr) // 2} ({missing} bytes) {' '.join(pairs)}{more}".rstrip(),
    ]


def rate_report(recent: list, what: str, window: float) -> str:
    """The ``hz`` (``what == "hz"``) or ``bw`` report of ``recent`` arrivals ``[(t_s, bytes)]``
    (at least two) inside the last ``window`` seconds."""
    span = recent[-1][0] - recent[0][0]
    if what == "hz":
        gaps = [b[0] - q[0] for q, b in zip(recent, recent[1:])]
        rate = (len(recent) - 1) / span if span > 0 else float("inf")
        return f"average rate: {rate:.3f}\n\tmin: {min(gaps):.3f}s max: {max(gaps):.3f}s window: {len(recent)}"
    total = sum(n for _, n in recent)
    return (f"{total / window / 1e6:.3f} MB/s from {len(recent)} messages\n\tMessage size mean: "
            f"{total / len(recent) / 1e3:.2f} KB min: {min(n for _, n in recent) / 1e3:.2f} KB "
            f"max: {max(n for _, n in recent) / 1e3:.2f} KB")
