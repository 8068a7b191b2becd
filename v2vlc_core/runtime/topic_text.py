"""Text of the topic tool (``v2vlc topic``): messages as valid YAML, the FeatureMap summary,
the ``hz`` / ``bw`` reports. Works on any generated message object (duck-typed through
``get_fields_and_field_types``); no ROS import.
"""

from __future__ import annotations

#: sequences longer than this print as '<sequence of N elements>' (ros2 topic echo's default)
TRUNCATE_LENGTH = 128


def _plain_value(v, truncate: int | None, no_arr: bool):
    if hasattr(v, "get_fields_and_field_types"):
        return to_plain(v, truncate, no_arr)
    if isinstance(v, str) or not hasattr(v, "__len__"):
        return v.item() if hasattr(v, "item") else v
    n = len(v)
    if no_arr or (truncate is not None and n > truncate):
        return f"<sequence of {n} elements>"
    items = list(v)
    return [_plain_value(x, truncate, no_arr) for x in items]


def to_plain(msg, truncate: int | None = TRUNCATE_LENGTH, no_arr: bool = False) -> dict:
    """A ROS message as plain data (dicts in field order, lists, scalars): sequences longer than
    ``truncate`` (None: never) - or every sequence with ``no_arr`` - become a
    ``'<sequence of N elements>'`` string."""
    return {name: _plain_value(getattr(msg, name), truncate, no_arr) for name in msg.get_fields_and_field_types()}


def select_field(data: dict, field: str):
    """The value at a dotted ``field`` path (``header.stamp``) of :func:`to_plain`'s output;
    ValueError naming the fields there when the path does not exist."""
    cur = data
    for part in field.split("."):
        if isinstance(cur, list) and part.isdigit() and int(part) < len(cur):
            cur = cur[int(part)]
        elif isinstance(cur, dict) and part in cur:
            cur = cur[part]
        else:
            have = list(cur) if isinstance(cur, dict) else f"a {type(cur).__name__}"
            raise ValueError(f"--field {field}: no {part!r} here (have {have})")
    return cur


def to_yaml(data) -> str:
    """Valid YAML of plain data, in field order (one message of ``topic echo``)."""
    import yaml

    return yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=100, allow_unicode=True)


def to_lines(msg, truncate: int | None = TRUNCATE_LENGTH, no_arr: bool = False) -> list[str]:
    """The YAML lines of a ROS message (:func:`to_plain` then :func:`to_yaml`)."""
    return to_yaml(to_plain(msg, truncate, no_arr)).splitlines()


def feature_summary(msg) -> dict:
    """The summary printed for a FeatureMap (no payload), as plain data."""
    mr = [int(x) for x in msg.missing_ranges]
    pairs = [[mr[i], mr[i + 1]] for i in range(0, len(mr) - 1, 2)]
    return {
        "sender_id": str(msg.sender_id), "ego_id": str(msg.ego_id), "seq": int(msg.seq),
        "stamp": f"{msg.header.stamp.sec}.{msg.header.stamp.nanosec:09d}", "frame_id": msg.header.frame_id,
        "shape": [int(s) for s in msg.shape], "dtype": msg.dtype, "codec": msg.codec,
        "codec_params": msg.codec_params, "bytes": len(msg.data),
        "missing_ranges": {"count": len(pairs), "bytes": sum(e - s for s, e in pairs),
                           "first": pairs[:TRUNCATE_LENGTH // 16]},
    }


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
