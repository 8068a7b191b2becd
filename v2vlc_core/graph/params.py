"""Typed parameters of every node the supervisor starts, and their ROS command-line form.

One frozen dataclass per node kind (:class:`LinkParams`, :class:`CavParams`, :class:`EgoParams`,
:class:`RecorderParams`, :class:`ReplayParams`). Each field is a ROS parameter of that node under
the same name, and its default is the node's default: the one place these defaults are written
(``cli.up.DEFAULTS`` reads them too). Parameters whose default depends on another one (the topic
names ``/cav_<vehicle_id>/...``) stay in the nodes.

:func:`ros_args` renders a parameter set as ``-p name:=value`` arguments, typed by the field's
annotation, so ROS parses each value back to the declared type: strings are always YAML
single-quoted (an unquoted ``1``, ``010``, ``on`` or ``1e3`` would come back as int / octal int /
bool / float),
floats always carry a decimal point or exponent (``10`` would come back as an int and a node that
declared a float refuses it), booleans are ``true`` / ``false``.
"""

from __future__ import annotations

import math
import typing
from collections.abc import Mapping
from dataclasses import MISSING, dataclass, field, fields

from ..msg_types import DETECTIONS, FEATURE_MAP

#: Field metadata of a mapping whose items are rendered as parameters of their own.
FLATTEN = "flatten"


def _quote(text: str) -> str:
    """YAML single-quoted scalar: ROS keeps it a string whatever it looks like."""
    return "'" + text.replace("'", "''") + "'"


def _float(value) -> str:
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"a ROS parameter must be a finite number, got {value!r}")
    text = repr(v)   # '.' or an exponent: ROS reads it back as a double
    mantissa, e, exponent = text.partition("e")
    # 1e-07 -> 1.0e-07: a double for every YAML reader, not only for rcl's strtod
    return f"{mantissa}.0e{exponent}" if e and "." not in mantissa else text


def _scalar(value, kind: type) -> str:
    if kind is bool:
        if not isinstance(value, bool):
            raise ValueError(f"expected a boolean, got {value!r}")
        return "true" if value else "false"
    if kind is int:
        if isinstance(value, bool) or int(value) != value:
            raise ValueError(f"expected an integer, got {value!r}")
        return str(int(value))
    if kind is float:
        if isinstance(value, bool):
            raise ValueError(f"expected a number, got {value!r}")
        return _float(value)
    if kind is str:
        return _quote(str(value))
    raise TypeError(f"no ROS form for parameters of type {kind!r}")


def render_value(value, kind) -> str | None:
    """The ``-p`` value text of ``value`` as a parameter of type ``kind`` (``str``, ``int``,
    ``float``, ``bool`` or ``tuple[<one of those>, ...]``). An empty string list is ``['']`` (ROS
    cannot type ``[]``; the nodes drop empty entries); an empty list of another type gives None:
    the parameter is left out and the node's default applies."""
    if typing.get_origin(kind) is tuple:
        item = typing.get_args(kind)[0]
        items = [_scalar(v, item) for v in value]
        if not items:
            return "['']" if item is str else None
        return "[" + ",".join(items) + "]"
    return _scalar(value, kind)


def _untyped(value) -> str:
    """A flattened mapping's value, typed by its Python type (the scenario schema typed it)."""
    if isinstance(value, bool):
        return _scalar(value, bool)
    for kind in (int, float, str):
        if isinstance(value, kind):
            return _scalar(value, kind)
    raise TypeError(f"no ROS form for {value!r}")


def ros_args(params) -> list[str]:
    """``["-p", "name:=value", ...]`` for every field of a node-parameter dataclass, in field
    order; a field marked :data:`FLATTEN` contributes one parameter per item of its mapping."""
    hints = typing.get_type_hints(type(params))
    out: list[str] = []
    for f in fields(params):
        value = getattr(params, f.name)
        if f.metadata.get(FLATTEN):
            pairs = [(k, _untyped(v)) for k, v in value.items()]
        else:
            pairs = [(f.name, render_value(value, hints[f.name]))]
        for name, text in pairs:
            if text is not None:
                out += ["-p", f"{name}:={text}"]
    return out


