"""The process environment that ROS 2 subprocesses need here, computed from the repo layout.

ROS 2 Jazzy comes from PyPI wheels in ``.venv`` and the project's own packages
(``v2vlc_msgs``, ``v2vlc_ros``) are built by ``make setup`` into ``install/`` at the repo
root. A Python process can only use them if, *before it starts*:

- ``LD_LIBRARY_PATH`` names the wheels' ``ros_*.libs`` folders, ``.venv/lib`` and every
  ``install/<pkg>/lib`` (the loader reads it once at start-up; setting it here also avoids the
  re-exec that the ``ros-wheels-bootstrapper`` package would otherwise do on first import),
- ``AMENT_PREFIX_PATH`` names ``install/<pkg>`` and the venv (ament index look-ups),
- ``PYTHONPATH`` names ``install/<pkg>/lib/python3.11/site-packages`` (generated messages, nodes),
- ``RMW_IMPLEMENTATION`` is ``rmw_fastrtps_cpp`` (the only RMW the wheels ship).

This module never imports rclpy or any ROS package: it only computes paths and environment
dictionaries, spawns ``python -m <module>`` under them, names the installed node executables,
and lets the ``v2vlc`` console script re-execute itself with them (:func:`ros_env_exec`).

Command line (also usable without the ``v2vlc`` CLI)::

    .venv/bin/python -m v2vlc_core.rosenv env             # print `export ...` lines for a shell
    .venv/bin/python -m v2vlc_core.rosenv run <exe> [args] # run install/v2vlc_ros/lib/v2vlc_ros/<exe>
    .venv/bin/python -m v2vlc_core.rosenv exec <cmd> [args]  # run any command under that env
"""

from __future__ import annotations

import os
import shlex
import subprocess
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from v2vlc_core.errors import V2VLCError

#: The packages ``make setup`` builds into ``install/``; both are needed by the ROS nodes.
WORKSPACE_PACKAGES = ("v2vlc_msgs", "v2vlc_ros")
#: The ament_python package whose executables live in ``install/<pkg>/lib/<pkg>/``.
NODE_PACKAGE = "v2vlc_ros"
#: Set in every environment made here; :func:`ros_env_exec` uses it to never re-exec twice.
MARKER = "V2VLC_ROS_ENV"
#: The guard variable of the ros-wheels-bootstrapper: when set it does not re-exec python.
BOOTSTRAP_GUARD = "_ROS_WHEELS_BOOTSTRAP_COMPLETE"
DEFAULT_RMW = "rmw_fastrtps_cpp"
#: The Fast DDS XML profile shipped with the node package (larger SHM segment, 50 ms heartbeat):
#: without it a pose written just before a ~1 MB scan can be lost and is repaired only by the
#: writer's next heartbeat, 3 s later. Relative to ``install/<pkg>`` and to the source package.
FASTDDS_PROFILE = Path("share") / NODE_PACKAGE / "config" / "fastdds_profiles.xml"
FASTDDS_PROFILE_SRC = Path("ros2_ws") / "src" / NODE_PACKAGE / "config" / "fastdds_profiles.xml"

_PY = f"python{sys.version_info.major}.{sys.version_info.minor}"


class WorkspaceNotBuiltError(V2VLCError):
    """The venv or the colcon install tree that ROS subprocesses need is missing."""


@dataclass(frozen=True)
class RosLayout:
    """Where the pieces are: repo root, the venv with the ROS wheels, the colcon install tree."""

    root: Path
    venv: Path
    install: Path

    @property
    def python(self) -> Path:
        """The venv's interpreter (the one the ROS wheels were installed for)."""
        return self.venv / "bin" / "python"

    @property
    def site_packages(self) -> Path:
        return self.venv / "lib" / _PY / "site-packages"

    def package_prefix(self, pkg: str) -> Path:
        """``install/<pkg>`` (colcon's default isolated layout)."""
        return self.install / pkg

    def node_executable(self, exe: str, pkg: str = NODE_PACKAGE) -> Path:
        """Path of an installed node executable, where ``ros2 run <pkg> <exe>`` looks."""
        return self.package_prefix(pkg) / "lib" / pkg / exe


