"""`v2vlc eval`: AP of a checkpoint on a split under an ideal / lossy / ch_lossy channel."""

from __future__ import annotations


def register(sub):
    p = sub.add_parser("eval", help="evaluate a checkpoint: AP@0.3/0.5/0.7 under a channel",
                       description="Rotated-BEV IoU AP (VOC all-point), detections sorted globally by "
                       "score unless --opencood-order. Ground truth: the union of the vehicles the "
                       "in-range CAVs see, fully inside the config's evaluation range.")
    p.add_argument("checkpoint", help="checkpoint file (carries its config)")
    p.add_argument("--data", required=True, help="split folder (OPV2V layout)")
    p.add_argument("--channel", default="ideal", choices=["ideal", "lossy", "ch_lossy"])
    p.add_argument("--p", type=float, default=None,
                   help="fixed loss probability; default: p ~ U[0,1] per CAV per frame (the paper's test)")
    p.add_argument("--seed", type=int, default=0, help="seed of the channel's random generator")
    p.add_argument("--max-frames", type=int, default=0, help="evaluate at most this many frames")
    p.add_argument("--opencood-order", action="store_true",
                   help="OpenCOOD's per-frame TP/FP ordering instead of the global sort by score")
    p.add_argument("--json", default=None, help="write the result JSON here")
    p.add_argument("--dump-detections", default=None, help="write per-frame predictions and GT (JSON)")
    p.set_defaults(func=_run)


def _run(args):
    import json
    from pathlib import Path

    from ..errors import ConfigError
    from ..eval.evaluate import evaluate_checkpoint, frames_to_json

    if args.p is not None and not 0.0 <= args.p <= 1.0:
        raise ConfigError(f"--p must be in [0, 1], got {args.p}")
    result, frames = evaluate_checkpoint(args.checkpoint, args.data, channel=args.channel, p=args.p,
                                         seed=args.seed, opencood_order=args.opencood_order,
                                         max_frames=args.max_frames)
    text = json.dumps(result, indent=2)
    print(text)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(text + "\n")
    if args.dump_detections:
        Path(args.dump_detections).parent.mkdir(parents=True, exist_ok=True)
        Path(args.dump_detections).write_text(json.dumps(frames_to_json(frames)) + "\n")
    return 0
