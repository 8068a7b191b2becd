"""A process on one side of the emulated radio (run inside a vehicle namespace by the tests).

    radio_peer.py recv ADDR PORT SECONDS      -> prints "received N BYTES SPAN_S" (stops SECONDS after the last datagram)
    radio_peer.py send ADDR PORT N SIZE GAP_S -> sends N datagrams of SIZE bytes, GAP_S apart
"""

import socket
import sys
import time


def recv(addr: str, port: int, idle_s: float) -> None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    s.bind((addr, port))
    print("ready", flush=True)
    n = size = 0
    first = last = None
    s.settimeout(10.0)          # the sender starts within this
    while True:
        try:
            data = s.recv(65535)
        except TimeoutError:
            break
        last = time.monotonic()
        first = first or last
        n, size = n + 1, size + len(data)
        s.settimeout(idle_s)
    print(f"received {n} {size} {0.0 if first is None else last - first:.6f}", flush=True)


def send(addr: str, port: int, n: int, size: int, gap_s: float) -> None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    payload = b"\x00" * size
    t0 = time.monotonic()
    for i in range(n):
        s.sendto(payload, (addr, port))
        if gap_s:
            time.sleep(max(0.0, t0 + (i + 1) * gap_s - time.monotonic()))
    print(f"sent {n}", flush=True)


if __name__ == "__main__":
    if sys.argv[1] == "recv":
        recv(sys.argv[2], int(sys.argv[3]), float(sys.argv[4]))
    else:
        send(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5]), float(sys.argv[6]))