def _has_ros_wheels(prefix: Path) -> bool:
    return (prefix / "lib" / _PY / "site-packages" / "rclpy").is_dir()


def find_layout(root: str | os.PathLike | None = None) -> RosLayout:
    """Locate the repo root, venv and install tree.

    Overrides: ``V2VLC_ROOT`` (repo root), ``V2VLC_VENV`` (venv prefix), ``V2VLC_INSTALL``
    (colcon install base). Defaults: the repo that holds this file (editable install),
    the running interpreter's prefix when it has the ROS wheels, else ``<root>/.venv``,
    and ``<root>/install``.
    """
    if root is None:
        root = os.environ.get("V2VLC_ROOT") or Path(__file__).resolve().parents[1]
    root = Path(root).resolve()
    venv_env = os.environ.get("V2VLC_VENV")
    if venv_env:
        venv = Path(venv_env)
    elif _has_ros_wheels(Path(sys.prefix)):
        venv = Path(sys.prefix)
    else:
        venv = root / ".venv"
    install = Path(os.environ.get("V2VLC_INSTALL") or root / "install")
    return RosLayout(root=root, venv=venv.absolute(), install=install.absolute())


def check_layout(layout: RosLayout, require_workspace: bool = True) -> None:
    """Raise :class:`WorkspaceNotBuiltError` (naming what is missing) unless the layout is usable."""
    if not _has_ros_wheels(layout.venv):
        raise WorkspaceNotBuiltError(
            f"no ROS 2 wheels (rclpy) in the venv {layout.venv}: run `make setup` in {layout.root}")
    if not require_workspace:
        return
    missing = [p for p in WORKSPACE_PACKAGES
               if not (layout.package_prefix(p) / "share" / p / "package.xml").is_file()]
    if missing:
        raise WorkspaceNotBuiltError(
            f"ROS workspace not built: {', '.join(missing)} missing under {layout.install}: "
            f"run `make setup` in {layout.root}")


def workspace_prefixes(layout: RosLayout) -> list[Path]:
    """Every ``install/<pkg>`` prefix that colcon produced (a package has ``share/<pkg>/package.xml``)."""
    if not layout.install.is_dir():
        return []
    return sorted(p for p in layout.install.iterdir()
                  if p.is_dir() and (p / "share" / p.name / "package.xml").is_file())


def wheel_library_dirs(layout: RosLayout) -> list[Path]:
    """The ROS wheels' bundled shared-library folders plus ``<venv>/lib`` (what the bootstrapper adds)."""
    dirs = sorted(p for p in layout.site_packages.glob("ros_*.libs") if p.is_dir())
    return [*dirs, layout.venv / "lib"]


def _join(new: Sequence[Path | str], existing: str | None) -> str:
    """Prepend ``new`` to an os.pathsep list, dropping duplicates and empty parts, keeping order."""
    parts = [str(p) for p in new] + [p for p in (existing or "").split(os.pathsep) if p]
    seen: set[str] = set()
    out = []
    for p in parts:
        if p not in seen:
            seen.add(p)
            out.append(p)
    return os.pathsep.join(out)


