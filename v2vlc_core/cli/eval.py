"""`v2vlc eval`: AP of a checkpoint on a split under an ideal / lossy / ch_lossy channel, and the
cooperation controls (ego-only run, cooperation gain with bootstrap intervals, repair quality)."""

from __future__ import annotations

from ..channel import spec
from ..errors import ConfigError


def register(sub):
    p = sub.add_parser("eval", help="evaluate a checkpoint: AP@0.3/0.5/0.7 under a channel",
                       description="Rotated-BEV IoU AP (VOC all-point), detections sorted globally by "
                       "score unless --opencood-order. Ground truth: the union of the vehicles the "
                       "in-range CAVs see, fully inside the config's evaluation range. "
                       "--ego-only, --cooperation and --repair-stats are the cooperation controls.")
    p.add_argument("checkpoint", help="checkpoint file (carries its config)")
    p.add_argument("--data", required=True, help="split folder (OPV2V layout)")
    p.add_argument("--channel", default=None, metavar="MODE[:key=value,...]",
                   help=f"{' | '.join(spec.OFFLINE_MODES)}, with keys as for `v2vlc up --channel`, e.g. "
                   "'packet:per=0.1,mtu=1200' (the link's packet channel offline); default: ideal; lossy "
                   f"with --p-sweep or --repair-stats; {spec.LOSSY_REPEAT}: Lossy drawn as the authors' "
                   "reference code draws it (the same p, mask and noise on every frame; a probe)")
    p.add_argument("--p", type=float, default=None,
                   help="fixed loss probability; default: p ~ U[0,1] per CAV per frame (the paper's test)")
    p.add_argument("--seed", type=int, default=0, help="seed of the channel's random generator")
    p.add_argument("--codec", default="raw",
                   help="the CAVs' feature codec (raw, fp16, int8, zlib+...: channel.codec), encoded and decoded "
                   "before the channel, as through the graph")
    p.add_argument("--layout", default="chw",
                   help="the features' element order on the wire (chw, hwc, spread: channel.codec.LAYOUTS): "
                   "which elements a lost fragment takes (--channel packet)")
    p.add_argument("--max-frames", type=int, default=0, help="evaluate at most this many frames")
    p.add_argument("--opencood-order", action="store_true",
                   help="OpenCOOD's per-frame TP/FP ordering instead of the global sort by score")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--ego-only", action="store_true",
                      help="the same model with every CAV removed (each sample its ego alone), "
                      "against the same cooperative ground truth")
    mode.add_argument("--cooperation", action="store_true",
                      help="the channel's run and the ego-only run on the same frames: cooperation_gain "
                      "= AP(with CAVs) - AP(ego only) with a 95 %% paired bootstrap interval")
    mode.add_argument("--repair-stats", action="store_true",
                      help="repair quality per p over every CAV feature: relative L1 of repaired / "
                      "received / zeros vs clean, correlation with the clean feature")
    p.add_argument("--p-sweep", default=None, metavar="P,P,...",
                   help="comma list of fixed p (e.g. 0,0.1,0.5,1) for --cooperation or --repair-stats")
    p.add_argument("--bootstrap", type=int, default=None, metavar="N",
                   help="bootstrap resamples of --cooperation (default 1000)")
    p.add_argument("--bootstrap-seed", type=int, default=None, help="seed of the bootstrap (default 0)")
    p.add_argument("--json", default=None, help="write the result JSON here")
    p.add_argument("--dump-detections", default=None, help="write per-frame predictions and GT (JSON)")
    p.set_defaults(func=_run)


def parse_p_sweep(text: str) -> list[float]:
    """The --p-sweep comma list as floats in [0, 1]; ConfigError naming the bad item otherwise."""
    import math

    from ..errors import ConfigError

    items = [t.strip() for t in str(text).split(",")]
    if not any(items):
        raise ConfigError(f"--p-sweep needs a comma list of loss probabilities in [0, 1], e.g. 0,0.1,0.5; got {text!r}")
    out = []
    for t in items:
        try:
            v = float(t)
        except ValueError:
            raise ConfigError(f"--p-sweep: {t!r} is not a number (a comma list such as 0,0.1,0.5 is expected)") from None
        if math.isnan(v) or not 0.0 <= v <= 1.0:
            raise ConfigError(f"--p-sweep: {t} is outside [0, 1] (loss probabilities)")
        out.append(v)
    return out


def _channel_arg(args):
    """``--channel`` -> (mode, the packet channel's ChannelSpec or None); the p of a
    ``lossy:p=...`` text becomes ``--p``."""
    if args.channel is None:
        return None, None
    values = spec.parse_override(args.channel)
    mode = values["mode"]
    if mode not in spec.OFFLINE_MODES:
        raise ConfigError(f"--channel: mode must be one of {spec.OFFLINE_MODES}, got {mode!r}")
    if "p" in values:
        if args.p is not None:
            raise ConfigError("give p either in --channel or as --p, not both")
        args.p = spec.p_from_number(values["p"])
    if mode != spec.PACKET:
        extra = sorted(set(values) - {"mode", "p"})
        if extra:
            raise ConfigError(f"--channel {mode}: keys {extra} belong to the packet channel")
        return mode, None
    if args.repair_stats:
        raise ConfigError("--channel packet goes with a plain, --ego-only or --cooperation eval "
                          "(--repair-stats sweeps the feature-noise p)")
    return mode, spec.ChannelSpec.from_values(values, "--channel")


