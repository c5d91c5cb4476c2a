"""Helpers the command-line tools and the demo share: JSON-safe values, diagnostics numbers, where the installed
executables are, and a scenario's obstacles as ROS poses. ROS imports stay inside the functions that need them, so
``cts_sim`` and ``cts_bench`` run without a ROS install."""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from ..core.transforms import matrix_to_quat_xyzw

PACKAGE = "cts_ros"


def json_safe(obj: object) -> object:
    """``obj`` with NaN/inf as None and numpy scalars as Python numbers, through dicts, lists and tuples (tuples
    become lists), so that ``json.dumps`` writes strict JSON."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def diag_float(values: dict, key: str, default: float = math.nan) -> float:
    """A diagnostics value (a string) as a float; ``default`` where it is missing or not a number."""
    try:
        return float(values.get(key, default))
    except (TypeError, ValueError):
        return default


def lib_dir() -> Path:
    """lib/cts_ros of the installed package, where ``ros2 run cts_ros <exe>`` finds its executables.

    Raises:
        ament_index_python.packages.PackageNotFoundError: the package is not in the ament index.
    """
    from ament_index_python.packages import get_package_prefix

    return Path(get_package_prefix(PACKAGE)) / "lib" / PACKAGE


def package_dirs() -> tuple[Path, Path]:
    """(lib/cts_ros, share/cts_ros) of the installed package, as ``ros2 run`` finds them (the ament index).

    Raises:
        ament_index_python.packages.PackageNotFoundError: the package is not in the ament index.
    """
    from ament_index_python.packages import get_package_share_directory

    return lib_dir(), Path(get_package_share_directory(PACKAGE))


def node_command(name: str) -> list[str]:
    """The command that starts node ``name``: the installed executable where the ament index has the package
    (``ros2 run cts_ros <name>``), else its module (``python -m cts_ros.nodes.<name>``)."""
    try:
        path = lib_dir() / name
        if path.is_file():
            return [str(path)]
    except Exception:  # noqa: BLE001 - not installed (or no ament_index_python): run the module
        pass
    return [sys.executable, "-m", f"{PACKAGE}.nodes.{name}"]


def obstacle_poses(obstacles) -> list:
    """geometry_msgs/Pose of each obstacle's shape centre (base frame), in the order of the scenario (the index
    of the controller's ``obstacle_shapes``)."""
    from geometry_msgs.msg import Pose

    out = []
    for o in obstacles:
        p = Pose()
        p.position.x, p.position.y, p.position.z = (float(v) for v in o.position)
        p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = matrix_to_quat_xyzw(o.rotation)
        out.append(p)
    return out