def ros_env(base: Mapping[str, str] | None = None, *, layout: RosLayout | None = None,
            require_workspace: bool = True, domain_id: int | None = None,
            localhost_only: bool | None = None) -> dict[str, str]:
    """Return a copy of ``base`` (default ``os.environ``) set up for ROS 2 subprocesses.

    ``domain_id`` sets ``ROS_DOMAIN_ID``. Discovery is confined to this host
    (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) unless ``base`` already chooses a range or
    ``localhost_only=False``; vehicles talk across hosts over Zenoh, not DDS.
    With rmw_fastrtps_cpp, ``FASTRTPS_DEFAULT_PROFILES_FILE`` names the shipped Fast DDS profile
    (:func:`fastdds_profile`) unless ``base`` already names one.
    Raises :class:`WorkspaceNotBuiltError` when the venv or (with ``require_workspace``) the
    colcon install tree is missing.
    """
    layout = layout or find_layout()
    check_layout(layout, require_workspace)
    env = dict(os.environ if base is None else base)
    prefixes = workspace_prefixes(layout)
    env["LD_LIBRARY_PATH"] = _join([*(p / "lib" for p in prefixes), *wheel_library_dirs(layout)],
                                   env.get("LD_LIBRARY_PATH"))
    env["AMENT_PREFIX_PATH"] = _join([*prefixes, layout.venv], env.get("AMENT_PREFIX_PATH"))
    env["CMAKE_PREFIX_PATH"] = _join([*prefixes, layout.venv], env.get("CMAKE_PREFIX_PATH"))
    env["PYTHONPATH"] = _join([p / "lib" / _PY / "site-packages" for p in prefixes], env.get("PYTHONPATH"))
    env["PATH"] = _join([layout.venv / "bin"], env.get("PATH"))
    env.setdefault("RMW_IMPLEMENTATION", DEFAULT_RMW)
    env.setdefault("ROS_DISTRO", "jazzy")
    env.setdefault("ROS_VERSION", "2")
    env.setdefault("ROS_PYTHON_VERSION", "3")
    if localhost_only is None:
        localhost_only = "ROS_AUTOMATIC_DISCOVERY_RANGE" not in env and "ROS_LOCALHOST_ONLY" not in env
    if localhost_only:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(int(domain_id))
    profile = fastdds_profile(layout)
    if (profile is not None and env["RMW_IMPLEMENTATION"] == DEFAULT_RMW
            and "FASTRTPS_DEFAULT_PROFILES_FILE" not in env and "FASTDDS_DEFAULT_PROFILES_FILE" not in env):
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(profile)
    # LD_LIBRARY_PATH is already right, so the bootstrapper's re-exec would only cost time.
    env[BOOTSTRAP_GUARD] = "1"
    env[MARKER] = "1"
    return env


def fastdds_profile(layout: RosLayout) -> Path | None:
    """The shipped Fast DDS profile: the installed copy, else the source tree's, else None."""
    for p in (layout.package_prefix(NODE_PACKAGE) / FASTDDS_PROFILE, layout.root / FASTDDS_PROFILE_SRC):
        if p.is_file():
            return p
    return None


def run_fastdds_profile(base: Path, topics: Sequence[str], out: Path) -> Path:
    """The shipped profile ``base`` plus a DYNAMIC-memory reader profile for each of ``topics``
    (rmw_fastrtps applies a reader profile named after the ROS topic, with
    ``RMW_FASTRTPS_USE_QOS_FROM_XML=1``), written to ``out``: a reader of those topics frees each
    sample once it is taken instead of keeping a pool of depth x the largest sample seen."""
    from xml.sax.saxutils import quoteattr

    text = Path(base).read_text()
    if "</profiles>" not in text:
        raise ValueError(f"{base}: not a Fast DDS profiles file (no </profiles>)")
    readers = "".join(f"    <data_reader profile_name={quoteattr(t)}>\n"
                      f"      <historyMemoryPolicy>DYNAMIC</historyMemoryPolicy>\n    </data_reader>\n" for t in topics)
    out = Path(out)
    out.write_text(text.replace("</profiles>", readers + "  </profiles>", 1))
    return out


def ros_python_cmd(module: str, args: Sequence[str] = (), *, layout: RosLayout | None = None) -> list[str]:
    """Command line ``<venv python> -m <module> <args...>`` (run it with ``env=ros_env()``)."""
    layout = layout or find_layout()
    return [str(layout.python), "-m", module, *map(str, args)]


