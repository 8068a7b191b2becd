"""`v2vlc study`: the paper's tables on the digital twin (run, then report)."""

from __future__ import annotations


def register(sub):
    p = sub.add_parser("study", help="reproduce the paper's tables on the digital twin",
                       description="`run` trains every method in Scheme I and II, evaluates them under "
                       "Ideal / Lossy / Ch-Lossy and a loss sweep, and writes results.json (resumable); "
                       "`report` turns results.json into docs/RESULTS.md with the AP-versus-loss curves.")
    g = p.add_subparsers(dest="study_command", metavar="SUBCOMMAND")
    p.set_defaults(group_parser=p)
    r = g.add_parser("run", help="train + evaluate everything (resumable)")
    r.add_argument("--out", default="runs/study", help="study folder (runs/, evals/, results.json)")
    r.add_argument("--data", default="data/study", help="where the generated splits live / are generated")
    # Training frames come from many short scenes (consecutive 10 Hz frames are near copies);
    # the test splits keep longer scenes. Sized so the whole study fits 2 hours on 2 cores.
    r.add_argument("--train-scenes", type=int, default=24)
    r.add_argument("--val-scenes", type=int, default=4)
    r.add_argument("--train-frames", type=int, default=10, help="frames per train / validate scene")
    r.add_argument("--test-scenes", type=int, default=4)
    r.add_argument("--frames", type=int, default=20, help="frames per test / test_heldout scene")
    r.add_argument("--epochs", type=int, default=4,
                   help="epochs per training run (the learning-rate drop scales with it)")
    r.add_argument("--max-eval-frames", type=int, default=0)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--only", nargs="*", default=None, help="only these run ids (config__scheme)")
    r.set_defaults(func=_run)
    rep = g.add_parser("report", help="write the results page from results.json")
    rep.add_argument("results", help="results.json of a study")
    rep.add_argument("--out", default="docs/RESULTS.md")
    rep.add_argument("--discussion", default="docs/results_discussion.md",
                     help="a hand-written discussion to include (skipped if missing)")
    rep.add_argument("--longer", default=None,
                     help="results.json of a longer-schedule run of some Table IV rows (own section)")
    rep.add_argument("--cooperation", default=None,
                     help="`v2vlc bench cooperation --json` result: the cooperation-controls section")
    rep.set_defaults(func=_report)


def _run(args):
    from ..errors import ConfigError
    from ..study import RUNS, run_id, run_study

    # checked before anything is generated or trained
    for name in ("train_scenes", "val_scenes", "train_frames", "test_scenes", "frames", "epochs"):
        if getattr(args, name) < 1:
            raise ConfigError(f"study run: --{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    known = [run_id(*r) for r in RUNS]
    unknown = [r for r in (args.only or []) if r not in known]
    if unknown:
        raise ConfigError(f"study run: unknown run id(s) {unknown} in --only; known: {', '.join(known)}")
    runs = RUNS if not args.only else [r for r in RUNS if run_id(*r) in set(args.only)]
    sizes = {"train": (args.train_scenes, args.train_frames), "validate": (args.val_scenes, args.train_frames),
             "test": (args.test_scenes, args.frames), "test_heldout": (args.test_scenes, args.frames)}
    run_study(args.out, args.data, sizes, epochs=args.epochs, seed=args.seed,
              max_eval_frames=args.max_eval_frames, runs=runs)
    return 0


def _report(args):
    from pathlib import Path

    from ..study_report import write_report

    disc = Path(args.discussion)
    out = write_report(args.results, args.out, discussion=disc.read_text() if disc.is_file() else None,
                       longer=args.longer, cooperation=args.cooperation)
    print(f"wrote {out}")
    return 0