#: Placeholder of an empty list parameter per item type: ROS cannot type ``[]``, so a node
#: declares ``[""]`` / ``[-1]`` and drops the placeholder when reading it back.
EMPTY_ITEM = {str: "", int: -1}   # the list parameters are string or (non-negative) integer lists
_ZERO = {str: "", int: 0, float: 0.0, bool: False}


def _item_type(kind):
    return typing.get_args(kind)[0] if typing.get_origin(kind) is tuple else None


def declaration(cls) -> dict[str, object]:
    """``{name: default}`` as a node declares the parameters of ``cls`` (a dataclass of this
    module): lists for tuples (an empty one as ``[EMPTY_ITEM]``), ``""`` for a required string;
    flattened mappings (the link's channel) are declared by their own schema and left out."""
    hints = typing.get_type_hints(cls)
    out = {}
    for f in fields(cls):
        if f.metadata.get(FLATTEN):
            continue
        kind = hints[f.name]
        default = f.default if f.default is not MISSING else _ZERO[kind]
        item = _item_type(kind)
        out[f.name] = (list(default) or [EMPTY_ITEM[item]]) if item else default
    return out


def from_declared(cls, values: Mapping, **extra):
    """An instance of ``cls`` from the values a node read back for :func:`declaration`'s names:
    strings as ``str`` (ids may arrive as integers), list placeholders dropped; ``extra`` sets
    the fields :func:`declaration` leaves out."""
    hints = typing.get_type_hints(cls)
    kw = dict(extra)
    for name, raw in values.items():
        kind = hints[name]
        item = _item_type(kind)
        if item is None:
            kw[name] = "" if raw is None and kind is str else kind(raw)
        else:
            items = [] if raw is None else [raw] if isinstance(raw, (str, int, float)) else list(raw)
            kept = [item(v) for v in items if not _is_placeholder(v, item)]
            kw[name] = tuple(kept)
    return cls(**kw)


def _is_placeholder(value, item) -> bool:
    return str(value) == "" if item is str else int(value) < 0


@dataclass(frozen=True)
class LinkParams:
    """``v2vlc_ros.zenoh_link``: one vehicle's V2V bridge (ROS topics <-> Zenoh keys)."""

    MODULE: typing.ClassVar[str] = "v2vlc_ros.zenoh_link"
    vehicle_id: str
    key_prefix: str = "v2v"
    forward: tuple[str, ...] = ()      # "topic=pkg/msg/Type" published to Zenoh
    receive: tuple[str, ...] = ()      # "topic=pkg/msg/Type" taken from Zenoh
    listen: tuple[str, ...] = ()       # Zenoh endpoints
    connect: tuple[str, ...] = ()
    channel_types: tuple[str, ...] = (FEATURE_MAP,)
    diag_period: float = 1.0
    stats_out: str = ""
    queue_size: int = 16
    udp_listen: str = ""               # "ADDRESS:PORT": channel topics arrive as datagrams (radio path)
    udp_send: tuple[str, ...] = ()     # "ADDRESS:PORT"s the forwarded channel topics go to as datagrams
    udp_deadline_s: float = 0.25       # a datagram message goes out this long after its first fragment
    udp_gap_s: float = 0.03            # ... or once no fragment of it came for this long (the rest was lost)
    hops_out: str = ""                 # per-frame hop marks (runtime.hops), "": none
    #: the channel model on the receiving side, the link's parameter names (``channel`` = mode);
    #: empty: the link's own defaults (ideal). See :func:`channel_parameters`.
    channel: Mapping = field(default_factory=dict, metadata={FLATTEN: True})


def channel_parameters(channel: Mapping) -> dict:
    """A scenario's ``channel`` mapping (``mode`` + model keys) as the link's parameters, where
    the mode is the parameter ``channel``."""
    rest = {k: v for k, v in channel.items() if k != "mode"}
    return {"channel": channel["mode"], **rest}


