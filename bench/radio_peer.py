"""One end of `bench/bench_radio.py`, run inside a vehicle namespace.

    radio_peer.py recv udp|zenoh LISTEN_ADDR PORT IDLE_S
    radio_peer.py send udp|zenoh DEST_ADDR PORT MESSAGES MESSAGE_BYTES PERIOD_S MTU

The sender cuts each message into `v2vlc_core.channel.packet` fragments (MTU bytes with header)
and sends each fragment as its own best-effort datagram: a plain UDP datagram, or one Zenoh
sample over Zenoh's UDP transport (best effort, congestion control DROP). The receiver parses
the fragments and prints one JSON line: per message, the fragments received and the time from
the message's first send to its last fragment's arrival (both ends read the same host's
monotonic clock, so no clock sync is needed).
"""

from __future__ import annotations

import json
import socket
import struct
import sys
import time

from v2vlc_core.channel.packet import fragment, parse_fragment

STAMP = struct.Struct("<d")   # send time of the message, prepended to each fragment datagram


def _zenoh_session(listen: str | None, connect: str | None):
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    # batches no larger than one frame on the air: a bigger batch is IP-fragmented and lost whole
    conf.insert_json5("transport/link/tx/batch_size", "1400")
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps([listen]))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps([connect]))
    return zenoh.open(conf)


def recv(kind: str, addr: str, port: int, idle_s: float) -> None:
    frags: dict[int, set] = {}
    first_sent: dict[int, float] = {}
    last_arrival: dict[int, float] = {}
    counts: dict[int, int] = {}

    def on_datagram(data: bytes) -> None:
        t = time.monotonic()
        (t_sent,), buf = STAMP.unpack_from(data), data[STAMP.size:]
        f = parse_fragment(buf)
        frags.setdefault(f.message_id, set()).add(f.index)
        counts[f.message_id] = f.count
        first_sent.setdefault(f.message_id, t_sent)
        last_arrival[f.message_id] = t

    if kind == "udp":
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 16 << 20)
        s.bind((addr, port))
        print("ready", flush=True)
        s.settimeout(15.0)
        while True:
            try:
                on_datagram(s.recv(65535))
            except TimeoutError:
                break
            s.settimeout(idle_s)
    else:
        session = _zenoh_session(f"udp/{addr}:{port}", None)
        sub = session.declare_subscriber("bench/radio/**", lambda sample: on_datagram(bytes(sample.payload)))
        print("ready", flush=True)
        t_last, n_last = time.monotonic(), 0
        t_start = t_last
        while True:   # idle detection: no new fragment for idle_s after the first
            time.sleep(0.05)
            n = sum(len(v) for v in frags.values())
            if n != n_last:
                t_last, n_last = time.monotonic(), n
            elif (n and time.monotonic() - t_last > idle_s) or time.monotonic() - t_start > 30:
                break
        sub.undeclare()
        session.close()
    out = {str(m): {"received": len(frags[m]), "count": counts[m],
                    "latency_ms": (last_arrival[m] - first_sent[m]) * 1e3} for m in frags}
    print(json.dumps(out), flush=True)


def send(kind: str, addr: str, port: int, n_messages: int, size: int, period_s: float, mtu: int) -> None:
    message = bytes(range(256)) * (size // 256) + b"\x00" * (size % 256)
    if kind == "udp":
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 16 << 20)

        def put(data: bytes) -> None:
            s.sendto(data, (addr, port))
    else:
        import zenoh

        session = _zenoh_session(None, f"udp/{addr}:{port}")
        time.sleep(1.0)   # let the session connect
        pub = session.declare_publisher("bench/radio/feature", congestion_control=zenoh.CongestionControl.DROP,
                                        reliability=zenoh.Reliability.BEST_EFFORT)
        put = pub.put
    t0 = time.monotonic()
    for m in range(n_messages):
        t_sent = time.monotonic()
        for f in fragment(message, m, mtu - STAMP.size):
            put(STAMP.pack(t_sent) + f)
        time.sleep(max(0.0, t0 + (m + 1) * period_s - time.monotonic()))
    if kind != "udp":
        time.sleep(0.5)
        session.close()
    print(f"sent {n_messages}", flush=True)


if __name__ == "__main__":
    if sys.argv[1] == "recv":
        recv(sys.argv[2], sys.argv[3], int(sys.argv[4]), float(sys.argv[5]))
    else:
        send(sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5]), int(sys.argv[6]), float(sys.argv[7]),
             int(sys.argv[8]))
