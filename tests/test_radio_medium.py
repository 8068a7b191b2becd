"""Vehicles as hosts: real network namespaces, veth pairs, tbf rate and nftables loss (needs root,
iproute2 and nftables, which `make setup` installs as root)."""

import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from runtime_util import NETNS_SKIP, netns_ready

from v2vlc_core.radio.medium import NetnsError, RadioLink, RadioMedium, namespaces, remove_stale

PEER = [sys.executable, str(Path(__file__).with_name("radio_peer.py"))]
REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(not netns_ready(), reason=NETNS_SKIP)


@pytest.fixture(autouse=True)
def _no_namespace_outlives_a_test():
    yield
    for ns in namespaces("v2vlc-t"):
        subprocess.run(["ip", "netns", "delete", ns], check=False)


def _transfer(m: RadioMedium, n: int, size: int, gap_s: float, idle_s: float = 1.0):
    """(received datagrams, bytes, span s) of n datagrams a -> b."""
    rx = subprocess.Popen(m.exec_prefix("b") + PEER + ["recv", m.address("b"), "5000", str(idle_s)],
                          stdout=subprocess.PIPE, text=True)
    assert rx.stdout.readline().strip() == "ready"
    tx = subprocess.run(m.exec_prefix("a") + PEER + ["send", m.address("b"), "5000", str(n), str(size), str(gap_s)],
                        capture_output=True, text=True, timeout=60)
    assert tx.stdout.strip() == f"sent {n}", tx.stderr
    out = rx.communicate(timeout=30)[0].split()
    return int(out[1]), int(out[2]), float(out[3])


def test_lossless_medium_delivers_everything_and_tears_down():
    with RadioMedium(["a", "b", "c"], run_id="t1") as m:
        assert namespaces("v2vlc-t1-") == ["v2vlc-t1-a", "v2vlc-t1-air", "v2vlc-t1-b", "v2vlc-t1-c"]
        assert m.address("c") == "10.77.0.3"
        assert _transfer(m, 300, 1200, 0.0005)[0] == 300
        # the host cannot reach the radio subnet: traffic stays in the namespaces
        host = subprocess.run(["ip", "route", "get", m.address("b")], capture_output=True, text=True)
        assert "radio0" not in host.stdout
    assert namespaces("v2vlc-t1-") == []


def test_bernoulli_loss_on_the_receiver():
    n, loss = 2000, 0.2
    with RadioMedium(["a", "b"], RadioLink(loss=loss), run_id="t2") as m:
        got = _transfer(m, n, 600, 0.0004)[0]
        dropped = m.counters("b")["loss_dropped"]
    sd = (n * loss * (1 - loss)) ** 0.5
    assert abs((n - got) - n * loss) < 5 * sd, got
    # every missing datagram was the loss rule's, none the sender's (the rule also met a few frames
    # of the kernel's own traffic, e.g. IGMP reports)
    assert 0 <= dropped - (n - got) <= 5


def test_rate_limit_shapes_the_sender():
    n, size = 600, 1200           # 5.8 Mbit of payload at 12 Mbit/s: ~0.5 s on air
    with RadioMedium(["a", "b"], RadioLink(rate_mbit=12.0, queue_ms=1000.0), run_id="t3") as m:
        got, nbytes, span = _transfer(m, n, size, 0.0)
        c = m.counters("a")
    assert got == n and c["rate_dropped"] == 0
    mbit = nbytes * 8 / span / 1e6
    assert 6.0 < mbit < 12.6, mbit


def test_bad_links_and_names_are_refused():
    with pytest.raises(NetnsError, match="loss"):
        RadioLink(loss=1.0)
    with pytest.raises(NetnsError, match="rate_mbit"):
        RadioLink(rate_mbit=0)
    with pytest.raises(NetnsError, match="vehicle names"):
        RadioMedium(["a", "b c"])
    with pytest.raises(NetnsError, match="distinct"):
        RadioMedium(["a", "a"])


def test_failure_half_way_removes_what_was_made_and_only_that():
    subprocess.run(["ip", "netns", "add", "v2vlc-t4-b"], check=True)   # someone else's: b cannot be made
    try:
        with pytest.raises(NetnsError, match="netns add v2vlc-t4-b"):
            RadioMedium(["a", "b"], run_id="t4").up()
        assert namespaces("v2vlc-t4-") == ["v2vlc-t4-b"]
    finally:
        subprocess.run(["ip", "netns", "delete", "v2vlc-t4-b"], check=False)


def test_sigterm_and_sigkill_leave_nothing_behind(tmp_path):
    script = textwrap.dedent("""
        import signal, sys, time
        from v2vlc_core.radio.medium import RadioMedium
        signal.signal(signal.SIGTERM, lambda *a: sys.exit(0))
        with RadioMedium(["a", "b"]):
            print("up", flush=True)
            time.sleep(60)
    """)
    for sig in (signal.SIGTERM, signal.SIGKILL):
        p = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, cwd=REPO)
        assert p.stdout.readline().strip() == "up"
        assert len(namespaces(f"v2vlc-{p.pid}-")) == 3
        p.send_signal(sig)
        p.wait(timeout=20)
        if sig == signal.SIGKILL:    # no clean-up runs: the next run removes the dead run's namespaces
            left = namespaces(f"v2vlc-{p.pid}-")
            assert len(left) == 3
            assert set(left) <= set(remove_stale())
        assert namespaces(f"v2vlc-{p.pid}-") == []


def test_split_channel_gives_the_kernel_rate_and_bernoulli_loss_only():
    from v2vlc_core.radio.medium import split_channel

    radio, link = split_channel({"mode": "packet", "per": 0.2, "bandwidth_mbps": 12.0, "mtu": 1200})
    assert radio == RadioLink(rate_mbit=12.0, loss=0.2) and link == {"mode": "packet", "mtu": 1200}
    radio, link = split_channel({"mode": "packet", "loss_model": "gilbert_elliott", "per": 0.2, "ge_p": 0.1})
    assert radio == RadioLink() and link["per"] == 0.2 and link["ge_p"] == 0.1   # bursts: the link's
    radio, link = split_channel({"mode": "lossy", "p": 0.5})
    assert radio == RadioLink() and link == {"mode": "lossy", "p": 0.5}
    with pytest.raises(NetnsError, match="loss"):
        split_channel({"mode": "packet", "per": 1.0})
