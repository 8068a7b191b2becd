"""Replays of vehicles on separate hosts start in step (runtime.replay.sync_start)."""

import threading

import pytest

from v2vlc_core.runtime.replay import SYNC_MARGIN_NS, sync_start


def test_every_replay_gets_the_same_start_after_the_last_is_ready(tmp_path):
    clocks = iter([1_000, 5_000, 3_000])
    out = {}

    def one(name):
        out[name] = sync_start(tmp_path, name, 3, timeout_s=10, clock_ns=lambda: next(clocks))

    threads = [threading.Thread(target=one, args=(f"r{i}",)) for i in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=15)
    assert set(out.values()) == {5_000 + SYNC_MARGIN_NS} and len(out) == 3


def test_a_missing_replay_times_out_clearly(tmp_path):
    with pytest.raises(TimeoutError, match="1 of 2 replays ready"):
        sync_start(tmp_path, "alone", 2, timeout_s=0.2)
