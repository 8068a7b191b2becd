"""Node status files and list parameters: the small ROS-free rules every node shares."""

from __future__ import annotations

import json
import os
import time

import numpy as np


def str_list(value) -> list[str]:
    """A list parameter (strings or numbers, or one of them) -> its non-empty strings."""
    if value is None:
        return []
    if isinstance(value, (str, int)):
        value = [value]
    return [str(v) for v in value if str(v)]


class StatusFile:
    """A JSON status file rewritten atomically (the supervisor polls it for readiness);
    an empty path writes nothing."""

    def __init__(self, path: str):
        self.path = path
        self.last = 0.0

    def write(self, data: dict, every_s: float = 0.0) -> None:
        """Replace the file's content with ``data`` (at most once per ``every_s`` when given)."""
        if not self.path:
            return
        now = time.monotonic()
        if every_s and now - self.last < every_s:
            return
        self.last = now
        tmp = self.path + ".tmp"
        with open(tmp, "w") as f:
            json.dump(data, f)
        os.replace(tmp, self.path)

    def final(self, tag: str, stats: dict) -> None:
        """A node's last word: its stats to the status file and as ``<tag> <json>`` on stdout
        (the line the supervisor and the tests read)."""
        self.write(stats)
        print(f"{tag} " + json.dumps(stats, sort_keys=True), flush=True)


def wait_for_file(path: str, poll_s: float = 0.01) -> float:
    """Block until ``path`` exists (a warm spare's trigger); returns the seconds waited. Ctrl-C
    (KeyboardInterrupt) ends the wait like any other."""
    t0 = time.monotonic()
    while not os.path.exists(path):
        time.sleep(poll_s)
    return time.monotonic() - t0


def percentiles(values, qs=(50, 99)) -> dict:
    """{"p50": ..., "p99": ..., "mean": ..., "n": ...} of a list of numbers (empty -> n only)."""
    v = [float(x) for x in values]
    if not v:
        return {"n": 0}
    out = {f"p{q}": float(np.percentile(v, q)) for q in qs}
    out.update(mean=float(np.mean(v)), n=len(v))
    return out
