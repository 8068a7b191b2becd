"""`v2vlc up SCENARIO.yaml`: start a whole V2V scenario graph (ROS-free front).

This module validates the scenario file (a fixed schema: unknown keys, wrong types, missing
files are errors that name the key, before anything starts), resolves it into a plain dict and
hands it to the supervisor ``python -m v2vlc_core.graph.supervisor`` under the ROS environment.

Scenario file keys (see scenarios/demo_3cav.yaml):

``name``        label (default: the file name)
``bag``         scene MCAP (``v2vlc scenes to-bag``) - or ``scene``: an OPV2V scenario folder,
                converted to a bag in the output folder (then AP uses the scene's own ground truth)
``ego``         ego id (default: the bag's ego); ``vehicles``: ids to run (default: all in the bag)
``checkpoint``  model checkpoint (carries its config); ``codec``: raw | fp16 | int8 | zlib+...
``channel``     ``{mode: ideal|lossy|ch_lossy|packet, p, value_range, loss_model, per, ge_p, ge_r,
                ge_k, ge_h, mtu, partial, delay_ms, bandwidth_mbps, max_backlog_s, seed}``
                (p < 0: p ~ U[0,1] per message, the paper's test)
``deadline_s``, ``strict``, ``give_up_s``  the ego's gathering rule
``rate``        replay rate (1.0 = recorded 10 Hz; 0 = as fast as the ego produces results)
``frames``      play at most this many frames (0 = all)
``domains``     one ROS domain per vehicle (list) or ``auto``; ``zenoh_port``: base port or ``auto``
``startup_timeout_s``  how long the graph may take to connect
``keys``        a ``v2vlc keys make`` folder: every CAV signs its features, the ego verifies them
                (unsigned or badly signed ones are rejected); without it nothing is authenticated
``netns``       true: vehicles as hosts - each vehicle's processes in its own network namespace,
                joined by an emulated radio whose rate (channel.bandwidth_mbps) and Bernoulli
                datagram loss (channel.per of the packet mode) the kernel applies (root, iproute2,
                nftables; docs/NETWORK.md); ``--netns`` sets it

``offline_control``  true (needs ``scene``): the run's frames also offline, same checkpoint, channel
                and codec, with the paired AP difference graph - offline in the summary
``spares``      true: a warm spare of every CAV node (model loaded and warmed up, waiting) takes
                its place when it dies, instead of a cold start (4-6 s here); ``--spares`` sets it

Relative paths resolve against the current directory, then against the scenario file's folder.
"""

from __future__ import annotations

import json
from pathlib import Path

from ..channel import spec
from ..errors import ConfigError
from ..graph.params import CavParams, EgoParams, FoxgloveParams, ReplayParams

CHANNEL_KEYS = spec.KEYS  # the channel schema: v2vlc_core.channel.spec
KEYS = {"name": str, "bag": str, "scene": str, "ego": (str, int), "vehicles": (list, str),
        "checkpoint": str, "codec": str, "channel": dict, "deadline_s": float, "strict": bool,
        "give_up_s": float, "rate": float, "frames": int, "domains": (list, str), "zenoh_port": (int, str),
        "startup_timeout_s": float, "threads": int, "netns": bool, "keys": str, "spares": bool,
        "offline_control": bool}
# the node parameters' defaults are the nodes' (graph.params); a scenario paces its replay on the
# ego's output by default (rate 0), where bag_replay alone plays at the recorded rate
DEFAULTS = {"codec": CavParams.codec, "deadline_s": EgoParams.deadline_s, "strict": EgoParams.strict,
            "give_up_s": EgoParams.give_up_s, "rate": 0.0, "frames": ReplayParams.frames,
            "domains": "auto", "zenoh_port": "auto", "startup_timeout_s": 90.0, "vehicles": "auto",
            "threads": EgoParams.threads, "netns": False, "spares": False, "offline_control": False}


def _typed(value, want, where: str):
    types = want if isinstance(want, tuple) else (want,)
    if float in types and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if bool not in types and isinstance(value, bool):
        raise ConfigError(f"{where}: expected {'/'.join(t.__name__ for t in types)}, got a boolean")
    if not isinstance(value, types):
        raise ConfigError(f"{where}: expected {'/'.join(t.__name__ for t in types)}, got {type(value).__name__} "
                          f"{value!r}")
    return value


def _path(value: str, base: Path, where: str, must_exist: bool = True, is_dir: bool = False) -> str:
    p = Path(value).expanduser()
    cands = [p] if p.is_absolute() else [Path.cwd() / p, base / p]
    for c in cands:
        if (c.is_dir() if is_dir else c.is_file()):
            return str(c.resolve())
    if must_exist:
        raise ConfigError(f"{where}: {'folder' if is_dir else 'file'} {value!r} not found "
                          f"(looked in {', '.join(str(c) for c in cands)})")
    return str(cands[0])


