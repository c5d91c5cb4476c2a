"""`--help` for the rclpy nodes: they take ROS arguments (`--ros-args -p k:=v --params-file F`), not argparse
options, but `ros2 run cts_ros <node> --help` should still say how to use them instead of starting a node."""
from __future__ import annotations

import sys


def help_requested(argv: list[str] | None) -> bool:
    """-h/--help among the arguments before any --ros-args."""
    args = list(sys.argv if argv is None else argv)[1:]
    if "--ros-args" in args:
        args = args[:args.index("--ros-args")]
    return "-h" in args or "--help" in args


def print_help(prog: str, doc: str, params_file: str | None) -> int:
    """Usage, the node's ``doc`` and where its parameters are documented, on stdout; exit status 0."""
    usage = f"usage: {prog} [--ros-args [-p NAME:=VALUE ...] [--params-file FILE] [-r FROM:=TO ...]]"
    print(usage)
    print()
    print(doc.strip())
    if params_file:
        print(f"\nParameters and their defaults: share/cts_ros/{params_file} (the ros2 params format).")
    return 0
