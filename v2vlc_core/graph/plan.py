"""The plan of one scenario run: which vehicles, which ROS domain and Zenoh port, which processes
with which parameters, and what "the graph is ready" means. Pure: no process, no file is touched.

Graph (vehicle ids from the bag; ego E, CAVs k):

  domain(E):  bag_replay -> /cav_E/lidar/points, /cav_E/pose -> ego_node -> /cav_E/detections,
              /cav_E/markers, /diagnostics;  v2v_link E: forwards /cav_E/pose (V2V metadata) to
              Zenoh, receives /cav_k/feature (channel model applied);  recorder (the ego's scan, pose,
              ground truth and outputs -> MCAP, with /tf);  live_view (``--foxglove``: the same
              topics over the Foxglove WebSocket protocol, /tf also from the CAVs' feature poses)
  domain(k):  bag_replay -> /cav_k/lidar/points, /cav_k/pose -> cav_node k -> /cav_k/feature;
              v2v_link k: forwards /cav_k/feature, receives /cav_E/pose
  Zenoh:      the ego link listens on tcp/127.0.0.1:<port>; every CAV link connects to it (star);
              keys ``v2v/<sender>/<topic>``.

With :class:`Hosts` the messages leave Zenoh: each CAV link sends its features as best-effort
UDP datagrams (one fragment each, ``link.udp``) to the ego's radio address, port <port> + 1, where
the ego link reassembles them with their missing ranges, and the ego link sends its pose the same
way to each CAV's radio address (same port); Zenoh's sessions stay for discovery.

With :class:`Hosts` (``v2vlc up --netns``) every vehicle's processes run in its own network
namespace (``v2vlc_core.radio.medium``): the ego link listens on the ego's radio address, and each
vehicle replays its own sensors (one bag_replay per vehicle, in step by a common wall-clock start:
pacing on the ego's output cannot cross hosts).
"""

from __future__ import annotations

import json
import os
import socket
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from .. import topics
from ..errors import V2VLCError
from ..msg_types import DETECTIONS, DIAGNOSTICS, FEATURE_MAP, MARKERS, POINTCLOUD2, VEHICLE_META
from ..security.auth import keyring_path, private_key_path
from ..topics import FEATURE, GROUND_TRUTH, POINTS, POSE, is_sensor_topic, vehicle_topic
from .params import (
    CavParams,
    EgoParams,
    FoxgloveParams,
    LinkParams,
    RecorderParams,
    ReplayParams,
    channel_parameters,
    ros_args,
)

#: The compute of one frame on a slow machine: added to the ego's give-up (strict) or deadline
#: for the replay's wait on a frame's output and for the run's time limit.
FRAME_SLACK_S = 30.0


class PlanError(V2VLCError):
    """The scenario does not fit its bag (unknown vehicles, wrong number of domains)."""


@dataclass(frozen=True)
class ProcessSpec:
    """One process of the graph: its name (log file, pids.json), ROS domain and node parameters."""

    name: str
    domain: int
    params: object   # one of the dataclasses of :mod:`v2vlc_core.graph.params`
    prefix: tuple[str, ...] = ()   # runs the process elsewhere, e.g. in a vehicle's network namespace

    @property
    def module(self) -> str:
        """The node's Python module (``python -m <module>``)."""
        return self.params.MODULE

    def command(self, python: str = sys.executable) -> list[str]:
        """``python -m <module> --ros-args -r __node:=<name> -p ...``."""
        return [*self.prefix, python, "-m", self.module, "--ros-args", "-r", f"__node:={self.name}",
                *ros_args(self.params)]


@dataclass(frozen=True)
class ReadyCheck:
    """A file a running process rewrites: a link's stats (ready with ``min_peers`` Zenoh peers)
    or a node's status (ready when it says ``ready``: every input has a publisher)."""

    name: str
    path: Path
    min_peers: int | None = None

    def satisfied(self) -> bool:
        """Whether the file says the process is ready (a missing or half-written file: not yet)."""
        s = read_json(self.path)
        if not s:
            return False
        if self.min_peers is not None:
            return s.get("peers", 0) >= self.min_peers
        return bool(s.get("ready"))


