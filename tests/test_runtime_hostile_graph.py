"""Mutated real messages and floods against the live, signed graph (`v2vlc up`'s supervisor: ego,
CAV node, links, recorder, replay, each its own process): ``bench/bench_hostile.py`` at a small
size. An attacker process in the ego's ROS domain and on the ego link's Zenoh listener captures
the genuine features and sends mutated copies of every hostile class (spoofs, seq poisoning,
replays, NaN / 3e38 values, zlib bombs, oversized, malformed, stale / future, unknown and long
ids; malformed CDR, bad attachments and spoofs over Zenoh) at 10x the genuine rate on the same
topics and keys. Holds: no node crashes, every scan is answered within the deadline, the link
counts each of its rejections by reason, the ego rejects only by the expected reasons, at most
as many as were sent to it, its RSS grows < 10 % and its status stays small; every hostile message is
counted and the genuine CAV is fused in >= 95 % of the attacked frames."""

import importlib.util

import pytest
from runtime_util import ROOT, ros_env_or_skip

pytestmark = pytest.mark.ros
_spec = importlib.util.spec_from_file_location("bench_hostile", ROOT / "bench" / "bench_hostile.py")
bench_hostile = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench_hostile)


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """One attacked run of the live graph, and its report (``bench_hostile.analyse``)."""
    ros_env_or_skip(0)
    tmp = tmp_path_factory.mktemp("hostile")
    args = bench_hostile.parser().parse_args(
        ["--vehicles", "2", "--frames", "4", "--beams", "16", "--messages", str(20 * len(bench_hostile.CLASSES)),
         "--ratio", "10", "--rate", "0.5", "--warmup-s", "10", "--oversize-bytes", str(1 << 19), "--quiet",
         "--out", str(tmp)])
    r = bench_hostile.run(args)
    return r, "\n".join(bench_hostile.report_lines(r))


def test_no_crash_every_scan_answered_and_link_side_attacks_counted(report):
    r, lines = report
    assert r["hostile_sent"] == 20 * len(bench_hostile.CLASSES), lines
    assert all(n == 20 for n in r["hostile_sent_by_class"].values()), r["hostile_sent_by_class"]
    assert r["flood_ratio"] >= 10 and r["frames_during_attack"] >= 10, lines
    assert r["crashes"] == 0 and r["exit_status"] == 0, lines
    assert r["frames_out"] == r["frames_expected"] == r["scans_answered_within_ms"]["n"], lines
    sent, counted = r["hostile_expected_by_counter"], r["counted_by_counter"]
    for k in ("link/malformed", "link/bad_attachment", "link/sender_mismatch"):   # the link's own checks: exact
        assert counted.get(k) == sent[k] == 20, lines
    # at the ego: only the expected reasons, never more than sent (nothing genuine rejected)
    assert set(counted) <= set(sent) | {"link/queue_overflow"}, lines
    assert sum(v for k, v in counted.items() if k.startswith("ego/")) <= sum(
        v for k, v in sent.items() if k.startswith("ego/")), lines
    assert r["ego_accepted"] >= 0.9 * r["frames_expected"], lines
    assert r["ego_rss"]["growth_pct"] < 10.0, lines
    assert r["ego_status_file_bytes"] < 20_000, lines   # 40 ids and 64 KB ids leave no trace in the status


def test_every_hostile_message_counted_and_the_genuine_cav_fused_during_the_attack(report):
    r, lines = report
    # every hostile message the ego node received was counted by reason; under load its DDS queue
    # may drop some before its callback (counted as the shortfall of what reached it)
    assert r["not_counted"] <= r["dropped_before_the_ego_node"], lines
    assert r["genuine_fused_share_during_attack"] >= 0.95, lines
