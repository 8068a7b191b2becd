"""The bag replay's plan without ROS: a scene MCAP streamed frame by frame, vehicles and domains,
pacing, and the re-stamping of looped passes.

The ``bag_replay`` node publishes what :meth:`BagStream.frames` yields, one context per domain of
:func:`plan_domains`, waiting :func:`rate_wait` between frames; replays on separate hosts start
together through :func:`sync_start`. The
bag is streamed (the MCAP chunk index, read in time order): one frame is in memory at a time,
whatever the bag's length. With ``loop`` N the frames are played N times; pass ``k`` is stamped
``k * (span + step)`` later (``span`` the first pass's first to last stamp, ``step`` its smallest
gap), in the message bytes too (:func:`restamp`), so stamps keep increasing.
"""

from __future__ import annotations

import os
import struct
import time
from pathlib import Path

from ..topics import vehicle_of

ORDER = {"pose": 0, "ground_truth": 1}   # inside a frame; anything else in between; lidar/points last
#: types whose stamps :func:`restamp` moves: the first field is a std_msgs/Header or a Time
#: (``header``), or tf2's list of stamped transforms (``tf``); other types are published unchanged
TF_TYPE = "tf2_msgs/msg/TFMessage"
_TIME_FIRST = {"std_msgs/Header", "Header", "std_msgs/msg/Header", "builtin_interfaces/Time",
               "builtin_interfaces/msg/Time"}


def _rank(item) -> tuple:
    kind = "/".join(item[0].strip("/").split("/")[1:])
    return (ORDER.get(kind, 5 if kind == "lidar/points" else 2), item[0])


def stamp_rule(type_name: str, definition: str) -> str | None:
    """How :func:`restamp` finds the stamps of ``type_name`` (its ros2msg ``definition``)."""
    if type_name == TF_TYPE:
        return "tf"
    for line in definition.splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            return "header" if line.split()[0] in _TIME_FIRST else None
    return None