def _channel(given: dict | None, override: str | None, path) -> dict:
    """The scenario's channel dict (a ``--channel`` override merged in), typed and checked by the
    link's own schema, so a bad channel fails before anything starts."""
    ch = dict(given or {"mode": spec.IDEAL})
    if override:
        over = spec.parse_override(override)
        ch = over if over["mode"] != ch.get("mode") else {**ch, **over}
    for k, v in ch.items():
        if k not in CHANNEL_KEYS:
            raise ConfigError(f"{path}: channel.{k}: unknown key; allowed: {', '.join(sorted(CHANNEL_KEYS))}")
        ch[k] = _typed(v, CHANNEL_KEYS[k], f"{path}: channel.{k}")
    ch.setdefault("mode", spec.IDEAL)
    spec.ChannelSpec.from_values(ch, where=f"{path}: channel")
    return ch


def load_scenario(path, channel: str | None = None, frames: int | None = None, netns: bool = False,
                  spares: bool = False) -> dict:
    """Validate a scenario file (plus command-line overrides) -> the resolved scenario dict.

    Raises :class:`ConfigError` naming the file and the key."""
    import yaml

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: scenario file not found")
    try:
        raw = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc})") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: the scenario must be a mapping of keys, got {type(raw).__name__}")
    unknown = sorted(set(raw) - set(KEYS))
    if unknown:
        raise ConfigError(f"{path}: unknown key(s) {unknown}; allowed: {', '.join(sorted(KEYS))}")
    sc = dict(DEFAULTS)
    for k, v in raw.items():
        sc[k] = _typed(v, KEYS[k], f"{path}: {k}")
    base = path.resolve().parent
    sc["name"] = sc.get("name") or path.stem
    sc["scenario_file"] = str(path.resolve())
    if ("bag" in sc) == ("scene" in sc):
        raise ConfigError(f"{path}: give exactly one of 'bag' (scene MCAP) or 'scene' (OPV2V scenario folder)")
    if "bag" in sc:
        sc["bag"] = _path(sc["bag"], base, f"{path}: bag")
    else:
        sc["scene"] = _path(sc["scene"], base, f"{path}: scene", is_dir=True)
    if "checkpoint" not in sc:
        raise ConfigError(f"{path}: 'checkpoint' is required")
    sc["checkpoint"] = _path(sc["checkpoint"], base, f"{path}: checkpoint")
    if "keys" in sc:   # signed V2V: the keyring must be there before anything starts
        sc["keys"] = _path(sc["keys"], base, f"{path}: keys", is_dir=True)
        _path(str(Path(sc["keys"]) / "keyring.json"), base, f"{path}: keys")
    sc["channel"] = _channel(sc.get("channel"), channel, path)
    if frames is not None:
        sc["frames"] = int(frames)
    sc["netns"] = bool(sc["netns"] or netns)
    sc["spares"] = bool(sc["spares"] or spares)
    if sc["strict"] and sc["channel"].get("mode") == spec.PACKET:
        import sys

        # a feature whose header fragment is lost never arrives: strict waits give_up_s for it
        print(f"v2vlc up: warning: strict gathering over a lossy packet channel waits give_up_s "
              f"({sc['give_up_s']} s) for every feature that is lost whole; the deadline rule "
              f"(strict: false, deadline_s) answers every scan in time", file=sys.stderr)
    if sc["netns"]:
        from ..radio.medium import check_tools, split_channel

        check_tools()                 # before anything starts: root and the tools
        split_channel(sc["channel"])  # the radio's share of the channel is valid
    for k in ("deadline_s", "give_up_s", "rate", "startup_timeout_s"):
        if sc[k] < 0:
            raise ConfigError(f"{path}: {k} must be >= 0, got {sc[k]}")
    if sc["frames"] < 0:
        raise ConfigError(f"{path}: frames must be >= 0")
    if isinstance(sc["vehicles"], str) and sc["vehicles"] != "auto":
        raise ConfigError(f"{path}: vehicles must be a list of ids or 'auto'")
    if isinstance(sc["vehicles"], list):
        sc["vehicles"] = [str(v) for v in sc["vehicles"]]
    if isinstance(sc["domains"], str) and sc["domains"] != "auto":
        raise ConfigError(f"{path}: domains must be a list of ROS domain ids or 'auto'")
    if isinstance(sc["domains"], list):
        if not all(isinstance(d, int) and 0 <= d <= 232 for d in sc["domains"]):
            raise ConfigError(f"{path}: domains must be integers in [0, 232], got {sc['domains']}")
    if isinstance(sc["zenoh_port"], str) and sc["zenoh_port"] != "auto":
        raise ConfigError(f"{path}: zenoh_port must be a port number or 'auto'")
    if "ego" in sc:
        sc["ego"] = str(sc["ego"])
    from ..channel.codec import CODECS

    if sc["codec"] not in CODECS:
        raise ConfigError(f"{path}: codec must be one of {', '.join(CODECS)}, got {sc['codec']!r}")
    return sc