def node_cmd(exe: str, args: Sequence[str] = (), *, pkg: str = NODE_PACKAGE,
             layout: RosLayout | None = None) -> list[str]:
    """Command line for an installed node executable (the one ``ros2 run <pkg> <exe>`` would start).

    Raises :class:`WorkspaceNotBuiltError` if the executable is not installed.
    """
    layout = layout or find_layout()
    path = layout.node_executable(exe, pkg)
    if not path.is_file():
        known = sorted(p.name for p in path.parent.glob("*")) if path.parent.is_dir() else []
        raise WorkspaceNotBuiltError(
            f"no executable {exe!r} in {path.parent} (installed: {', '.join(known) or 'none'}): "
            f"run `make setup` in {layout.root}")
    # Through the venv's python explicitly, so a stale shebang can never pick another interpreter.
    return [str(layout.python), str(path), *map(str, args)]


def spawn_ros_python(module: str, args: Sequence[str] = (), *, env_overrides: Mapping[str, str] | None = None,
                     domain_id: int | None = None, layout: RosLayout | None = None,
                     **popen_kwargs) -> subprocess.Popen:
    """Start ``python -m <module> <args>`` under :func:`ros_env` and return the Popen."""
    layout = layout or find_layout()
    env = ros_env(layout=layout, domain_id=domain_id)
    env.update(env_overrides or {})
    return subprocess.Popen(ros_python_cmd(module, args, layout=layout), env=env, **popen_kwargs)


def env_is_ready(env: Mapping[str, str] | None = None) -> bool:
    """True when ``env`` (default: this process's) was made by :func:`ros_env`."""
    return (os.environ if env is None else env).get(MARKER) == "1"


def ros_env_exec(argv: Sequence[str] | None = None, *, layout: RosLayout | None = None,
                 require_workspace: bool = True) -> None:
    """Re-execute this process under :func:`ros_env` unless it already runs under it.

    For the ``v2vlc`` console script: call it before importing rclpy in a ROS subcommand.
    ``argv`` defaults to ``sys.orig_argv[1:]`` (so ``.venv/bin/v2vlc node ...`` and
    ``python -m v2vlc_core.cli.main node ...`` both come back identical). Returns only when no
    re-exec is needed; raises :class:`WorkspaceNotBuiltError` when the workspace is not built.
    """
    if env_is_ready():
        return
    layout = layout or find_layout()
    env = ros_env(layout=layout, require_workspace=require_workspace)
    rest = list(sys.orig_argv[1:] if argv is None else argv)
    python = str(layout.python)
    sys.stdout.flush()
    sys.stderr.flush()
    os.execve(python, [python, *rest], env)


def shell_exports(env: Mapping[str, str], keys: Sequence[str] | None = None) -> str:
    """``export K=V`` lines (shell-quoted) for the variables :func:`ros_env` sets."""
    keys = keys or ("LD_LIBRARY_PATH", "AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH", "PYTHONPATH", "PATH",
                    "RMW_IMPLEMENTATION", "ROS_DISTRO", "ROS_VERSION", "ROS_PYTHON_VERSION",
                    "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID", "FASTRTPS_DEFAULT_PROFILES_FILE",
                    BOOTSTRAP_GUARD, MARKER)
    return "\n".join(f"export {k}={shlex.quote(env[k])}" for k in keys if k in env)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m v2vlc_core.rosenv {env | run <exe> [args] | exec <cmd> [args]}``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    usage = ("usage: python -m v2vlc_core.rosenv env | run <exe> [args...] | exec <cmd> [args...]\n"
             "  env   print `export` lines: eval \"$(.venv/bin/python -m v2vlc_core.rosenv env)\"\n"
             f"  run   run an installed {NODE_PACKAGE} node executable, e.g. run feature_probe --ros-args -p mode:=echo\n"
             "  exec  run any command with the ROS environment")
    if not argv or argv[0] in ("-h", "--help"):
        print(usage)
        return 0 if argv else 2
    cmd, rest = argv[0], argv[1:]
    try:
        if cmd == "env":
            print(shell_exports(ros_env()))
            return 0
        if cmd == "run" and rest:
            full = node_cmd(rest[0], rest[1:])
        elif cmd == "exec" and rest:
            full = rest
        else:
            print(usage, file=sys.stderr)
            return 2
        env = ros_env()
    except WorkspaceNotBuiltError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    os.execvpe(full[0], full, env)
    return 0  # not reached


if __name__ == "__main__":
    sys.exit(main())
