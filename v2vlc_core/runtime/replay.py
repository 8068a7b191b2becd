"""The bag replay's plan without ROS: a scene MCAP's frames, vehicles and domains, pacing.

The ``bag_replay`` node publishes what :func:`load_frames` returns, one context per domain of
:func:`plan_domains`, waiting :func:`rate_wait` between frames; replays on separate hosts
start together through :func:`sync_start`.
"""

from __future__ import annotations

import os
import time
from collections import defaultdict
from pathlib import Path

from ..topics import vehicle_of

ORDER = {"pose": 0, "ground_truth": 1}   # inside a frame; anything else in between; lidar/points last


def _rank(item) -> tuple:
    kind = "/".join(item[0].strip("/").split("/")[1:])
    return (ORDER.get(kind, 5 if kind == "lidar/points" else 2), item[0])


def load_frames(path) -> tuple[list, dict]:
    """``([(log_time, [(topic, type_name, cdr bytes), ...]), ...], metadata)`` of an MCAP bag.

    Frames are the distinct ``log_time`` values (scene bags stamp every message of a scan with
    the scan stamp), in time order; inside a frame the pose comes first, then the ground truth,
    the point clouds last (a CAV node has the ego's pose before the points it must project).
    """
    from mcap.reader import make_reader

    frames: dict[int, list] = defaultdict(list)
    with open(path, "rb") as f:
        reader = make_reader(f)
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            frames[message.log_time].append((channel.topic, schema.name, bytes(message.data)))
    return [(t, sorted(frames[t], key=_rank)) for t in sorted(frames)], meta


def vehicles_in(frames) -> list[str]:
    """The vehicle ids that have topics in ``frames`` (sorted strings)."""
    return sorted({v for _, items in frames for t, _, _ in items if (v := vehicle_of(t))})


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


def select_frames(frames: list, start: int = 0, count: int = 0) -> list:
    """Frames from index ``start``, at most ``count`` of them (0: all)."""
    frames = frames[start:]
    return frames[:count] if count > 0 else frames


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


def topics_of(frames, domain_of: dict) -> dict[str, tuple[str, str]]:
    """``{topic: (type_name, vehicle)}`` of the topics in ``frames`` of the vehicles in ``domain_of``."""
    out = {}
    for _, items in frames:
        for topic, type_name, _ in items:
            v = vehicle_of(topic)
            if v in domain_of and topic not in out:
                out[topic] = (type_name, v)
    return out


def barrier_short(subscribers: dict, barrier_topics, barrier_counts: dict, expect: int) -> list[str]:
    """The start barrier's topics still short of subscribers: of ``{topic: matched count}``,
    those ending with one of ``barrier_topics`` or named in ``barrier_counts`` with fewer than
    ``barrier_counts.get(topic, expect)``."""
    return [t for t, n in subscribers.items()
            if (any(t.endswith(b) for b in barrier_topics) or t in barrier_counts)
            and n < barrier_counts.get(t, expect)]


def plan(bag, vehicles, domains, default_domain: int) -> tuple[list, dict[str, int]]:
    """The replay of ``bag``: (its frames (:func:`load_frames`), vehicle -> domain
    (:func:`plan_domains`)). ValueError when ``bag`` is not a file or the vehicles do not match."""
    if not bag or not os.path.isfile(bag):
        raise ValueError(f"parameter bag must name an MCAP file, got {bag!r}")
    frames, _ = load_frames(bag)
    try:
        return frames, plan_domains(vehicles, domains, vehicles_in(frames), default_domain)
    except ValueError as exc:
        raise ValueError(f"{bag}: {exc}") from None