def register(sub):
    p = sub.add_parser("up", help="run a scenario graph (per-vehicle ROS 2 nodes + Zenoh V2V link)",
                       description="Start every node of a scenario file as its own process (per vehicle a "
                       "v2v_link and a cav_node or ego_node, bag replay, recorder), wait for the graph, play "
                       "the bag, write per-frame detections/timings (and AP when the bag has ground truth), "
                       "then shut everything down. Ctrl-C stops cleanly.")
    p.add_argument("scenario", help="scenario YAML (scenarios/*.yaml)")
    p.add_argument("--channel", default=None,
                   help="override the channel: MODE or MODE:key=value,... e.g. 'packet:per=0.2,mtu=1200' "
                   f"or 'lossy:p=-1' (modes: {', '.join(spec.LINK_MODES)})")
    p.add_argument("--frames", type=int, default=None, help="play at most N frames")
    p.add_argument("--loop", type=int, default=1, metavar="N",
                   help="play the (--frames) frames N times, re-stamped so stamps keep increasing (soak runs)")
    p.add_argument("--json", required=True, help="write per-frame detections, timings and AP here")
    p.add_argument("--record", default=None, help="MCAP of the ego outputs (default: next to --json)")
    p.add_argument("--out-dir", default=None, help="logs and intermediate files (default: <json>.d/)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--foxglove", nargs="?", type=int, const=FoxgloveParams.port, default=None, metavar="PORT",
                   help="also serve the ego's domain (scan, boxes, ground truth, TF, diagnostics) live over "
                   f"the Foxglove WebSocket protocol on ws://127.0.0.1:PORT (default {FoxgloveParams.port}; needs the viz "
                   "extra: foxglove-sdk)")
    p.add_argument("--netns", action="store_true",
                   help="vehicles as hosts: one network namespace per vehicle over an emulated radio (root)")
    p.add_argument("--spares", action="store_true",
                   help="keep a warm spare of every CAV node: a node that dies is replaced without a cold start")
    p.set_defaults(func=_run)


def _run(args) -> int:
    import subprocess

    from .. import rosenv

    sc = load_scenario(args.scenario, channel=args.channel, frames=args.frames, netns=args.netns,
                       spares=args.spares)
    if args.loop < 1:
        raise ConfigError(f"--loop must be >= 1, got {args.loop}")
    sc["loop"] = args.loop
    out_json = Path(args.json).resolve()
    out_dir = Path(args.out_dir).resolve() if args.out_dir else out_json.with_suffix(".d")
    out_dir.mkdir(parents=True, exist_ok=True)
    sc["json"] = str(out_json)
    sc["record"] = str(Path(args.record).resolve()) if args.record else str(out_json.with_suffix(".mcap"))
    sc["out_dir"] = str(out_dir)
    sc["progress"] = not args.quiet
    sc["foxglove"] = None if args.foxglove is None else {"port": args.foxglove}
    resolved = out_dir / "scenario.resolved.json"
    resolved.write_text(json.dumps(sc, indent=2))
    env = rosenv.ros_env()
    cmd = rosenv.ros_python_cmd("v2vlc_core.graph.supervisor", ["--resolved", str(resolved)])
    # its own session: a terminal's Ctrl-C reaches this front end only, which passes each stop
    # signal on exactly once (a second SIGINT must not cut the supervisor's clean-up short)
    proc = subprocess.Popen(cmd, env=env, start_new_session=True)
    return wait_forwarding_signals(proc)


#: stop signals the front end passes on to the supervisor (SIGHUP: the terminal went away)
FORWARDED = {"SIGINT": "SIGINT", "SIGTERM": "SIGTERM", "SIGHUP": "SIGTERM"}


def wait_forwarding_signals(proc) -> int:
    """Wait for ``proc``; SIGINT / SIGTERM / SIGHUP received meanwhile are passed on to it (it
    stops the graph and exits). Returns its exit code."""
    import signal

    def forward(signum, _frame):
        proc.send_signal(getattr(signal, FORWARDED[signal.Signals(signum).name]))

    old = {name: signal.signal(getattr(signal, name), forward) for name in FORWARDED}
    try:
        return proc.wait()
    finally:
        for name, handler in old.items():
            signal.signal(getattr(signal, name), handler)
