#!/usr/bin/env python3
"""Rewrite the wheel builder's Python paths in the ROS wheels' exported CMake files.

The ros-jazzy-* wheels are built under /opt/python/cp311-cp311; their exported
``*.cmake`` files name that interpreter's include dir and site-packages, which do not
exist here, and CMake refuses non-existent INTERFACE_INCLUDE_DIRECTORIES. Run this with
the venv's Python: it rewrites those paths to this interpreter's include dir and the
venv's site-packages. Running it again changes nothing (idempotent).

Usage: .venv/bin/python tools/fix_ros_cmake_paths.py [--prefix VENV] [--check]
"""

from __future__ import annotations

import argparse
import sys
import sysconfig
from pathlib import Path

BUILDER_PREFIX = "/opt/python/cp311-cp311"


def replacements(prefix: Path) -> list[tuple[str, str]]:
    """(old, new) pairs, most specific first, for a venv at ``prefix``."""
    ver = f"python{sys.version_info.major}.{sys.version_info.minor}"
    include = sysconfig.get_paths()["include"]
    site = str(prefix / "lib" / ver / "site-packages")
    return [
        (f"{BUILDER_PREFIX}/include/{ver}", include),
        (f"{BUILDER_PREFIX}/lib/{ver}/site-packages", site),
    ]


def fix(prefix: Path, check: bool = False) -> list[Path]:
    """Rewrite every ``share/**/*.cmake`` under ``prefix``; return the files that (would) change."""
    pairs = replacements(prefix)
    changed = []
    for path in sorted((prefix / "share").rglob("*.cmake")):
        try:
            text = path.read_text()
        except (UnicodeDecodeError, OSError):
            continue
        if BUILDER_PREFIX not in text:
            continue
        new = text
        for old, repl in pairs:
            new = new.replace(old, repl)
        if new != text:
            changed.append(path)
            if not check:
                path.write_text(new)
    return changed


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--prefix", type=Path, default=Path(sys.prefix), help="venv prefix (default: sys.prefix)")
    ap.add_argument("--check", action="store_true", help="only report; exit 1 if files need fixing")
    args = ap.parse_args(argv)
    if not (args.prefix / "share").is_dir():
        print(f"fix_ros_cmake_paths: {args.prefix}/share does not exist (are the ROS wheels installed?)",
              file=sys.stderr)
        return 2
    include = sysconfig.get_paths()["include"]
    if not Path(include, "Python.h").is_file():
        print(f"fix_ros_cmake_paths: no Python.h in {include}; install the Python headers", file=sys.stderr)
        return 2
    changed = fix(args.prefix, check=args.check)
    verb = "need fixing" if args.check else "rewritten"
    print(f"fix_ros_cmake_paths: {len(changed)} CMake file(s) {verb} under {args.prefix}/share")
    return 1 if (args.check and changed) else 0


if __name__ == "__main__":
    sys.exit(main())