def read_json(path: Path):
    """The JSON in ``path``, or None when it is missing or not (yet) valid."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def choose_vehicles(sc: Mapping, in_bag: list[str], bag_ego: str) -> list[str]:
    """The vehicles to run, ego first: the scenario's ``vehicles`` (or all in the bag) plus its
    ``ego`` (or the bag's)."""
    ego = str(sc.get("ego") or bag_ego)
    vehicles = list(in_bag) if sc.get("vehicles", "auto") == "auto" else list(sc["vehicles"])
    missing = [v for v in vehicles + [ego] if v not in in_bag]
    if missing:
        raise PlanError(f"v2vlc up: vehicles {missing} are not in the bag (has {in_bag})")
    return [ego] + [v for v in vehicles if v != ego]


def choose_domains(sc: Mapping, vehicles: list[str], pid: int) -> dict[str, int]:
    """One ROS domain per vehicle: the scenario's list, or ``auto`` (spread by ``pid``)."""
    if sc.get("domains", "auto") == "auto":
        # FastDDS derives ports from the domain id: ids above 101 collide with ephemeral ports
        base = 5 + (pid * 7) % (35 - len(vehicles))
        return {v: base + i for i, v in enumerate(vehicles)}
    if len(sc["domains"]) != len(vehicles):
        raise PlanError(f"v2vlc up: {len(sc['domains'])} domains for {len(vehicles)} vehicles")
    return dict(zip(vehicles, sc["domains"]))


@dataclass(frozen=True)
class Hosts:
    """Vehicles as hosts: per vehicle the command prefix that runs a process on it (its network
    namespace) and its address on the radio."""

    prefix: Mapping[str, tuple[str, ...]]
    address: Mapping[str, str]

    @classmethod
    def of(cls, medium) -> Hosts:
        """The hosts of a ``radio.medium.RadioMedium``."""
        return cls({v: tuple(medium.exec_prefix(v)) for v in medium.vehicles},
                   {v: medium.address(v) for v in medium.vehicles})




@dataclass(frozen=True)
class GraphPlan:
    """Everything the supervisor starts for one resolved scenario ``sc`` (see the module doc)."""

    sc: Mapping
    out: Path
    vehicles: list[str]   # ego first
    domains: dict[str, int]
    port: int
    n_frames: int   # all passes
    hosts: Hosts | None = None   # None: every process on this host's loopback
    loop: int = 1   # the bag's frames are played this many times (soak runs)

    @property
    def pass_frames(self) -> int:
        """The frames of one pass through the bag."""
        return self.n_frames // self.loop

    @property
    def ego(self) -> str:
        return self.vehicles[0]

    @property
    def cavs(self) -> list[str]:
        return self.vehicles[1:]

    # ------------------------------------------------------------------ files
    def link_stats(self) -> dict[str, Path]:
        """vehicle -> its link's stats file."""
        return {v: self.out / f"link_{v}.json" for v in self.vehicles}

    def node_status(self) -> dict[str, Path]:
        """status name -> the node's status file (the summary's ``nodes`` keys)."""
        st = {f"cav_node_{v}": self.out / f"cav_{v}.status.json" for v in self.cavs}
        st = {**st, "ego_node": self.out / "ego.status.json", "recorder": self.out / "recorder.status.json"}
        if self.sc.get("foxglove") is not None:
            st["live_view"] = self.out / "live_view.status.json"
        return st

    @property
    def results(self) -> Path:
        """The ego's per-frame results (JSON lines)."""
        return self.out / "ego_results.jsonl"

    @property
    def replay_timings(self) -> Path:
        return self.out / "replay_timings.json"

    def hop_logs(self) -> dict[str, Path]:
        """process name -> its hop marks (``runtime.hops``): every link and CAV node."""
        names = [f"v2v_link_{v}" for v in self.vehicles] + [f"cav_node_{v}" for v in self.cavs]
        return {n: self.out / f"hops_{n}.jsonl" for n in names}

    def vehicle_replay_timings(self, vehicle: str) -> Path:
        """On hosts: a CAV's own replay's per-frame publish times (how far it is from the ego's)."""
        return self.out / f"replay_timings_{vehicle}.json"

    # ------------------------------------------------------------------ processes
    def _on(self, v: str) -> dict:
        """ProcessSpec keywords that put a process on vehicle ``v``'s host."""
        if self.hosts is None:
            return {}
        # DDS stays on each host's loopback (rosenv's LOCALHOST discovery range): only Zenoh uses the radio
        return {"prefix": tuple(self.hosts.prefix[v])}

    def _link(self, v: str) -> LinkParams:
        address = "127.0.0.1" if self.hosts is None else self.hosts.address[self.ego]
        endpoint = (f"tcp/{address}:{self.port}",)
        common = dict(vehicle_id=v, diag_period=0.25, stats_out=str(self.link_stats()[v]),
                      hops_out=str(self.hop_logs()[f"v2v_link_{v}"]))
        if self.hosts is not None:
            # on the radio every forwarded message travels as best-effort datagrams (link.udp): the
            # features to the ego, the ego's pose to each CAV (a one-fragment message is all envelope:
            # it goes out twice, channel.packet.fragment). Over Zenoh's TCP the pose was late by a retransmission
            # timeout (>= 200 ms) whenever a segment was lost, and the CAV's scan waited for it.
            # Zenoh's sessions stay for discovery (the supervisor waits for their peers).
            radio = lambda u: f"{self.hosts.address[u]}:{self.port + 1}"   # noqa: E731
            common.update(udp_listen=radio(v),
                          udp_send=tuple(radio(c) for c in self.cavs) if v == self.ego else (radio(self.ego),))
        if v == self.ego:
            return LinkParams(forward=(f"{vehicle_topic(v, POSE)}={VEHICLE_META}",),
                              receive=tuple(f"{vehicle_topic(c, FEATURE)}={FEATURE_MAP}" for c in self.cavs),
                              listen=endpoint, channel=channel_parameters(self.link_channel()), **common)
        return LinkParams(forward=(f"{vehicle_topic(v, FEATURE)}={FEATURE_MAP}",),
                          receive=(f"{vehicle_topic(self.ego, POSE)}={VEHICLE_META}",), connect=endpoint, **common)

    def nodes(self) -> list[ProcessSpec]:
        """The processes started together: every link, the CAV nodes, the ego node, the recorder."""
        sc, ego, status = self.sc, self.ego, self.node_status()
        threads = sc.get("threads", EgoParams.threads)
        keys = sc.get("keys")   # signed V2V features: a `v2vlc keys make` folder
        specs = [ProcessSpec(f"v2v_link_{v}", self.domains[v], self._link(v), **self._on(v)) for v in self.vehicles]
        specs += [ProcessSpec(f"cav_node_{v}", self.domains[v], CavParams(
            vehicle_id=v, ego_id=ego, checkpoint=sc["checkpoint"], codec=sc["codec"],
            status_out=str(status[f"cav_node_{v}"]), hops_out=str(self.hop_logs()[f"cav_node_{v}"]), threads=threads,
            private_key=str(private_key_path(keys, v)) if keys else ""), **self._on(v)) for v in self.cavs]
        specs.append(ProcessSpec(f"ego_node_{ego}", self.domains[ego], EgoParams(
            vehicle_id=ego, cav_ids=tuple(self.cavs), checkpoint=sc["checkpoint"],
            deadline_s=sc["deadline_s"], strict=bool(sc["strict"]), give_up_s=sc["give_up_s"],
            results_out=str(self.results), status_out=str(status["ego_node"]), threads=threads,
            keyring=str(keyring_path(keys)) if keys else ""),
            **self._on(ego)))
        specs.append(ProcessSpec("recorder", self.domains[ego], RecorderParams(
            out=sc["record"], status_out=str(status["recorder"]), topics=self.viewed_topics()), **self._on(ego)))
        if (view := sc.get("foxglove")) is not None:
            specs.append(ProcessSpec("live_view", self.domains[ego], FoxgloveParams(
                port=int(view.get("port", FoxgloveParams.port)), topics=self.viewed_topics(),
                tf_topics=tuple(f"{vehicle_topic(c, FEATURE)}={FEATURE_MAP}" for c in self.cavs),
                wait_subscribed=bool(view.get("wait_subscribed", False)),
                status_out=str(status["live_view"])), **self._on(ego)))
        return specs

    def viewed_topics(self) -> tuple[str, ...]:
        """What the recorder records and the live view serves (``topic=type``): the ego's scan, pose
        and ground truth, its detections and markers, the diagnostics - the cooperative scene of
        the ego's domain, in one time base (the replay's stamps)."""
        ego = self.ego
        return (f"{vehicle_topic(ego, POINTS)}={POINTCLOUD2}", f"{vehicle_topic(ego, POSE)}={VEHICLE_META}",
                f"{vehicle_topic(ego, GROUND_TRUTH)}={DETECTIONS}",
                f"{vehicle_topic(ego, topics.DETECTIONS)}={DETECTIONS}",
                f"{vehicle_topic(ego, topics.MARKERS)}={MARKERS}", f"{topics.DIAGNOSTICS}={DIAGNOSTICS}")

    def _ego_barrier(self) -> tuple[str, ...]:
        """The ego replay's subscriber counts: its pose for the ego node and the ego's link, its
        scan for the ego node, each sensor topic once more for the recorder (and the live view),
        and /tf for the recorder, so that they miss no frame."""
        counts = {vehicle_topic(self.ego, POSE): 2, vehicle_topic(self.ego, POINTS): 1, topics.TF: 1}
        viewers = 1 + (self.sc.get("foxglove") is not None)
        for topic in (spec.partition("=")[0] for spec in self.viewed_topics()):
            if is_sensor_topic(topic):
                counts[topic] = counts.get(topic, 0) + viewers
        return tuple(f"{t}={n}" for t, n in counts.items())

    def replay_rate(self) -> float:
        """The replay rate: the scenario's; on hosts a rate of 0 (paced on the ego's output, which
        cannot cross hosts) becomes the recorded rate."""
        rate = float(self.sc["rate"])
        return 1.0 if self.hosts is not None and rate == 0.0 else rate

    def replays(self) -> list[ProcessSpec]:
        """The bag replays, started once the graph is ready; the ego's first (the supervisor
        follows it). On one host: one bag_replay for every vehicle. With rate 0 it is paced on the
        ego's LAST output of a frame (its DiagnosticArray, stamped with the scan stamp), not on the
        detections: pacing on those sent the next scan while the ego was still publishing markers
        and diagnostics, and the scan waited for it (measured ~25 ms of the e2e latency). The
        links' own diagnostics carry wall-clock stamps and never match. On hosts: one replay per
        vehicle, in its namespace, all starting together after their barriers (``sync_dir``)."""
        sc, ego = self.sc, self.ego
        common = dict(bag=sc["bag"], rate=self.replay_rate(), frames=self.pass_frames, loop=self.loop,
                      barrier_topics=(POINTS, POSE),
                      barrier_strict=True, barrier_timeout=30.0, linger=0.5)
        ego_barrier = self._ego_barrier()
        if self.hosts is None:
            pace = {}
            if common["rate"] == 0.0:
                # the slowest legitimate wait for one frame: strict give-up (or deadline) plus compute
                wait = float(sc["give_up_s"]) if sc["strict"] else float(sc["deadline_s"])
                pace = dict(pace_topic="/diagnostics", pace_type=DIAGNOSTICS, pace_domain=self.domains[ego],
                            pace_timeout=wait + FRAME_SLACK_S)
            return [ProcessSpec("bag_replay", self.domains[ego], ReplayParams(
                vehicles=tuple(self.vehicles), domains=tuple(self.domains[v] for v in self.vehicles),
                barrier_counts=ego_barrier, timings_out=str(self.replay_timings), **common, **pace))]
        return [ProcessSpec(f"bag_replay_{v}", self.domains[v], ReplayParams(
            vehicles=(v,), domains=(self.domains[v],), sync_dir=str(self.out / "replay_sync"),
            sync_count=len(self.vehicles),
            barrier_counts=ego_barrier if v == ego else (),
            timings_out=str(self.replay_timings if v == ego else self.vehicle_replay_timings(v)), **common),
            **self._on(v))
            for v in self.vehicles]

    def link_channel(self) -> dict:
        """The channel the ego's link simulates: all of the scenario's on one host; on hosts what
        the kernel does not already do on the radio (:func:`v2vlc_core.radio.medium.split_channel`)."""
        if self.hosts is None:
            return dict(self.sc["channel"])
        from ..radio.medium import split_channel

        return split_channel(self.sc["channel"])[1]

    def ready_checks(self) -> list[ReadyCheck]:
        """Ready = every link has its Zenoh peer(s) (the ego's: every CAV) and every node says so."""
        links = [ReadyCheck(f"v2v_link_{v}", p, min_peers=len(self.cavs) if v == self.ego else 1)
                 for v, p in self.link_stats().items()]
        return links + [ReadyCheck(name, p) for name, p in self.node_status().items()]

    # ------------------------------------------------------------------ time limits
    def run_limit_s(self) -> float:
        """How long the replay phase may take at most: every frame may wait for the give-up."""
        return (float(self.sc["give_up_s"]) + FRAME_SLACK_S) * max(1, self.n_frames) + 60.0

    def describe(self) -> str:
        """The first progress line of a run."""
        where = "" if self.hosts is None else f", vehicles as hosts {dict(self.hosts.address)}"
        loop = f" ({self.loop} x {self.pass_frames})" if self.loop > 1 else ""
        return (f"scenario {self.sc['name']}: ego {self.ego}, CAVs {self.cavs}, domains {self.domains}, "
                f"channel {self.sc['channel']}, {self.n_frames} frame(s){loop}, zenoh port {self.port}{where}")


def make_plan(sc: Mapping, in_bag: list[str], bag_ego: str, n_timestamps: int, *,
              pid: int | None = None) -> GraphPlan:
    """The plan of resolved scenario ``sc`` on a bag with vehicles ``in_bag`` (ids as strings),
    ego ``bag_ego`` and ``n_timestamps`` frames. Raises :class:`PlanError` when they do not fit."""
    vehicles = choose_vehicles(sc, in_bag, bag_ego)
    domains = choose_domains(sc, vehicles, os.getpid() if pid is None else pid)
    port = sc.get("zenoh_port", "auto")
    n = min(n_timestamps, sc["frames"]) if sc.get("frames") else n_timestamps
    loop = int(sc.get("loop", 1))
    if loop < 1:
        raise PlanError(f"v2vlc up: --loop must be >= 1, got {loop}")
    return GraphPlan(sc=sc, out=Path(sc["out_dir"]), vehicles=vehicles, domains=domains,
                     port=free_port() if port == "auto" else int(port), n_frames=n * loop, loop=loop)
