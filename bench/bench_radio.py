"""Best-effort V2V transport across the emulated radio (`v2vlc bench radio`): plain UDP datagrams
against Zenoh samples over Zenoh's UDP transport, one feature fragment each, between two vehicle
namespaces (v2vlc_core.radio.medium) at a given rate and datagram loss.

    v2vlc bench radio [--rate-mbit 12] [--loss 0 0.1] [--messages 40] [--bytes 150000]
                      [--period-s 0.1] [--mtu 1200] [--json OUT]

Per transport and loss: the share of fragments delivered, the share of messages complete, the
latency of complete messages (first send -> last fragment, p50 / p99) and the goodput. Needs
root, iproute2 and nftables (make setup installs them as root).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from v2vlc_core.radio.medium import RadioLink, RadioMedium

PEER = [sys.executable, str(Path(__file__).with_name("radio_peer.py"))]


def run_case(kind: str, link: RadioLink, args) -> dict:
    """One transport over one link: the receiver's per-message record, summarised."""
    with RadioMedium(["a", "b"], link) as m:
        rx = subprocess.Popen(m.exec_prefix("b") + PEER + ["recv", kind, m.address("b"), "7447", "2.0"],
                              stdout=subprocess.PIPE, text=True)
        if rx.stdout.readline().strip() != "ready":
            raise RuntimeError(f"{kind} receiver did not start")
        t0 = time.monotonic()
        subprocess.run(m.exec_prefix("a") + PEER + ["send", kind, m.address("b"), "7447", str(args.messages),
                                                    str(args.bytes), str(args.period_s), str(args.mtu)],
                       check=True, capture_output=True, text=True, timeout=300)
        wall = time.monotonic() - t0
        per_msg = json.loads(rx.communicate(timeout=120)[0].strip().splitlines()[-1])
    n_frag = -(-args.bytes // (args.mtu - 8 - 26))
    got = np.array([per_msg.get(str(i), {"received": 0})["received"] for i in range(args.messages)])
    complete = got == n_frag
    lat = np.array([per_msg[str(i)]["latency_ms"] for i in range(args.messages) if complete[i]])
    return {"transport": kind, "rate_mbit": link.rate_mbit, "loss": link.loss,
            "fragments_per_message": int(n_frag),
            "fragments_delivered": float(got.sum() / (n_frag * args.messages)),
            "messages_complete": float(complete.mean()),
            "latency_ms_p50": float(np.percentile(lat, 50)) if len(lat) else None,
            "latency_ms_p99": float(np.percentile(lat, 99)) if len(lat) else None,
            "goodput_mbit": float(got.sum() * (args.mtu - 8 - 26) * 8 / wall / 1e6)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--rate-mbit", type=float, default=12.0, help="radio rate per sender")
    ap.add_argument("--loss", type=float, nargs="+", default=[0.0, 0.1], help="datagram loss rates")
    ap.add_argument("--messages", type=int, default=40, help="messages (features) per case")
    ap.add_argument("--bytes", type=int, default=150_000, help="message size (the raw runtime feature is 147 KB)")
    ap.add_argument("--period-s", type=float, default=0.1, help="one message per period (10 Hz)")
    ap.add_argument("--mtu", type=int, default=1200, help="bytes per datagram payload")
    ap.add_argument("--transports", nargs="+", default=["udp", "zenoh"], choices=["udp", "zenoh"])
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args(argv)
    rows = []
    for loss in args.loss:
        for kind in args.transports:
            r = run_case(kind, RadioLink(rate_mbit=args.rate_mbit, loss=loss, queue_ms=200.0), args)
            rows.append(r)
            p50 = "-" if r["latency_ms_p50"] is None else f"{r['latency_ms_p50']:.1f}"
            print(f"{kind:6s} loss {loss:4.2f}: fragments {r['fragments_delivered']:.3f}, messages complete "
                  f"{r['messages_complete']:.3f}, latency p50 {p50} ms, goodput {r['goodput_mbit']:.2f} Mbit/s",
                  flush=True)
    result = {"rate_mbit": args.rate_mbit, "messages": args.messages, "bytes": args.bytes,
              "period_s": args.period_s, "mtu": args.mtu, "cases": rows}
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
