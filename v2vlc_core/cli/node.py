"""`v2vlc node EXE [--domain D] [-- --ros-args ...]`: run one installed ROS 2 node here, the way
`ros2 run v2vlc_ros EXE` would under a full ROS 2 install (the ROS environment is set up by this
command; nothing needs to be sourced)."""

from __future__ import annotations


def register(sub):
    p = sub.add_parser("node", help="run one ROS 2 node of v2vlc_ros (like `ros2 run v2vlc_ros EXE`)",
                       description="Run an installed node executable (install/v2vlc_ros/lib/v2vlc_ros/EXE) "
                       "under the ROS environment of this checkout. Node arguments follow, e.g. "
                       "`v2vlc node ego_node --domain 3 --ros-args -p vehicle_id:=0`.")
    p.add_argument("exe", help="executable name: cav_node, ego_node, v2v_link, bag_replay, feature_probe, ...")
    p.add_argument("--domain", type=int, default=None, help="ROS_DOMAIN_ID of the vehicle's graph")
    p.add_argument("args", nargs="...", help="node arguments (--ros-args -p name:=value ...)")
    p.set_defaults(func=_run)


def _run(args):
    import os

    from ..rosenv import find_layout, node_cmd, ros_env

    layout = find_layout()
    cmd = node_cmd(args.exe, args.args, layout=layout)
    env = ros_env(layout=layout, domain_id=args.domain)
    os.execve(cmd[0], cmd, env)  # the node replaces this process: signals reach it directly