@dataclass(frozen=True)
class CavParams:
    """``v2vlc_ros.cav_node``: a CAV's encoder (scan + poses -> shared feature)."""

    MODULE: typing.ClassVar[str] = "v2vlc_ros.cav_node"
    vehicle_id: str
    ego_id: str
    checkpoint: str
    # fp16: half the bytes of raw float32 (73.7 kB per CAV per frame at the runtime scale) with the
    # same AP (v2vlc bench codecs, docs/NETWORK.md); element-aligned, so a lost fragment erases
    # only its own elements and a signed feature's untouched chunks still verify
    codec: str = "fp16"
    max_pending: int = 16
    threads: int = 1
    status_out: str = ""
    hops_out: str = ""                 # per-frame hop marks (runtime.hops), "": none
    # a warm spare: load and warm up the model, then wait until this file exists before joining
    # the graph (the supervisor's stand-in for a CAV node that dies); "": join at once
    standby_trigger: str = ""
    private_key: str = ""              # signs the features (security.auth); "": unsigned


@dataclass(frozen=True)
class EgoParams:
    """``v2vlc_ros.ego_node``: the ego's gathering rule, fusion and outputs."""

    MODULE: typing.ClassVar[str] = "v2vlc_ros.ego_node"
    vehicle_id: str
    checkpoint: str
    cav_ids: tuple[str, ...] = ()
    deadline_s: float = 0.1
    strict: bool = False
    give_up_s: float = 10.0
    max_age_s: float = 2.0
    max_future_s: float = 0.5
    threads: int = 1
    fusion_workers: int = 2
    results_out: str = ""
    ego_only_control: bool = True
    status_out: str = ""
    keyring: str = ""                  # verifies the features (security.auth); "": unsigned


@dataclass(frozen=True)
class RecorderParams:
    """``v2vlc_ros.recorder``: the ego's outputs to an MCAP file."""

    MODULE: typing.ClassVar[str] = "v2vlc_ros.recorder"
    out: str
    topics: tuple[str, ...] = ()       # "topic=pkg/msg/Type"
    status_out: str = ""


@dataclass(frozen=True)
class FoxgloveParams:
    """``v2vlc_ros.live_view``: serves topics of one domain over the Foxglove WebSocket protocol."""

    MODULE: typing.ClassVar[str] = "v2vlc_ros.live_view"
    port: int = 8765                   # 0: any free port (the status file says which)
    host: str = "127.0.0.1"
    topics: tuple[str, ...] = ()       # "topic=pkg/msg/Type": served as they are
    tf_topics: tuple[str, ...] = ()    # "topic=pkg/msg/Type": only their poses, as /tf
    wait_subscribed: bool = False      # ready only once a client subscribed to every channel
    status_out: str = ""


@dataclass(frozen=True)
class ReplayParams:
    """``v2vlc_ros.bag_replay``: plays a scene bag into one ROS domain per vehicle."""

    MODULE: typing.ClassVar[str] = "v2vlc_ros.bag_replay"
    bag: str
    vehicles: tuple[str, ...] = ()     # empty: all in the bag
    domains: tuple[int, ...] = ()      # empty: every vehicle in ROS_DOMAIN_ID
    rate: float = 1.0                  # 1 = recorded 10 Hz; 0 = paced on pace_topic
    pace_topic: str = ""
    pace_type: str = DETECTIONS
    pace_domain: int = -1
    pace_timeout: float = 5.0
    barrier_topics: tuple[str, ...] = ("lidar/points",)
    expect_subscribers: int = 1
    barrier_counts: tuple[str, ...] = ()   # "topic=count", overrides expect_subscribers
    barrier_timeout: float = 30.0
    barrier_strict: bool = False
    frames: int = 0                    # 0 = all
    start_frame: int = 0
    loop: int = 1                      # play the frames this many times, re-stamped (soak runs)
    linger: float = 1.0
    sync_dir: str = ""                 # replays in step: each says ready here, all start together
    sync_count: int = 0                # how many replays share sync_dir
    timings_out: str = ""
