"""`v2vlc study`: the paper's tables on the digital twin (run, list, report)."""

from __future__ import annotations

# the study whose records are being completed (docs/RESULTS.md says which page is which)
CURRENT_STUDY = "v3"


def register(sub):
    p = sub.add_parser("study", help="reproduce the paper's tables on the digital twin",
                       description="`run` trains and evaluates every run of a study spec "
                       "(v2vlc_core/study/specs/*.yaml; resumable, one committed record per finished run); "
                       "`list` shows each run's state; `report` writes the study's page (docs/RESULTS_<name>.md) "
                       "from the records.")
    g = p.add_subparsers(dest="study_command", metavar="SUBCOMMAND")
    p.set_defaults(group_parser=p)
    r = g.add_parser("run", help="train + evaluate every run not done yet (resumable)")
    _spec_args(r)
    r.add_argument("--only", nargs="+", default=None, metavar="RUN",
                   help="only these rows (config__scheme[__tag]) or runs (...__sN)")
    r.add_argument("--seeds", nargs="+", type=int, default=None, help="only the runs of these seeds")
    r.set_defaults(func=_run)
    ls = g.add_parser("list", help="every run of a study with its state (done / trained / to do)")
    _spec_args(ls)
    ls.set_defaults(func=_list)
    rep = g.add_parser("report", help="write the results page (the study's records, or a v1 results.json)")
    rep.add_argument("source", nargs="?", default=CURRENT_STUDY,
                     help=f"a study spec name or path (its records), or a study v1 results.json (default: {CURRENT_STUDY})")
    rep.add_argument("--out", default=None,
                     help="the page to write (default: docs/RESULTS_<study name>.md; docs/RESULTS_v1.md for a results.json)")
    rep.add_argument("--discussion", default="docs/results_discussion.md",
                     help="v1 only: a hand-written discussion to include (skipped if missing)")
    rep.add_argument("--longer", default=None,
                     help="v1 only: results.json of a longer-schedule run of some Table IV rows (own section)")
    rep.add_argument("--cooperation", default=None,
                     help="`v2vlc bench cooperation --json` result: the cooperation-controls section")
    rep.add_argument("--packet", default=None,
                     help="a study spec's page: `v2vlc bench packet --json` result, the packet-loss section")
    rep.set_defaults(func=_report)


def _spec_args(parser):
    parser.add_argument("spec", nargs="?", default=CURRENT_STUDY,
                        help=f"study spec name or path (default: {CURRENT_STUDY})")
    parser.add_argument("--quick", action="store_true",
                        help="the quick profile (spec `quick`: Tables I and II's direction in about an hour)")


def _load(args):
    from ..study.spec import load_spec

    return load_spec("quick" if args.quick else args.spec)


def _run(args):
    from ..study.runner import run_study

    run_study(_load(args), only=args.only, seeds=args.seeds)
    return 0


def _list(args):
    from ..study.records import read_records
    from ..study.runner import run_state
    from ..study.timing import reused_studies, study_time

    spec = _load(args)
    for run in spec.runs:
        print(f"{run_state(spec, run):8s} {run.run_id}")
    for line in study_time(spec, read_records(spec.records), reused_studies(spec)).lines():
        print(line)
    return 0


def _report(args):
    from pathlib import Path

    if args.source.endswith(".json"):
        from ..study.report_v1 import write_report

        disc = Path(args.discussion)
        out = write_report(args.source, args.out or "docs/RESULTS_v1.md", discussion=disc.read_text() if disc.is_file() else None,
                           longer=args.longer, cooperation=args.cooperation)
    else:
        from ..study.report import write_study_report
        from ..study.spec import load_spec

        spec = load_spec(args.source)
        out = write_study_report(spec, args.out or f"docs/RESULTS_{spec.name}.md", cooperation=args.cooperation, packet=args.packet)
    print(f"wrote {out}")
    return 0
