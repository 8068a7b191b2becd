"""The `v2vlc` command. Every module in this package that defines `register(subparsers)` adds one
subcommand (scenes, train, eval, up, topic, bench, study, ...); each module imports its heavy
dependencies inside its handlers so `v2vlc --help` stays fast."""

import argparse
import importlib
import pkgutil
import sys

from ..errors import V2VLCError


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser, with every discovered subcommand."""
    parser = argparse.ArgumentParser(
        prog="v2vlc",
        description="V2V cooperative perception under lossy communication (LCRN + V2VAM): "
        "scenes, training, evaluation and the distributed ROS 2 runtime.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    package = importlib.import_module(__package__)
    for info in sorted(pkgutil.iter_modules(package.__path__), key=lambda m: m.name):
        if info.name == "main" or info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__package__}.{info.name}")
        if hasattr(module, "register"):
            module.register(sub)
    return parser


def main(argv=None) -> int:
    """Entry point of the console script; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        # A command group without its subcommand prints that group's help.
        (getattr(args, "group_parser", None) or parser).print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except V2VLCError as err:
        print(f"v2vlc: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("v2vlc: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