def _shift_time(buf: bytearray, pos: int, shift_ns: int) -> None:
    sec, nsec = struct.unpack_from("<iI", buf, pos)
    t = sec * 1_000_000_000 + nsec + shift_ns
    struct.pack_into("<iI", buf, pos, t // 1_000_000_000, t % 1_000_000_000)


def _align(pos: int, n: int) -> int:
    body = pos - 4   # CDR aligns relative to the end of the 4-byte encapsulation header
    return pos + (-body % n)


def restamp(data: bytes, rule: str | None, shift_ns: int) -> bytes:
    """CDR bytes with every stamp ``rule`` knows moved by ``shift_ns`` (little-endian CDR; other
    encodings, unknown rules and a shift of 0 give the bytes back unchanged)."""
    if not shift_ns or rule is None or len(data) < 12 or data[1] != 1:
        return data
    buf = bytearray(data)
    if rule == "header":
        _shift_time(buf, 4, shift_ns)
    elif rule == "tf":   # sequence<TransformStamped>: header (stamp, frame_id), child_frame_id, 7 doubles
        (n,) = struct.unpack_from("<I", buf, 4)
        pos = 8
        for _ in range(n):
            pos = _align(pos, 4)
            _shift_time(buf, pos, shift_ns)
            pos += 8
            for _ in range(2):   # frame_id, child_frame_id
                pos = _align(pos, 4)
                pos += 4 + struct.unpack_from("<I", buf, pos)[0]
            pos = _align(pos, 8) + 7 * 8
    return bytes(buf)


class BagStream:
    """An MCAP bag opened for replay: ``topics`` (topic -> type name) and ``meta`` (metadata
    records) from its summary; :meth:`frames` streams its frames. BagFormatError (one line) when
    the bag is truncated, has no summary, or is corrupt."""

    def __init__(self, path):
        from ..scenes.bag import bag_error, check_finished, open_reader

        self.path = check_finished(path)
        try:
            with open(self.path, "rb") as f:
                reader, summary = open_reader(f, self.path)
                self.meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        except Exception as err:
            raise bag_error(self.path, err) from None
        self.topics, self._rules = {}, {}
        for ch in summary.channels.values():
            schema = summary.schemas.get(ch.schema_id)
            name = schema.name if schema else ""
            self.topics[ch.topic] = name
            self._rules[ch.topic] = stamp_rule(name, schema.data.decode(errors="replace") if schema else "")

    def _pass(self, start: int, count: int, shift_ns: int):
        """One pass: ``(log_time, [(topic, type_name, cdr bytes), ...])`` per distinct log time,
        frames ``start`` .. ``start + count`` (count 0: to the end), stamps moved by ``shift_ns``."""
        from ..scenes.bag import bag_error, open_reader

        index, t, items = -1, None, []
        try:
            with open(self.path, "rb") as f:
                reader, _ = open_reader(f, self.path)
                for schema, channel, message in reader.iter_messages(log_time_order=True):
                    if message.log_time != t:
                        if items and index >= start:
                            yield t + shift_ns, sorted(items, key=_rank)
                        index, t, items = index + 1, message.log_time, []
                        if count and index >= start + count:
                            return
                    if index >= start:
                        data = restamp(bytes(message.data), self._rules[channel.topic], shift_ns)
                        items.append((channel.topic, schema.name if schema else "", data))
        except Exception as err:
            raise bag_error(self.path, err) from None
        if items and index >= start:
            yield t + shift_ns, sorted(items, key=_rank)

    def frames(self, start: int = 0, count: int = 0, loop: int = 1):
        """The frames from index ``start`` (at most ``count``; 0: all), ``loop`` times (see the
        module doc: ``step`` is the bag's ``v2vlc_scene`` period, else 0.1 s, when a pass has a
        single frame)."""
        first = last = None
        gap = 0
        for t, items in self._pass(start, count, 0):
            if last is not None and (not gap or t - last < gap):
                gap = t - last
            first, last = (t if first is None else first), t
            yield t, items
        if loop <= 1 or first is None:
            return
        step = gap or int(self.meta.get("v2vlc_scene", {}).get("period_ns", 100_000_000))
        for k in range(1, loop):
            yield from self._pass(start, count, k * (last - first + step))


def vehicles_in(topics) -> list[str]:
    """The vehicle ids that have topics among ``topics`` (sorted strings)."""
    return sorted({v for t in topics if (v := vehicle_of(t))})


def plan_domains(vehicles, domains, in_bag, default_domain: int) -> dict[str, int]:
    """Vehicle id -> ROS domain. ``vehicles`` empty: all of ``in_bag``; ``domains`` empty:
    ``default_domain`` for all, else one per vehicle. ValueError names what does not match."""
    vehicles = list(vehicles) or list(in_bag)
    unknown = [v for v in vehicles if v not in in_bag]
    if unknown:
        raise ValueError(f"vehicles {unknown} not in the bag (has {list(in_bag)})")
    domains = list(domains) or [int(default_domain)] * len(vehicles)
    if len(domains) != len(vehicles):
        raise ValueError(f"{len(domains)} domains for {len(vehicles)} vehicles")
    return dict(zip(vehicles, domains))


def parse_counts(specs) -> dict[str, int]:
    """``["topic=n", ...]`` (empty entries skipped) -> ``{topic: n}``."""
    out = {}
    for spec in specs:
        if spec:
            topic, _, n = spec.rpartition("=")
            out[topic] = int(n)
    return out


def rate_wait(t_wall0: float, t_log0: int, log_time: int, rate: float, now: float) -> float:
    """Seconds to wait before the frame at ``log_time`` (ns) when playing at ``rate`` x the
    recorded rate from wall time ``t_wall0`` (the first frame at ``t_log0``); 0 when due or
    ``rate <= 0`` (paced by the graph instead)."""
    if rate <= 0:
        return 0.0
    return max(0.0, t_wall0 + (log_time - t_log0) / 1e9 / rate - now)


#: after the last replay is ready: the margin to the common first frame (the others poll)
SYNC_MARGIN_NS = 300_000_000


def sync_start(sync_dir, name: str, count: int, timeout_s: float, clock_ns=time.time_ns, sleep=time.sleep) -> int:
    """Replays in step without a message between them (vehicles on separate hosts share this
    machine's clock and file system): write ``<sync_dir>/<name>.ready`` with the wall-clock time
    now, wait until ``count`` replays did, and return the common start time - the latest ready
    time plus :data:`SYNC_MARGIN_NS`, the same for every replay. TimeoutError after ``timeout_s``."""
    d = Path(sync_dir)
    d.mkdir(parents=True, exist_ok=True)
    tmp = d / f".{name}.tmp"
    tmp.write_text(str(clock_ns()))
    os.replace(tmp, d / f"{name}.ready")
    end = time.monotonic() + timeout_s
    while True:
        files = list(d.glob("*.ready"))
        if len(files) >= count:
            return max(int(f.read_text()) for f in files) + SYNC_MARGIN_NS
        if time.monotonic() > end:
            raise TimeoutError(f"{len(files)} of {count} replays ready in {sync_dir} after {timeout_s} s")
        sleep(0.02)


def wait_until_wall(start_at_ns: int, now_ns: int, sleep) -> float:
    """Sleep until wall-clock ``start_at_ns`` (0: no wait); returns how late ``now_ns`` already was
    (seconds, 0 when on time)."""
    if start_at_ns <= 0:
        return 0.0
    wait_s = (start_at_ns - now_ns) / 1e9
    if wait_s > 0:
        sleep(wait_s)
        return 0.0
    return -wait_s


def topics_of(topics: dict, domain_of: dict) -> dict[str, tuple[str, str]]:
    """``{topic: (type_name, vehicle)}`` of the bag's ``topics`` (topic -> type name) of the vehicles
    in ``domain_of``."""
    return {t: (n, v) for t, n in topics.items() if (v := vehicle_of(t)) in domain_of}


def barrier_short(subscribers: dict, barrier_topics, barrier_counts: dict, expect: int) -> list[str]:
    """The start barrier's topics still short of subscribers: of ``{topic: matched count}``,
    those ending with one of ``barrier_topics`` or named in ``barrier_counts`` with fewer than
    ``barrier_counts.get(topic, expect)``."""
    return [t for t, n in subscribers.items()
            if (any(t.endswith(b) for b in barrier_topics) or t in barrier_counts)
            and n < barrier_counts.get(t, expect)]


def plan(bag, vehicles, domains, default_domain: int) -> tuple[BagStream, dict[str, int]]:
    """The replay of ``bag``: (the bag opened for streaming (:class:`BagStream`), vehicle -> domain
    (:func:`plan_domains`)). ValueError when ``bag`` is not a file or the vehicles do not match;
    BagFormatError when it cannot be read."""
    if not bag or not os.path.isfile(bag):
        raise ValueError(f"parameter bag must name an MCAP file, got {bag!r}")
    stream = BagStream(bag)
    try:
        return stream, plan_domains(vehicles, domains, vehicles_in(stream.topics), default_domain)
    except ValueError as exc:
        raise ValueError(f"{bag}: {exc}") from None