def _check(args):
    """Validate the flag combination; returns (channel, list of p to run, packet spec or None)."""
    mode, packet = _channel_arg(args)
    args.channel = mode
    if args.p is not spec.DRAW_P:
        spec.check_p(args.p, "--p")
    sweep = parse_p_sweep(args.p_sweep) if args.p_sweep is not None else None
    if sweep is not None and not (args.cooperation or args.repair_stats):
        raise ConfigError("--p-sweep goes with --cooperation or --repair-stats (plain AP at one p: --p)")
    if sweep is not None and args.p is not None:
        raise ConfigError("give either --p or --p-sweep, not both")
    if (args.bootstrap is not None or args.bootstrap_seed is not None) and not args.cooperation:
        raise ConfigError("--bootstrap / --bootstrap-seed go with --cooperation")
    if args.bootstrap is not None and args.bootstrap < 1:
        raise ConfigError(f"--bootstrap must be >= 1 resample, got {args.bootstrap}")
    if args.ego_only and ((args.channel or spec.IDEAL) != spec.IDEAL or args.p is not spec.DRAW_P):
        raise ConfigError("--ego-only runs the model without CAVs, so --channel / --p do not apply "
                          "(--cooperation runs a channel and the ego-only control together)")
    if args.dump_detections and (args.cooperation or args.repair_stats):
        raise ConfigError("--dump-detections goes with a plain or --ego-only eval, not --cooperation / --repair-stats")
    channel = args.channel or (spec.LOSSY if (args.repair_stats or sweep is not None) else spec.IDEAL)
    lossy = " or ".join(spec.FEATURE_MODES)
    if args.repair_stats and channel == spec.IDEAL:
        raise ConfigError(f"--repair-stats needs a lossy channel (--channel {lossy}): "
                          "the ideal channel leaves nothing to repair")
    if sweep is not None and channel in (spec.IDEAL, spec.PACKET):
        raise ConfigError(f"--p-sweep needs --channel {lossy} (the {channel} channel has no p)")
    return channel, sweep if sweep is not None else [args.p], packet


def summary_line(result: dict) -> str:
    """The one-line summary of a plain eval (stderr; stdout stays the JSON)."""
    what = "ego only" if result.get("ego_only") else f"channel {result['channel']}" + (
        "" if result.get("p") is None or result["channel"] == "ideal" else f", p {result['p']}")
    return (f"AP@0.3 {result['ap_30']:.4f}  AP@0.5 {result['ap_50']:.4f}  AP@0.7 {result['ap_70']:.4f}  "
            f"({result['frames']} frames, {what}, {result['method']}; codec {result.get('codec', 'raw')})")


def _write(path, text: str) -> None:
    from pathlib import Path

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(text + "\n")


def _run(args):
    import json
    import sys

    channel, ps, packet = _check(args)
    from ..channel.codec import CODECS

    if args.codec not in CODECS:
        raise ConfigError(f"--codec must be one of {', '.join(CODECS)}, got {args.codec!r}")
    if args.codec != "raw" and args.repair_stats:
        raise ConfigError("--codec goes with a plain, --ego-only or --cooperation eval")
    from ..channel.codec import LAYOUTS

    if args.layout not in LAYOUTS:
        raise ConfigError(f"--layout must be one of {', '.join(LAYOUTS)}, got {args.layout!r}")
    if args.layout != "chw" and (channel != spec.PACKET or args.cooperation or args.repair_stats):
        raise ConfigError("--layout goes with a plain --channel packet eval (it decides what a lost fragment takes)")
    if args.cooperation:
        from ..eval.controls import cooperation_checkpoint, cooperation_lines

        result = cooperation_checkpoint(args.checkpoint, args.data, channel=channel, ps=ps, seed=args.seed,
                                        bootstrap=1000 if args.bootstrap is None else args.bootstrap,
                                        bootstrap_seed=args.bootstrap_seed or 0,
                                        opencood_order=args.opencood_order, max_frames=args.max_frames,
                                        codec=args.codec, packet=packet)
        lines, frames = cooperation_lines(result), None
    elif args.repair_stats:
        from ..eval.controls import repair_lines, repair_stats_checkpoint

        result = repair_stats_checkpoint(args.checkpoint, args.data, channel=channel, ps=ps, seed=args.seed,
                                         max_frames=args.max_frames)
        lines, frames = repair_lines(result), None
    else:
        from ..eval.evaluate import evaluate_checkpoint

        result, frames = evaluate_checkpoint(args.checkpoint, args.data, channel=channel, p=args.p,
                                             seed=args.seed, opencood_order=args.opencood_order,
                                             max_frames=args.max_frames, ego_only=args.ego_only,
                                             codec=args.codec, packet=packet, layout=args.layout)
        lines = [summary_line(result)]
    # NaN is not JSON: undefined statistics are None already
    text = json.dumps(result, indent=2)
    print(text)
    for line in lines:
        print(line, file=sys.stderr)
    if args.json:
        _write(args.json, text)
    if args.dump_detections:
        from ..eval.evaluate import frames_to_json

        _write(args.dump_detections, json.dumps(frames_to_json(frames)))
    return 0
