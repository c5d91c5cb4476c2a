"""A real Barrett WAM: ``ros2 launch cts_ros cts_wam_real.launch.py [bus:=can0] [listen_only:=true|false]
[scenario:=...] [method:=cts]``.

The driver on the arm's CAN bus (a lifecycle node, wall clock, its loop SCHED_FIFO where permitted) and the CTS
controller; never a simulator. Nodes and parameters come from ``cts_ros.stack.stack_nodes(..., sim=False)``, as
the demo's do (a test compares them). ``listen_only`` defaults to true: first contact reads and publishes positions
and never sends a torque (README, "Driving a real WAM"). Without ``scenario`` the controller runs no task and waits
for goals on ``goal_pose``. Torques reach the motors only after Shift+Activate on the pendant.
"""
from __future__ import annotations

from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration

from cts_ros.stack import PACKAGE, launch_actions, stack_nodes


def nodes_for(bus: str = "can0", listen_only: str = "true", scenario: str = "", method: str = "") -> list:
    share = Path(get_package_share_directory(PACKAGE))
    listen = str(listen_only).lower() in ("true", "1", "yes")
    return launch_actions(stack_nodes(scenario or None, method or None, bus, sim=False, listen_only=listen), share)


def _setup(context, *args, **kwargs) -> list:
    get = lambda name: LaunchConfiguration(name).perform(context)  # noqa: E731
    return nodes_for(get("bus"), get("listen_only"), get("scenario"), get("method"))


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        DeclareLaunchArgument("bus", default_value="can0", description="the WAM's SocketCAN channel"),
        DeclareLaunchArgument("listen_only", default_value="true",
                              description="true: read and publish positions, never send a torque (first contact)"),
        DeclareLaunchArgument("scenario", default_value="",
                              description="empty: no task (goals on goal_pose); or a scenario to run"),
        DeclareLaunchArgument("method", default_value="", description="cts (default) or a baseline"),
        OpaqueFunction(function=_setup),
    ])
