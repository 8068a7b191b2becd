"""Vehicles as hosts: one Linux network namespace per vehicle, joined by an emulated V2V radio.

Layout (all created and removed here; nothing touches the host's own network):

    v2vlc-<run>-<vehicle>  (one per vehicle)        v2vlc-<run>-air  (the medium)
      lo, radio0 10.77.0.k/24  <--- veth pair --->   v<k>  -- bridge air0 -- v<j> ...

- **Rate**: a token-bucket filter (``tc qdisc ... tbf``) on each vehicle's ``radio0`` egress: one
  vehicle's radio sends at most ``rate_mbit``; datagrams that would wait longer than ``queue_ms``
  are dropped by the kernel, as a radio's full transmit queue does.
- **Loss**: an nftables rule on each vehicle's ``radio0`` ingress (netdev family) drops an IP frame
  with probability ``loss`` (``numgen random``): independent (Bernoulli) loss per frame on the air
  and per receiver, as on a broadcast medium; a datagram larger than the MTU is lost when any of
  its IP fragments is. The drop must sit on the receiver: on the sender's output hook the kernel
  would return EPERM to the sender instead of losing the frame silently.
- **Delay / bursts** need ``sch_netem``, which some kernels (this project's build machines) lack:
  :func:`netem_available` says whether it is there; :class:`RadioLink` refuses ``delay_ms`` without it
  instead of ignoring it.

Namespaces are named after the owning process id, so :func:`remove_stale` can delete those a
killed run (SIGKILL skips every clean-up) left behind.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass

from ..errors import V2VLCError

PREFIX = "v2vlc-"
SUBNET = "10.77.0"           # /24; vehicle k (0-based) gets .k+1
RADIO_IF = "radio0"
MEDIUM_BRIDGE = "air0"
TOOLS = {"ip": "iproute2", "tc": "iproute2", "nft": "nftables"}
_NAME = re.compile(r"^v2vlc-(\d+)-")


class NetnsError(V2VLCError):
    """The namespaces could not be created, configured or removed (the message names the command)."""


@dataclass(frozen=True)
class RadioLink:
    """What the kernel does on the radio: ``rate_mbit`` (None: unlimited) per sender, Bernoulli
    datagram ``loss`` in [0, 1) per receiver, a transmit queue of ``queue_ms``, and a one-way
    ``delay_ms`` (needs sch_netem)."""

    rate_mbit: float | None = None
    loss: float = 0.0
    queue_ms: float = 200.0
    delay_ms: float = 0.0

    def __post_init__(self):
        if self.rate_mbit is not None and not self.rate_mbit > 0:
            raise NetnsError(f"radio: rate_mbit must be > 0 (or unset), got {self.rate_mbit}")
        if not 0.0 <= self.loss < 1.0:
            raise NetnsError(f"radio: loss must be in [0, 1), got {self.loss}")
        if not self.queue_ms > 0:
            raise NetnsError(f"radio: queue_ms must be > 0, got {self.queue_ms}")
        if self.delay_ms < 0:
            raise NetnsError(f"radio: delay_ms must be >= 0, got {self.delay_ms}")


def split_channel(channel: dict) -> tuple[RadioLink, dict]:
    """A scenario's channel section (``channel.spec`` keys) split between the kernel and the link
    when vehicles are hosts: the radio takes the rate (``bandwidth_mbps``) and the packet mode's
    Bernoulli datagram loss (``per``), which the link then no longer simulates, so nothing is
    applied twice; the feature-level channels (lossy, ch_lossy), delays and the packet mode's
    fragmenting and partial delivery stay with the link. Gilbert-Elliott bursts would need netem
    on the radio: they stay simulated by the link."""
    link = dict(channel)
    rate = float(link.pop("bandwidth_mbps", 0.0) or 0.0)
    loss = 0.0
    if link.get("mode") == "packet" and link.get("loss_model", "bernoulli") == "bernoulli":
        loss = float(link.pop("per", 0.0) or 0.0)
    return RadioLink(rate_mbit=rate or None, loss=loss), link


def check_tools() -> None:
    """Raise :class:`NetnsError` saying what is missing: root (CAP_NET_ADMIN) and the tools."""
    missing = sorted({pkg for tool, pkg in TOOLS.items() if shutil.which(tool) is None})
    if missing:
        raise NetnsError(f"vehicles as hosts need {', '.join(missing)} (Debian: apt-get install "
                         f"{' '.join(missing)}; `make setup` installs them when run as root)")
    if os.geteuid() != 0:
        raise NetnsError("vehicles as hosts need root (CAP_NET_ADMIN) to create network namespaces")


def _run(cmd: Sequence[str], check: bool = True) -> subprocess.CompletedProcess:
    res = subprocess.run(list(cmd), capture_output=True, text=True)
    if check and res.returncode != 0:
        raise NetnsError(f"`{' '.join(cmd)}` failed ({res.returncode}): {res.stderr.strip()}")
    return res


def namespaces(prefix: str = PREFIX) -> list[str]:
    """The network namespaces whose name starts with ``prefix``."""
    out = _run(["ip", "netns", "list"]).stdout
    return sorted(n for n in (line.split()[0] for line in out.splitlines() if line.strip()) if n.startswith(prefix))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale() -> list[str]:
    """Delete the namespaces of v2vlc runs whose owning process is gone; returns their names."""
    gone = []
    for ns in namespaces():
        m = _NAME.match(ns)
        if m and not _alive(int(m.group(1))):
            _run(["ip", "netns", "delete", ns], check=False)
            gone.append(ns)
    return gone


def netem_available() -> bool:
    """Whether this kernel has sch_netem (delay, bursts), tried on a throw-away namespace."""
    ns = f"{PREFIX}{os.getpid()}-netem-probe"
    _run(["ip", "netns", "add", ns])
    try:
        return _run(["ip", "netns", "exec", ns, "tc", "qdisc", "add", "dev", "lo", "root", "netem",
                     "delay", "1ms"], check=False).returncode == 0
    finally:
        _run(["ip", "netns", "delete", ns], check=False)


class RadioMedium:
    """The namespaces of one run (see the module doc). Use as a context manager: ``up()`` on enter,
    ``down()`` on exit, also on an exception; ``down()`` is idempotent."""

    def __init__(self, vehicles: Sequence[str], link: RadioLink = RadioLink(), run_id: str | None = None):
        if not vehicles or len(set(vehicles)) != len(vehicles) or len(vehicles) > 250:
            raise NetnsError(f"radio: need 1..250 distinct vehicle names, got {list(vehicles)}")
        bad = [v for v in vehicles if not re.fullmatch(r"[A-Za-z0-9_]{1,32}", str(v))]
        if bad:
            raise NetnsError(f"radio: vehicle names must be [A-Za-z0-9_]{{1,32}}, got {bad}")
        self.vehicles = [str(v) for v in vehicles]
        self.link = link
        self.run = f"{PREFIX}{run_id or os.getpid()}"
        self.medium = f"{self.run}-air"
        self._created: list[str] = []

    def namespace(self, vehicle: str) -> str:
        """The namespace of ``vehicle``."""
        return f"{self.run}-{vehicle}"

    def address(self, vehicle: str) -> str:
        """``vehicle``'s address on the radio subnet."""
        return f"{SUBNET}.{self.vehicles.index(str(vehicle)) + 1}"

    def exec_prefix(self, vehicle: str) -> list[str]:
        """The command prefix that runs a process inside ``vehicle``'s namespace."""
        return ["ip", "netns", "exec", self.namespace(vehicle)]

    def partition(self, vehicle: str, cut: bool = True) -> None:
        """Cut ``vehicle`` off the medium - its bridge port down: nothing in or out over the radio,
        as a vehicle out of range or behind a building - or, with ``cut=False``, join it again."""
        port = f"v{self.vehicles.index(str(vehicle))}"
        self._ns(self.medium, "ip", "link", "set", port, "down" if cut else "up")

    def up(self) -> RadioMedium:
        """Create the medium, the vehicles and their links; on any failure remove what was made."""
        check_tools()
        if self.link.delay_ms > 0 and not netem_available():
            raise NetnsError("radio: delay_ms needs sch_netem, which this kernel lacks; use the link's "
                             "simulated delay (channel.delay_ms) instead")
        try:
            self._add_ns(self.medium)
            self._ns(self.medium, "ip", "link", "add", MEDIUM_BRIDGE, "type", "bridge")
            self._ns(self.medium, "ip", "link", "set", MEDIUM_BRIDGE, "up")
            for k, v in enumerate(self.vehicles):
                self._add_vehicle(k, v)
        except BaseException:
            self.down()
            raise
        return self

    def _add_ns(self, ns: str) -> None:
        _run(["ip", "netns", "add", ns])
        self._created.append(ns)
        self._ns(ns, "ip", "link", "set", "lo", "up")

    def _ns(self, ns: str, *cmd: str) -> subprocess.CompletedProcess:
        return _run(["ip", "netns", "exec", ns, *cmd])

    def _add_vehicle(self, k: int, vehicle: str) -> None:
        ns, port = self.namespace(vehicle), f"v{k}"
        self._add_ns(ns)
        _run(["ip", "link", "add", RADIO_IF, "netns", ns, "type", "veth", "peer", "name", port,
              "netns", self.medium])
        self._ns(self.medium, "ip", "link", "set", port, "master", MEDIUM_BRIDGE, "up")
        self._ns(ns, "ip", "addr", "add", f"{self.address(vehicle)}/24", "dev", RADIO_IF)
        self._ns(ns, "ip", "link", "set", RADIO_IF, "up")
        # multicast (discovery, one-to-many features) leaves through the radio too
        self._ns(ns, "ip", "route", "add", "224.0.0.0/4", "dev", RADIO_IF)
        if self.link.delay_ms > 0:
            self._ns(ns, "tc", "qdisc", "add", "dev", RADIO_IF, "root", "handle", "1:", "netem",
                     "delay", f"{self.link.delay_ms}ms")
        if self.link.rate_mbit is not None:
            parent = ["parent", "1:1"] if self.link.delay_ms > 0 else ["root"]
            burst = max(3200, int(self.link.rate_mbit * 1e6 / 8 / 250))   # >= 2 MTU, 4 ms of air time
            self._ns(ns, "tc", "qdisc", "add", "dev", RADIO_IF, *parent, "tbf",
                     "rate", f"{self.link.rate_mbit}mbit", "burst", str(burst),
                     "latency", f"{self.link.queue_ms}ms")
        if self.link.loss > 0:
            # netdev ingress: one decision per frame on the air, before IP reassembly (an input-hook
            # rule would see reassembled datagrams and lose a 64 KB datagram as one frame)
            self._ns(ns, "nft", "add", "table", "netdev", "v2vlc_radio")
            self._ns(ns, "nft", "add", "chain", "netdev", "v2vlc_radio", "ingress",
                     f"{{ type filter hook ingress device {RADIO_IF} priority 0; policy accept; }}")
            self._ns(ns, "nft", "add", "rule", "netdev", "v2vlc_radio", "ingress", "meta", "protocol", "ip",
                     "numgen", "random", "mod", "1000000", "<", str(round(self.link.loss * 1e6)),
                     "counter", "drop")

    def counters(self, vehicle: str) -> dict:
        """Kernel counters of ``vehicle``'s radio: datagrams the loss rule dropped on receive, and
        packets the rate limit sent / dropped."""
        ns = self.namespace(vehicle)
        out = {"loss_dropped": 0, "rate_sent": 0, "rate_dropped": 0}
        if self.link.loss > 0:
            rules = _run(["ip", "netns", "exec", ns, "nft", "list", "table", "netdev", "v2vlc_radio"]).stdout
            m = re.search(r"counter packets (\d+)", rules)
            out["loss_dropped"] = int(m.group(1)) if m else 0
        qd = _run(["ip", "netns", "exec", ns, "tc", "-s", "qdisc", "show", "dev", RADIO_IF]).stdout
        m = re.search(r"qdisc tbf .*?Sent \d+ bytes (\d+) pkt \(dropped (\d+)", qd, re.S)
        if m:
            out["rate_sent"], out["rate_dropped"] = int(m.group(1)), int(m.group(2))
        return out

    def down(self) -> list[str]:
        """Delete every namespace of this run (veth pairs and rules go with them)."""
        removed = []
        for ns in reversed(self._created):
            if _run(["ip", "netns", "delete", ns], check=False).returncode == 0:
                removed.append(ns)
        self._created = []
        return removed

    def __enter__(self) -> RadioMedium:
        return self.up()

    def __exit__(self, *exc) -> None:
        self.down()
